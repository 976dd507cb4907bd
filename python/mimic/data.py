"""LeRobot datasets read by mimic's Rust reader (parquet and AV1 video, codebase v2.0, v2.1, v3.0).

`LeRobotDataset(root, delta_timestamps=..., image_size=...)[i]` returns what LeRobot's
`LeRobotDataset` returns for row i, as NumPy arrays: every numeric feature (float32), a camera as
float32 CHW in [0, 1], keys with `delta_timestamps` stacked over their offsets (clamped inside the
episode) with `KEY_is_pad` flags, and `index`, `episode_index`, `frame_index`, `task_index`,
`timestamp`, `task`. `Loader` yields batches of them (a leading batch axis), decoded on Rust
threads while Python works on the previous batch.
"""

from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from . import _native


class LeRobotDataset:
    """A LeRobot dataset folder (`meta/info.json`, `data/`, `videos/`).

    - `delta_timestamps`: `{key: [seconds, ...]}` as LeRobot takes it, e.g. `{"action": [i / 50
      for i in range(100)]}`; every time must be a frame time (within `tolerance_s`).
    - `image_size`: `(height, width)` to resize camera frames to while decoding (bilinear).
    - `workers`: decoding threads for batches.
    """

    def __init__(self, root, delta_timestamps=None, image_size=None, workers=2, tolerance_s=1e-4):
        self.root = Path(root)
        self.delta_timestamps = {k: [float(t) for t in v] for k, v in (delta_timestamps or {}).items()}
        self.image_size = None if image_size is None else (int(image_size[0]), int(image_size[1]))
        self.workers = max(1, int(workers))
        self._native = _native.Dataset(str(self.root), self.delta_timestamps, self.image_size, self.workers, float(tolerance_s))

    def __len__(self):
        return len(self._native)

    @property
    def num_frames(self):
        return len(self._native)

    @property
    def num_episodes(self):
        return len(self._native.episodes)

    @property
    def fps(self):
        return self._native.fps

    @property
    def camera_keys(self):
        return list(self._native.cameras)

    @property
    def episodes(self):
        """(episode_index, first row, end row) of each episode."""
        return list(self._native.episodes)

    def batch(self, indices):
        """Rows `indices` as one dict of arrays with a leading batch axis."""
        rows = [int(i) for i in indices]
        n = len(self)
        for i in rows:
            if not 0 <= i < n:
                raise IndexError(f"{self.root}: index {i} is out of range (0..{n})")
        return self._native.batch(rows)

    def __getitem__(self, i):
        if isinstance(i, slice):
            raise TypeError("index a LeRobotDataset with an integer, or use batch(indices)")
        i = int(i)
        if i < 0:
            i += len(self)
        b = self.batch([i])
        out = {}
        for k, v in b.items():
            if isinstance(v, np.ndarray):
                out[k] = v[0]
            else:
                out[k] = v[0]
        for k in ("index", "episode_index", "frame_index", "task_index"):
            out[k] = int(out[k])
        out["timestamp"] = float(out["timestamp"])
        return out

    def __repr__(self):
        return f"LeRobotDataset({str(self.root)!r}, {self.num_episodes} episodes, {self.num_frames} frames, cameras {self.camera_keys})"


class Loader:
    """Batches of a LeRobotDataset (or of the dataset folder `dataset`, opened with `**kwargs`).

    Each epoch visits every row once, in a shuffled order drawn from `seed` and the epoch number
    when `shuffle` (so runs repeat), else in order; `drop_last` drops a short last batch. The
    next batch is decoded (by the dataset's `workers` threads, the GIL released) while the
    current one is used.
    """

    def __init__(self, dataset, batch_size=32, shuffle=True, seed=0, workers=2, drop_last=False, **kwargs):
        if not isinstance(dataset, LeRobotDataset):
            dataset = LeRobotDataset(dataset, workers=workers, **kwargs)
        elif kwargs:
            raise TypeError(f"dataset options {sorted(kwargs)} need a dataset folder, not an opened LeRobotDataset")
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        self.dataset = dataset
        self.batch_size = int(batch_size)
        self.shuffle = bool(shuffle)
        self.seed = int(seed)
        self.drop_last = bool(drop_last)
        self.epoch = 0

    def __len__(self):
        n = len(self.dataset)
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)

    def order(self, epoch):
        n = len(self.dataset)
        if not self.shuffle:
            return np.arange(n)
        return np.random.default_rng([self.seed, int(epoch)]).permutation(n)

    def __iter__(self):
        order = self.order(self.epoch)
        self.epoch += 1
        batches = [order[i:i + self.batch_size] for i in range(0, len(order), self.batch_size)]
        if self.drop_last and batches and len(batches[-1]) < self.batch_size:
            batches.pop()
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="mimic-loader") as pool:
            pending = pool.submit(self.dataset.batch, batches[0]) if batches else None
            for j in range(len(batches)):
                current = pending.result()
                pending = pool.submit(self.dataset.batch, batches[j + 1]) if j + 1 < len(batches) else None
                yield current
