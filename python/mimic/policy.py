"""Trained policies, training and closed-loop evaluation from Python.

- `load_policy(checkpoint, overrides=())`: any mimic checkpoint (BC, IBC, ACT, ProMP, DMP, or a
  LeRobot ACT imported with `mimic import lerobot-act`); `overrides` are `policy.KEY=VALUE`
  settings of how it acts, as `mimic eval sim --set` takes them.
  `policy.act(obs)` and `policy.chunk(obs)` take gymnasium observations of the mimic/gym-aloha
  envs ("pixels_agent_pos" or "state"; "pixels" alone has no robot state).

Training, recording and evaluation are in `mimic.jobs`.
"""

from pathlib import Path

import numpy as np

from . import _native


def _split(obs):
    """(state, images, environment_state) of a gymnasium observation."""
    if not isinstance(obs, dict):
        raise TypeError(f"an observation is a dict of arrays, got {type(obs).__name__}")
    if "agent_pos" not in obs:
        raise ValueError("the observation has no `agent_pos` (robot state): use obs_type 'pixels_agent_pos' or 'state'")
    state = np.ascontiguousarray(obs["agent_pos"], dtype=np.float64).reshape(-1)
    images = {}
    pixels = obs.get("pixels")
    if isinstance(pixels, dict):
        images = {k: np.ascontiguousarray(v, dtype=np.uint8) for k, v in pixels.items()}
    elif pixels is not None:
        images = {"top": np.ascontiguousarray(pixels, dtype=np.uint8)}
    env = obs.get("environment_state")
    env = None if env is None else np.ascontiguousarray(env, dtype=np.float64).reshape(-1)
    return state, images, env


class Policy:
    """A mimic checkpoint acting in closed loop, one observation at a time."""

    def __init__(self, checkpoint, overrides=()):
        self.checkpoint = Path(checkpoint)
        self._native = _native.Policy(str(self.checkpoint), [str(o) for o in overrides])

    @property
    def name(self):
        return self._native.name

    def reset(self):
        """Forget the episode in progress (action queue, temporal ensembler)."""
        self._native.reset()

    def act(self, obs):
        """The action (float32, shape (14,)) for this step."""
        state, images, env = _split(obs)
        return self._native.act(state, images, env)

    def chunk(self, obs):
        """The whole predicted chunk (chunk x 14, float32) for chunking policies, else None; it
        leaves the queue and ensembler untouched."""
        state, images, env = _split(obs)
        return self._native.chunk(state, images, env)

    def __repr__(self):
        return f"Policy({str(self.checkpoint)!r}, {self.name})"


def load_policy(checkpoint, overrides=()):
    return Policy(checkpoint, overrides)
