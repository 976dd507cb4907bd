"""The IBC benchmark's PyTorch side: the same energy MLP (input layer, pre-activation residual
blocks, scalar output on relu), InfoNCE against uniform counter-examples with the demonstrated
action first, AdamW, global-norm clipping at 10, on synthetic batches, as `mimic bench ibc`; then
the latency of derivative-free (1024 samples, 3 iterations) and Langevin (50 steps, 128 samples)
inference on one observation, as mimic's IbcPolicy computes them. Prints one JSON line.
Usage: bench_ibc_torch.py OBS ACT WIDTH BLOCKS COUNTER_EXAMPLES BATCH STEPS CALLS"""
import json
import sys
import time

import torch

obs, act, width, blocks, k, batch, steps, calls = (int(x) for x in sys.argv[1:9])
torch.manual_seed(0)
torch.set_num_threads(2)
low, high = -1.05, 1.05


class Energy(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.input = torch.nn.Linear(obs + act, width)
        self.blocks = torch.nn.ModuleList(
            torch.nn.ModuleList([torch.nn.Linear(width, width), torch.nn.Linear(width, width)]) for _ in range(blocks))
        self.output = torch.nn.Linear(width, 1)

    def forward(self, o, a):  # o [B, O], a [B, N, A] -> [B, N]
        b, n, _ = a.shape
        x = torch.cat([o.unsqueeze(1).expand(b, n, o.shape[1]), a], 2).reshape(b * n, -1)
        h = self.input(x)
        for fc1, fc2 in self.blocks:
            h = h + fc2(torch.relu(fc1(torch.relu(h))))
        return self.output(torch.relu(h)).reshape(b, n)


model = Energy()
opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
batches = [(torch.rand(batch, obs) * 2 - 1, torch.rand(batch, 1, act) * 2 - 1) for _ in range(8)]


def train(n):
    loss = None
    for i in range(n):
        o, pos = batches[i % len(batches)]
        neg = low + (high - low) * torch.rand(batch, k, act)
        logits = -model(o, torch.cat([pos, neg], 1))
        loss = -torch.log_softmax(logits, 1)[:, 0].mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()
    return loss.item()


train(3)
t = time.perf_counter()
loss = train(steps)
train_s = time.perf_counter() - t
o = torch.rand(1, obs) * 2 - 1


def dfo(samples=1024, iterations=3, noise=0.33, shrink=0.5):
    with torch.inference_mode():
        cand = low + (high - low) * torch.rand(samples, act)
        std = noise
        for _ in range(iterations):
            p = torch.softmax(-model(o, cand.unsqueeze(0))[0], 0)
            idx = torch.multinomial(p, samples, replacement=True)
            cand = (cand[idx] + std * (high - low) * torch.randn(samples, act)).clamp(low, high)
            std *= shrink
        e = model(o, cand.unsqueeze(0))[0]
        return cand[e.argmin()]


def langevin(steps=50, samples=128, start=0.1, end=1e-5, noise=0.5, clip=0.1):
    cand = low + (high - low) * torch.rand(samples, act)
    for i in range(steps):
        c = cand.clone().requires_grad_(True)
        (g,) = torch.autograd.grad(model(o, c.unsqueeze(0)).sum(), c)
        frac = 1 - i / steps
        lr = (start - end) * frac * frac + end
        delta = (lr * (0.5 * g + noise * torch.randn_like(g))).clamp(-clip * (high - low), clip * (high - low))
        cand = (cand - delta).clamp(low, high).detach()
    with torch.inference_mode():
        e = model(o, cand.unsqueeze(0))[0]
        return cand[e.argmin()]


def latency(f):
    for _ in range(3):
        f()
    lat = []
    for _ in range(calls):
        t = time.perf_counter()
        f()
        lat.append((time.perf_counter() - t) * 1e3)
    lat.sort()
    return lat[len(lat) // 2]


for p in model.parameters():
    p.requires_grad_(False)
print(json.dumps({"steps_per_s": steps / train_s, "ms_per_step": 1e3 * train_s / steps, "final_loss": loss,
                  "dfo_median_ms": latency(dfo), "langevin_median_ms": latency(langevin),
                  "torch": torch.__version__, "threads": torch.get_num_threads()}))
