"""Checks that LeRobot 0.4.4 loads a folder written by `mimic export lerobot-act` (of the
act_tiny_a fixture, imported) and reproduces the fixture's inference actions. Run in a venv with
`pip install lerobot==0.4.4`: python scripts/check/act_export_with_lerobot.py EXPORTED_DIR"""
import sys, json, torch
from safetensors.torch import load_file
from lerobot.policies.act.modeling_act import ACTPolicy
import os
fx = os.environ.get("ACT_FIXTURE", os.path.join(os.path.dirname(__file__), "../../tests/fixtures/act/act_tiny_a"))
p = ACTPolicy.from_pretrained(sys.argv[1]); p.eval()
inp = load_file(f"{fx}/inputs.safetensors"); out = load_file(f"{fx}/outputs.safetensors")
batch = {"observation.state": inp["observation.state"], "observation.images.top": inp["observation.images.top"]}
batch["observation.images"] = [batch["observation.images.top"]]
with torch.no_grad():
    a = p.model(batch)[0]
print(json.dumps({"max_abs_err_inference_actions": (a - out["inference_actions"]).abs().max().item()}))
