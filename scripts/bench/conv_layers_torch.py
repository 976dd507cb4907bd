"""The PyTorch side of scripts/bench/conv_layers.sh: the same ResNet18 convolutions as
crates/mimic-policies/examples/conv_layers.rs (training pass at batch 8, single-image forward,
medians), on 2 threads. Usage: bench_conv_layers_torch.py [REPS]"""
import sys
import time

import torch

LAYERS = [("stem", 3, 64, 7, 2, 3, 120, 160), ("l1", 64, 64, 3, 1, 1, 30, 40), ("l2a", 64, 128, 3, 2, 1, 30, 40),
          ("l2ds", 64, 128, 1, 2, 0, 30, 40), ("l2", 128, 128, 3, 1, 1, 15, 20), ("l3a", 128, 256, 3, 2, 1, 15, 20),
          ("l3ds", 128, 256, 1, 2, 0, 15, 20), ("l3", 256, 256, 3, 1, 1, 8, 10), ("l4a", 256, 512, 3, 2, 1, 8, 10),
          ("l4ds", 256, 512, 1, 2, 0, 8, 10), ("l4", 512, 512, 3, 1, 1, 4, 5)]
reps = int(sys.argv[1]) if len(sys.argv) > 1 else 7
torch.set_num_threads(2)
for name, ci, co, k, s, p, h, w in LAYERS:
    x = torch.randn(8, ci, h, w, requires_grad=name != "stem")
    conv = torch.nn.Conv2d(ci, co, k, s, p)
    x1 = torch.randn(1, ci, h, w)

    def step():
        conv(x).sum().backward()

    def infer():
        with torch.inference_mode():
            conv(x1)

    for _ in range(2):
        step()
        infer()
    a, b = [], []
    for _ in range(reps):
        t = time.perf_counter()
        step()
        a.append(time.perf_counter() - t)
        t = time.perf_counter()
        for _ in range(5):
            infer()
        b.append((time.perf_counter() - t) / 5)
    print(f"{name:5} train {1e3 * sorted(a)[reps // 2]:7.2f} ms  infer {1e3 * sorted(b)[reps // 2]:6.3f} ms")
