#!/usr/bin/env python3
"""Evaluates a policy served by `mimic serve` inside the reference gym-aloha environments
(gymnasium `gym_aloha/AlohaTransferCube-v0` / `AlohaInsertion-v0`) and prints the same report
fields as `mimic eval sim`: success rate with a Wilson 95% interval, mean max reward, the rate
of reaching each reward stage, and per-episode results.

usage: python gym_aloha_eval.py MIMIC_BINARY --task transfer_cube|insertion [--episodes N]
         [--seed S] [--policy scripted | --checkpoint DIR] [--no-render] [--json]

Needs `pip install gym-aloha==0.1.5` (MUJOCO_GL=egl for headless rendering). --no-render skips
the three 480x640 images gym-aloha renders every step (for policies that do not look).
"""
import argparse
import base64
import json
import math
import subprocess
import sys
import time

import gymnasium as gym
import gym_aloha  # noqa: F401  (registers the environments)
import numpy as np

ENV_IDS = {"transfer_cube": "gym_aloha/AlohaTransferCube-v0", "insertion": "gym_aloha/AlohaInsertion-v0"}


def wilson(k, n, z=1.96):
    if n == 0:
        return [0.0, 1.0]
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return [max(0.0, c - h), min(1.0, c + h)]


class Served:
    def __init__(self, cmd):
        self.p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)

    def ask(self, req):
        self.p.stdin.write(json.dumps(req) + "\n")
        self.p.stdin.flush()
        reply = json.loads(self.p.stdout.readline())
        if "error" in reply:
            raise RuntimeError(f"mimic serve: {reply['error']}")
        return reply

    def close(self):
        self.p.stdin.close()
        self.p.wait(timeout=10)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mimic")
    ap.add_argument("--task", required=True, choices=sorted(ENV_IDS))
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", default=None)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    serve = [a.mimic, "serve", "--task", a.task]
    serve += ["--checkpoint", a.checkpoint] if a.checkpoint else ["--policy", a.policy or "scripted"]
    server = Served(serve)
    env = gym.make(ENV_IDS[a.task], obs_type="pixels_agent_pos")
    task = env.unwrapped._env.task
    if a.no_render:
        original = task.get_observation

        def no_images(physics):
            obs = {"qpos": task.get_qpos(physics), "qvel": task.get_qvel(physics), "env_state": task.get_env_state(physics),
                   "images": {"top": np.zeros((1, 1, 3), np.uint8)}}
            return obs
        task.get_observation = no_images
    physics = env.unwrapped._env.physics
    results, start = [], time.time()
    for ep in range(a.episodes):
        seed = a.seed + ep
        obs, _ = env.reset(seed=seed)
        server.ask({"type": "reset"})
        max_reward, steps, success = 0, 0, False
        for _ in range(400):
            req = {"type": "act", "agent_pos": [float(x) for x in obs["agent_pos"]],
                   "environment_state": [float(x) for x in physics.data.qpos[16:]]}
            img = obs["pixels"]["top"]
            if not a.no_render:
                req["images"] = {"top": {"height": int(img.shape[0]), "width": int(img.shape[1]),
                                         "rgb_base64": base64.b64encode(np.ascontiguousarray(img).tobytes()).decode()}}
            action = np.array(server.ask(req)["action"], dtype=np.float64)
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            max_reward = max(max_reward, int(reward))
            if terminated:
                success = True
                break
        results.append({"episode": ep, "seed": seed, "success": success, "max_reward": max_reward, "steps": steps})
        print(f"episode {ep} seed {seed}: max reward {max_reward}, {steps} steps", file=sys.stderr)
    server.close()
    n, k = len(results), sum(r["success"] for r in results)
    report = {"env": ENV_IDS[a.task], "policy": serve[3:], "episodes": n, "success_rate": k / max(n, 1),
              "success_ci95": wilson(k, n), "mean_max_reward": sum(r["max_reward"] for r in results) / max(n, 1),
              "reached_stage": [sum(r["max_reward"] >= s for r in results) / max(n, 1) for s in (1, 2, 3, 4)],
              "seconds": time.time() - start, "per_episode": results}
    if a.json:
        print(json.dumps(report))
    else:
        print(f"{' '.join(report['policy'])} in {report['env']}: {n} episodes in {report['seconds']:.1f} s")
        print(f"  success {100 * report['success_rate']:.1f}% (95% CI {100 * report['success_ci95'][0]:.1f}-"
              f"{100 * report['success_ci95'][1]:.1f}%), mean max reward {report['mean_max_reward']:.2f}")
        print("  reached reward " + ", ".join(f">={s} {100 * r:.0f}%" for s, r in zip((1, 2, 3, 4), report["reached_stage"])))


if __name__ == "__main__":
    main()
