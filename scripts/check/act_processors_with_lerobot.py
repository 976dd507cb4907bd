"""LeRobot's side of scripts/check/act_processors_with_lerobot.sh (run in a venv with
`pip install lerobot==0.4.4`): loads EXPORTED (a `mimic export lerobot-act` folder) with
ACTPolicy.from_pretrained and its processors with make_pre_post_processors, runs
predict_action_chunk on the unnormalized observations of CASES.npz through the processors, and
prints the largest difference from the chunks mimic predicted for them (as JSON).
Usage: python check_act_processors_with_lerobot.py EXPORTED CASES.npz"""
import json
import sys

import numpy as np
import torch
from lerobot.policies.act.modeling_act import ACTPolicy
from lerobot.policies.factory import make_pre_post_processors

exported, cases = sys.argv[1], np.load(sys.argv[2])
policy = ACTPolicy.from_pretrained(exported)
policy.eval()
pre, post = make_pre_post_processors(policy.config, pretrained_path=exported)
image_keys = list(policy.config.image_features)


def lerobot_chunk(state, images):
    obs = {"observation.state": torch.from_numpy(state).float()}
    for key, img in zip(image_keys, images):
        obs[key] = torch.from_numpy(img).float().permute(2, 0, 1) / 255.0  # HWC uint8 -> CHW [0, 1]
    with torch.no_grad():
        batch = pre(obs)
        chunk = policy.predict_action_chunk(batch)
        return post(chunk)[0].numpy()


worst = 0.0
for i in range(len(cases["state"])):
    got = lerobot_chunk(cases["state"][i], [cases["image"][i]])
    worst = max(worst, float(np.abs(got - cases["mimic_chunk"][i]).max()))
# The same policy on gym-aloha's 480x640 frames: the pre-processor resizes them to the training size.
big = np.repeat(np.repeat(cases["image"][0], 480 // cases["image"].shape[1], axis=0), 640 // cases["image"].shape[2], axis=1)
full = lerobot_chunk(cases["state"][0], [big])
print(json.dumps({
    "cases": int(len(cases["state"])),
    "max_abs_err_unnormalized_chunk": worst,
    "action_scale": float(np.abs(cases["mimic_chunk"]).max()),
    "chunk_from_480x640_frame_shape": list(full.shape),
    "max_abs_diff_480x640_upsampled_vs_training_size": float(np.abs(full - cases["mimic_chunk"][0]).max()),
}))
