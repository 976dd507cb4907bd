#!/usr/bin/env python3
"""Reads a dataset with LeRobot's own LeRobotDataset and with `mimic dataset sample`, and checks
that they agree: the dataset opens in LeRobot, and states, actions, pad masks, indices, tasks and
image statistics match.

usage: python check_with_lerobot.py MIMIC_BINARY DATASET_DIR [CHUNK]
Needs `pip install lerobot==0.4.4` (in a venv). Uses video_backend="pyav".
"""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata


def main():
    mimic, root = sys.argv[1], Path(sys.argv[2]).resolve()
    chunk = int(sys.argv[3]) if len(sys.argv) > 3 else 10
    meta = LeRobotDatasetMetadata("local/check", root=root)
    delta = {"action": [i / meta.fps for i in range(chunk)]}
    ds = LeRobotDataset("local/check", root=root, delta_timestamps=delta, video_backend="pyav")
    n = len(ds)
    rows = sorted({0, 1, n // 3, n // 2, n - 2, n - 1})
    worst = {"state": 0.0, "action": 0.0, "mean": 0.0, "pixel": 0.0}
    for i in rows:
        ref = ds[i]
        out = subprocess.run([mimic, "dataset", "sample", str(root), "--index", str(i), "--chunk", str(chunk),
                              "--pixel", "0,0", "--pixel", "10,20", "--json"], check=True, capture_output=True, text=True)
        got = json.loads(out.stdout)
        assert got["episode_index"] == int(ref["episode_index"]), (i, got["episode_index"], ref["episode_index"])
        assert got["frame_index"] == int(ref["frame_index"]), i
        assert got["task"] == ref["task"], (got["task"], ref["task"])
        assert got["action_is_pad"] == ref["action_is_pad"].tolist(), i
        worst["state"] = max(worst["state"], float(np.abs(np.array(got["observation.state"]) - ref["observation.state"].numpy()).max()))
        worst["action"] = max(worst["action"], float(np.abs(np.array(got["action"]) - ref["action"].numpy()).max()))
        for key in meta.camera_keys:
            img = ref[key].numpy()
            assert list(img.shape) == got[f"{key}.shape_chw"], (img.shape, got[f"{key}.shape_chw"])
            worst["mean"] = max(worst["mean"], float(np.abs(img.reshape(3, -1).mean(axis=1) - np.array(got[f"{key}.channel_mean"])).max()))
            for yx, rgb in got[f"{key}.pixels"].items():
                y, x = map(int, yx.split(","))
                worst["pixel"] = max(worst["pixel"], float(np.abs(img[:, y, x] - np.array(rgb)).max()))
    print(json.dumps({"dataset": str(root), "frames": n, "episodes": meta.total_episodes,
                      "rows_checked": rows, "max_abs_diff": worst}))
    assert worst["state"] <= 1e-6 and worst["action"] <= 1e-6, worst
    assert worst["mean"] <= 0.01 and worst["pixel"] <= 0.03, worst
    print("LeRobot and mimic agree")


if __name__ == "__main__":
    main()
