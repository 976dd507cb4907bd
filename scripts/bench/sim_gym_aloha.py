#!/usr/bin/env python3
"""gym-aloha 0.1.5's speed on this machine: env.step as users run it (obs_type
"pixels_agent_pos", a 480x640 top image every step), the dm_control physics alone (10 substeps
per control step), and the top camera rendered at given sizes. Prints one JSON line.

usage: python bench_sim_gym_aloha.py [STEPS] [FRAMES]
"""
import json
import sys
import time

import gymnasium as gym
import gym_aloha  # noqa: F401  (registers the environments)
import numpy as np


def main():
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    frames = int(sys.argv[2]) if len(sys.argv) > 2 else 50
    env = gym.make("gym_aloha/AlohaTransferCube-v0", obs_type="pixels_agent_pos")
    obs, _ = env.reset(seed=0)
    hold = np.array(obs["agent_pos"], dtype=np.float64)
    t = time.perf_counter()
    for _ in range(frames):
        env.step(hold)
    user_step = frames / (time.perf_counter() - t)
    physics = env.unwrapped._env.physics
    t = time.perf_counter()
    for _ in range(steps):
        physics.step(10)
    physics_step = steps / (time.perf_counter() - t)
    renders = []
    for w, h in [(640, 480), (160, 120)]:
        t = time.perf_counter()
        for _ in range(frames):
            physics.render(height=h, width=w, camera_id="top")
        renders.append({"width": w, "height": h, "render_fps": frames / (time.perf_counter() - t)})
    print(json.dumps({"peer": "gym-aloha 0.1.5 (dm_control)", "env_steps_per_s_as_users_run_it": user_step,
                      "steps_per_s": physics_step, "render": renders}))


if __name__ == "__main__":
    main()
