#!/usr/bin/env python3
"""dfki movement_primitives 0.9.1 on all LASA demos: per-demo DMP imitation, then an open-loop
rollout from the demo's start to its goal; reports RMSE (all coordinates, dataset units) and
fit + rollout time per demo. Prints one JSON line per weight count.

usage: python bench_lasa_dfki.py LASA_DIR WEIGHTS [WEIGHTS ...]
"""
import glob
import json
import os
import sys
import time

import numpy as np
import scipy.io as sio
from movement_primitives.dmp import DMP


def demos(lasa_dir):
    for f in sorted(glob.glob(os.path.join(lasa_dir, "*.mat"))):
        for d in sio.loadmat(f)["demos"][0]:
            yield d["t"][0, 0][0], d["pos"][0, 0].T, float(d["dt"][0, 0][0, 0])


def main():
    lasa_dir, weights = sys.argv[1], [int(w) for w in sys.argv[2:]]
    data = list(demos(lasa_dir))
    for n in weights:
        errs, fit_s, roll_s = [], 0.0, 0.0
        for t, y, dt in data:
            T = t[-1] - t[0]
            t0 = time.perf_counter()
            dmp = DMP(n_dims=2, execution_time=T, dt=dt, n_weights_per_dim=n)
            dmp.imitate(t - t[0], y)
            fit_s += time.perf_counter() - t0
            t1 = time.perf_counter()
            dmp.configure(start_y=y[0], goal_y=y[-1])
            _, y2 = dmp.open_loop(run_t=T)
            roll_s += time.perf_counter() - t1
            k = min(len(y2), len(y))
            errs.append(float(np.sqrt(np.mean((y2[:k] - y[:k]) ** 2))))
        m = len(data)
        print(json.dumps({"peer": "dfki movement_primitives 0.9.1", "weights_per_dim": n, "demos": m,
                          "rmse_mean": float(np.mean(errs)), "rmse_median": float(np.median(errs)),
                          "fit_ms_per_demo": 1e3 * fit_s / m, "rollout_ms_per_demo": 1e3 * roll_s / m}))


if __name__ == "__main__":
    main()
