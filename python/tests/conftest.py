"""Shared set-up of the Python package's tests (run by scripts/test.sh in third_party/venv)."""

from pathlib import Path

import pytest

import mimic

REPO = Path(__file__).resolve().parents[2]
FIXTURES = REPO / "tests" / "fixtures"


@pytest.fixture(scope="session")
def state_demos(tmp_path_factory):
    """Four scripted transfer-cube episodes without cameras (a few seconds to record)."""
    out = tmp_path_factory.mktemp("data") / "tc_state"
    report = mimic.record("transfer_cube", out, episodes=4, no_images=True, seed=7)
    assert report["kept"] == 4 and report["dataset"] == str(out)
    return out


@pytest.fixture(scope="session")
def bc_run(tmp_path_factory, state_demos):
    """A tiny BC policy trained on the state demos through mimic.train."""
    runs = tmp_path_factory.mktemp("runs")
    config = runs / "bc_tiny.toml"
    config.write_text(
        f"""
[run]
name = "bc_tiny"
seed = 3
output_dir = "{runs}"

[dataset]
path = "{state_demos}"
held_out_fraction = 0.25

[policy]
type = "bc"
hidden = [64, 64]

[train]
steps = 300
batch_size = 64
log_every = 100
checkpoint_every = 300
eval_every = 300

[train.optimizer]
type = "adamw"
lr = 1e-3
"""
    )
    summary = mimic.train(config, ["train.steps=300"], threads=1)
    return config, summary
