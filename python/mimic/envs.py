"""Gymnasium environments with gym-aloha 0.1.5's semantics, on mimic's simulation.

Registered on `import mimic`:

- `mimic/AlohaTransferCube-v0`, `mimic/AlohaInsertion-v0`: `obs_type` "pixels" (`{"top": HxWx3
  uint8}`), "pixels_agent_pos" (`{"pixels": {"top": ...}, "agent_pos": (14,) float64}`) or "state"
  (`{"agent_pos": (14,), "environment_state": (7,) or (14,)}`, no camera rendered); actions are the
  14 joint targets (float32, the same `Box(-1, 1)` space as gym-aloha's); rewards are the stages
  0-4, `terminated` at 4 (success) with `info["is_success"]`; episodes are cut at 400 steps, as
  LeRobot evaluates (gym-aloha registers 300). `reset(seed=S)` starts the episode that `mimic eval
  sim` runs with seed S (its reports list each episode's seed), and a reset without a seed draws
  one from the env's generator. `render()` returns the top camera at the visualization size.
  `render_quality="fast"` renders without shadows, reflections and anti-aliasing.
- With `gymnasium.make_vec(ID, num_envs=N, vectorization_mode="vector_entry_point")`:
  `mimic.vector.AlohaVectorEnv`, N simulations stepped in parallel.

Object poses are drawn by mimic's own generator: seed S gives the same poses in every mimic build,
not the poses NumPy gives gym-aloha for S.
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import _native

TASKS = {"AlohaTransferCube-v0": "transfer_cube", "AlohaInsertion-v0": "insertion"}
OBS_TYPES = ("pixels", "pixels_agent_pos", "state")
ENVIRONMENT_STATE_DIM = {"transfer_cube": 7, "insertion": 14}
MAX_EPISODE_STEPS = 400
RENDER_QUALITIES = ("reference", "fast")
_SEED_LIMIT = 2**63 - 1


def check_options(task, obs_type, render_mode, render_quality, width, height):
    if task not in ENVIRONMENT_STATE_DIM:
        raise ValueError(f"unknown task {task!r}: expected one of {sorted(ENVIRONMENT_STATE_DIM)}")
    if obs_type not in OBS_TYPES:
        raise ValueError(f"unknown obs_type {obs_type!r}: expected one of {OBS_TYPES}")
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"unsupported render_mode {render_mode!r}: only 'rgb_array'")
    if render_quality not in RENDER_QUALITIES:
        raise ValueError(f"unknown render_quality {render_quality!r}: expected one of {RENDER_QUALITIES}")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"observation size {width}x{height}: both must be positive")


def observation_space(task, obs_type, height, width):
    """The single-env observation space of gym-aloha for `obs_type` (plus mimic's "state")."""
    agent_pos = spaces.Box(low=-1000.0, high=1000.0, shape=(14,), dtype=np.float64)
    top = spaces.Box(low=0, high=255, shape=(height, width, 3), dtype=np.uint8)
    if obs_type == "pixels":
        return spaces.Dict({"top": top})
    if obs_type == "pixels_agent_pos":
        return spaces.Dict({"pixels": spaces.Dict({"top": top}), "agent_pos": agent_pos})
    env = spaces.Box(low=-1000.0, high=1000.0, shape=(ENVIRONMENT_STATE_DIM[task],), dtype=np.float64)
    return spaces.Dict({"agent_pos": agent_pos, "environment_state": env})


def action_space():
    return spaces.Box(low=-1.0, high=1.0, shape=(14,), dtype=np.float32)


class Buffers:
    """The arrays the native simulations write each step into (one row per env)."""

    def __init__(self, n, task, obs_type, height, width):
        self.n, self.obs_type = n, obs_type
        self.agent_pos = np.zeros((n, 14), dtype=np.float64)
        self.environment_state = np.zeros((n, ENVIRONMENT_STATE_DIM[task]), dtype=np.float64)
        self.reward = np.zeros(n, dtype=np.float64)
        self.pixels = None if obs_type == "state" else np.zeros((n, height, width, 3), dtype=np.uint8)
        self.zero_actions = np.zeros((n, 14), dtype=np.float32)

    def run(self, sim, resets, actions=None):
        sim.run(resets, self.zero_actions if actions is None else actions, self.agent_pos, self.environment_state, self.reward, self.pixels)

    def observation(self, i=None):
        """Env i's observation, or (None) the batch; always copies."""
        sel = slice(None) if i is None else i
        if self.obs_type == "pixels":
            return {"top": self.pixels[sel].copy()}
        if self.obs_type == "pixels_agent_pos":
            return {"pixels": {"top": self.pixels[sel].copy()}, "agent_pos": self.agent_pos[sel].copy()}
        return {"agent_pos": self.agent_pos[sel].copy(), "environment_state": self.environment_state[sel].copy()}


class AlohaEnv(gym.Env):
    """One ALOHA simulation (transfer_cube or insertion) with gym-aloha's interface."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        task,
        obs_type="pixels",
        render_mode="rgb_array",
        observation_width=640,
        observation_height=480,
        visualization_width=640,
        visualization_height=480,
        render_quality="reference",
    ):
        super().__init__()
        check_options(task, obs_type, render_mode, render_quality, observation_width, observation_height)
        self.task, self.obs_type, self.render_mode = task, obs_type, render_mode
        self.observation_width, self.observation_height = int(observation_width), int(observation_height)
        self.visualization_width, self.visualization_height = int(visualization_width), int(visualization_height)
        self.render_quality = render_quality
        self.observation_space = observation_space(task, obs_type, self.observation_height, self.observation_width)
        self.action_space = action_space()
        camera = None if obs_type == "state" else "top"
        self._sim = _native.AlohaWorkers(task, 1, camera, self.observation_width, self.observation_height, render_quality)
        self._buf = Buffers(1, task, obs_type, self.observation_height, self.observation_width)
        self.episode_seed = None

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode_seed = int(seed) if seed is not None else int(self.np_random.integers(0, _SEED_LIMIT))
        self._buf.run(self._sim, [self.episode_seed])
        return self._buf.observation(0), {"is_success": False}

    def step(self, action):
        a = np.asarray(action, dtype=np.float32)
        if a.shape != (14,):
            raise ValueError(f"an ALOHA action has 14 values (shape (14,)), got shape {a.shape}")
        if self.episode_seed is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        self._buf.run(self._sim, [None], a.reshape(1, 14))
        reward = int(self._buf.reward[0])
        terminated = reward == 4
        return self._buf.observation(0), reward, terminated, False, {"is_success": terminated}

    def render(self):
        return self._sim.view(0, "top", self.visualization_width, self.visualization_height)

    def close(self):
        sim = getattr(self, "_sim", None)
        if sim is not None:
            sim.close()


def register_all():
    for name, task in TASKS.items():
        env_id = f"mimic/{name}"
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="mimic.envs:AlohaEnv",
            vector_entry_point="mimic.vector:AlohaVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"obs_type": "pixels", "task": task},
        )
