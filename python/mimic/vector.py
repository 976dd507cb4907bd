"""A native vector env: N ALOHA simulations on N threads, stepped together with the GIL released.

    envs = gymnasium.make_vec("mimic/AlohaInsertion-v0", num_envs=4,
                              vectorization_mode="vector_entry_point", obs_type="pixels_agent_pos")

Observations are batched as gymnasium batches the single env's space (`{"pixels": {"top": (N, H,
W, 3)}, "agent_pos": (N, 14)}`), rewards are float64, `infos["is_success"]` is a bool array. Autoreset
follows gymnasium's next-step mode (declared in `metadata["autoreset_mode"]`): the step after an
episode ends resets that env (reward 0, not terminated) and ignores its action. Episodes are cut at
`max_episode_steps` (400).
"""

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

from . import _native
from .envs import MAX_EPISODE_STEPS, Buffers, _SEED_LIMIT, action_space, check_options, observation_space

try:
    _NEXT_STEP = gym.vector.AutoresetMode.NEXT_STEP
except AttributeError:  # gymnasium 1.0 has only next-step autoreset and no enum for it
    _NEXT_STEP = "NextStep"


class AlohaVectorEnv(gym.vector.VectorEnv):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50, "autoreset_mode": _NEXT_STEP}

    def __init__(
        self,
        num_envs,
        task,
        obs_type="pixels",
        render_mode="rgb_array",
        observation_width=640,
        observation_height=480,
        visualization_width=640,
        visualization_height=480,
        render_quality="reference",
        max_episode_steps=MAX_EPISODE_STEPS,
    ):
        check_options(task, obs_type, render_mode, render_quality, observation_width, observation_height)
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.task, self.obs_type, self.render_mode = task, obs_type, render_mode
        self.observation_width, self.observation_height = int(observation_width), int(observation_height)
        self.visualization_width, self.visualization_height = int(visualization_width), int(visualization_height)
        self.max_episode_steps = int(max_episode_steps)
        self.single_observation_space = observation_space(task, obs_type, self.observation_height, self.observation_width)
        self.single_action_space = action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        camera = None if obs_type == "state" else "top"
        self._sim = _native.AlohaWorkers(task, self.num_envs, camera, self.observation_width, self.observation_height, render_quality)
        self._buf = Buffers(self.num_envs, task, obs_type, self.observation_height, self.observation_width)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self.episode_seeds = [None] * self.num_envs

    def _draw_seed(self):
        return int(self.np_random.integers(0, _SEED_LIMIT))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed if isinstance(seed, int) or seed is None else None)
        if seed is None:
            seeds = [self._draw_seed() for _ in range(self.num_envs)]
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(f"{len(seeds)} seeds for {self.num_envs} envs")
            seeds = [self._draw_seed() if s is None else int(s) for s in seeds]
        self.episode_seeds = seeds
        self._buf.run(self._sim, seeds)
        self._autoreset[:] = False
        self._steps[:] = 0
        return self._buf.observation(), {}

    def step(self, actions):
        a = np.asarray(actions, dtype=np.float32)
        if a.shape != (self.num_envs, 14):
            raise ValueError(f"expected actions of shape ({self.num_envs}, 14), got {a.shape}")
        resets = [self._draw_seed() if r else None for r in self._autoreset]
        for i, s in enumerate(resets):
            if s is not None:
                self.episode_seeds[i] = s
        self._buf.run(self._sim, resets, np.ascontiguousarray(a))
        was_reset = self._autoreset.copy()
        rewards = np.where(was_reset, 0.0, self._buf.reward)
        self._steps = np.where(was_reset, 0, self._steps + 1)
        terminated = (~was_reset) & (self._buf.reward == 4)
        truncated = (~was_reset) & ~terminated & (self._steps >= self.max_episode_steps)
        self._autoreset = terminated | truncated
        infos = {"is_success": terminated.copy(), "_is_success": np.ones(self.num_envs, dtype=bool)}
        return self._buf.observation(), rewards, terminated, truncated, infos

    def render(self):
        return tuple(self._sim.view(i, "top", self.visualization_width, self.visualization_height) for i in range(self.num_envs))

    def close_extras(self, **kwargs):
        sim = getattr(self, "_sim", None)
        if sim is not None:
            sim.close()
