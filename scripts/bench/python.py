#!/usr/bin/env python3
"""One side of scripts/bench/python_env.sh; prints one JSON line.

  scripts/bench/python.py env mimic|gym_aloha TASK_ID STEPS [NUM_ENVS]   gymnasium steps/s, pixels_agent_pos at 480x640
  scripts/bench/python.py loader mimic|lerobot DATASET SAMPLES           loader samples/s: batches of 8, action chunk 100, 2 workers

The env loop: reset(seed=0), then STEPS steps holding the arms near their current joint targets
(agent_pos plus small noise, the same on both sides), resetting at the end of an episode. gym-aloha
runs with MUJOCO_GL=egl. NUM_ENVS > 1 (mimic only) uses the native vector env and counts env
steps (NUM_ENVS per call).
"""
import json
import sys
import time

import numpy as np


def bench_env(side, task_id, steps, num_envs):
    import gymnasium
    if side == "mimic":
        import mimic  # noqa: F401
        env_id = f"mimic/{task_id}"
    else:
        import gym_aloha  # noqa: F401
        env_id = f"gym_aloha/{task_id}"
    rng = np.random.default_rng(0)
    if num_envs > 1:
        env = gymnasium.make_vec(env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", obs_type="pixels_agent_pos")
        obs, _ = env.reset(seed=0)
        t = time.perf_counter()
        for _ in range(steps):
            a = (obs["agent_pos"] + rng.normal(0, 0.01, obs["agent_pos"].shape)).astype(np.float32)
            obs, *_ = env.step(a)
        secs = time.perf_counter() - t
        env.close()
        return {"side": side, "env": env_id, "num_envs": num_envs, "calls": steps, "env_steps_per_s": steps * num_envs / secs}
    env = gymnasium.make(env_id, obs_type="pixels_agent_pos", max_episode_steps=400)
    obs, _ = env.reset(seed=0)
    t = time.perf_counter()
    for _ in range(steps):
        a = (obs["agent_pos"] + rng.normal(0, 0.01, 14)).astype(np.float32)
        obs, _, term, trunc, _ = env.step(a)
        if term or trunc:
            obs, _ = env.reset()
    secs = time.perf_counter() - t
    assert obs["pixels"]["top"].shape == (480, 640, 3)
    env.close()
    return {"side": side, "env": env_id, "num_envs": 1, "calls": steps, "env_steps_per_s": steps / secs}


def time_batches(loader, samples):
    """(samples, seconds) of batches after the first (which opens the video files), over epochs
    until `samples` are read."""
    it = iter(loader)
    next(it)
    t = time.perf_counter()
    n = 0
    while n < samples:
        try:
            b = next(it)
        except StopIteration:
            it = iter(loader)
            b = next(it)
        n += len(b["index"])
    return n, time.perf_counter() - t


def bench_loader(side, root, samples):
    chunk, batch, workers = 100, 8, 2
    if side == "mimic":
        import mimic
        ds = mimic.LeRobotDataset(root, delta_timestamps={"action": [i / 50 for i in range(chunk)]}, workers=workers)
        loader = mimic.Loader(ds, batch_size=batch, shuffle=True, seed=0)
        n, secs = time_batches(loader, samples)
        return {"side": side, "loader": f"mimic.Loader, {workers} decoding threads", "samples": n, "samples_per_s": n / secs}
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    ds = LeRobotDataset("local/bench", root=root, video_backend="pyav", delta_timestamps={"action": [i / 50 for i in range(chunk)]})
    loader = torch.utils.data.DataLoader(ds, batch_size=batch, shuffle=True, num_workers=workers,
                                         generator=torch.Generator().manual_seed(0), persistent_workers=True)
    n, secs = time_batches(loader, samples)
    return {"side": side, "loader": f"LeRobotDataset (pyav) in torch DataLoader, {workers} workers", "samples": n, "samples_per_s": n / secs}


def main():
    what, side = sys.argv[1], sys.argv[2]
    if what == "env":
        r = bench_env(side, sys.argv[3], int(sys.argv[4]), int(sys.argv[5]) if len(sys.argv) > 5 else 1)
    else:
        r = bench_loader(side, sys.argv[3], int(sys.argv[4]))
    print(json.dumps(r))


if __name__ == "__main__":
    main()
