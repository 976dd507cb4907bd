"""The BC benchmark's PyTorch side: the same MLP, AdamW, global-norm clipping and MSE loss as
`mimic bench bc`, on synthetic batches; training steps per second and the latency of one
single-observation forward (what a policy's act() costs). Prints one JSON line.
Usage: bench_bc_torch.py OBS ACT HIDDEN(comma-separated) BATCH STEPS CALLS"""
import json
import sys
import time

import torch

obs, act, hidden, batch, steps, calls = sys.argv[1:7]
obs, act, batch, steps, calls = int(obs), int(act), int(batch), int(steps), int(calls)
hidden = [int(h) for h in hidden.split(",") if h]
torch.manual_seed(0)
torch.set_num_threads(2)
dims = [obs] + hidden + [act]
layers = []
for i in range(len(dims) - 1):
    layers.append(torch.nn.Linear(dims[i], dims[i + 1]))
    if i + 2 < len(dims):
        layers.append(torch.nn.ReLU())
model = torch.nn.Sequential(*layers)
opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
batches = [(torch.rand(batch, obs) * 2 - 1, torch.rand(batch, act) * 2 - 1) for _ in range(8)]


def train(n):
    loss = None
    for i in range(n):
        x, y = batches[i % len(batches)]
        loss = ((model(x) - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
    return loss.item()


train(20)
t = time.perf_counter()
loss = train(steps)
train_s = time.perf_counter() - t
model.eval()
mean, std = torch.zeros(obs), torch.ones(obs)
o = torch.rand(obs)
lat = []
with torch.inference_mode():
    for _ in range(50):
        model(((o - mean) / std).unsqueeze(0))
    for _ in range(calls):
        t = time.perf_counter()
        a = model(((o - mean) / std).unsqueeze(0))[0].tolist()
        lat.append((time.perf_counter() - t) * 1e6)
lat.sort()
print(json.dumps({"steps_per_s": steps / train_s, "ms_per_step": 1e3 * train_s / steps, "final_loss": loss,
                  "act_median_us": lat[len(lat) // 2], "act_p99_us": lat[min(len(lat) - 1, len(lat) * 99 // 100)],
                  "torch": torch.__version__, "threads": torch.get_num_threads()}))
