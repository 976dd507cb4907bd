"""The ACT benchmark's LeRobot side: ACTPolicy (LeRobot 0.4.4, ResNet18 without pretrained
weights, defaults otherwise) at the same width, feed-forward, chunk, image size and batch as
`mimic bench act`; AdamW + clip_grad_norm 10 training step on a random normalized batch, and a
single-observation model forward (latent zero). Also counts the floating-point operations of one
training step (forward and backward) and of one inference forward with PyTorch's FlopCounterMode
(products and convolutions, 2 per multiply-add), after the timing, for both sides' GFLOP/s.
Prints one JSON line.
Usage: bench_act_lerobot.py H W DIM FF CHUNK BATCH STEPS CALLS"""
import json
import sys
import time

import torch
from torch.utils.flop_counter import FlopCounterMode
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy

h, w, dim, ff, chunk, batch, steps, calls = (int(x) for x in sys.argv[1:9])
torch.manual_seed(0)
torch.set_num_threads(2)
cfg = ACTConfig(
    chunk_size=chunk, n_action_steps=chunk, dim_model=dim, dim_feedforward=ff, pretrained_backbone_weights=None,
    input_features={
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(14,)),
        "observation.images.top": PolicyFeature(type=FeatureType.VISUAL, shape=(3, h, w)),
    },
    output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(14,))},
)
policy = ACTPolicy(cfg)
policy.train()
opt = torch.optim.AdamW(policy.parameters(), lr=1e-5, weight_decay=1e-4)
b = {
    "observation.state": torch.randn(batch, 14),
    "observation.images.top": torch.rand(batch, 3, h, w),
    "action": torch.randn(batch, chunk, 14),
    "action_is_pad": torch.zeros(batch, chunk, dtype=torch.bool),
}
b["observation.images"] = [b["observation.images.top"]]


def step():
    actions_hat, (mu, log_sigma_x2) = policy.model(b)
    l1 = (torch.abs(b["action"] - actions_hat) * ~b["action_is_pad"].unsqueeze(-1)).mean()
    kld = (-0.5 * (1 + log_sigma_x2 - mu.pow(2) - log_sigma_x2.exp())).sum(-1).mean()
    loss = l1 + 10.0 * kld
    opt.zero_grad()
    loss.backward()
    torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
    opt.step()
    return loss.item()


for _ in range(2):
    step()
t = time.perf_counter()
for _ in range(steps):
    step()
train_ms = 1e3 * (time.perf_counter() - t) / steps
policy.eval()
one = {"observation.state": torch.randn(1, 14), "observation.images.top": torch.rand(1, 3, h, w)}
one["observation.images"] = [one["observation.images.top"]]
with torch.inference_mode():
    policy.model(one)
    t = time.perf_counter()
    for _ in range(calls):
        policy.model(one)
    infer_ms = 1e3 * (time.perf_counter() - t) / calls
    with FlopCounterMode(display=False) as count:
        policy.model(one)
    infer_flops = count.get_total_flops()
policy.train()
with FlopCounterMode(display=False) as count:
    step()
train_flops = count.get_total_flops()
print(json.dumps({"params": sum(p.numel() for p in policy.parameters()), "train_ms_per_step": train_ms, "inference_ms": infer_ms,
                  "train_flops": train_flops, "inference_flops": infer_flops}))
