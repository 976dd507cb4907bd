#!/usr/bin/env python3
"""LeRobot's loader on a dataset: random samples with an action chunk, frames decoded (PyAV) and
optionally resized, as samples per second. Prints one JSON line.

usage: python bench_data_lerobot.py DATASET_DIR SAMPLES CHUNK [HEIGHTxWIDTH]
"""
import json
import random
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata


def main():
    root, samples, chunk = Path(sys.argv[1]).resolve(), int(sys.argv[2]), int(sys.argv[3])
    size = tuple(int(v) for v in sys.argv[4].split("x")) if len(sys.argv) > 4 else None
    torch.set_num_threads(2)
    meta = LeRobotDatasetMetadata("local/bench", root=root)
    ds = LeRobotDataset("local/bench", root=root, video_backend="pyav",
                        delta_timestamps={"action": [i / meta.fps for i in range(chunk)]})
    rng = random.Random(0)
    rows = [rng.randrange(len(ds)) for _ in range(samples)]
    cams = meta.camera_keys
    t = time.perf_counter()
    for i in rows:
        item = ds[i]
        if size is not None:
            for k in cams:
                F.interpolate(item[k][None], size=size, mode="bilinear", align_corners=False)
    secs = time.perf_counter() - t
    print(json.dumps({"reader": "lerobot 0.4.4 LeRobotDataset (pyav)", "samples": samples, "chunk": chunk,
                      "image_size": list(size) if size else None, "seconds": secs,
                      "samples_per_s": samples / secs, "frames_per_s": samples * max(len(cams), 1) / secs}))


if __name__ == "__main__":
    main()
