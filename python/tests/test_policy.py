"""mimic.load_policy, mimic.train and mimic.eval_sim."""

import gymnasium
import numpy as np
import pytest

import mimic
from conftest import FIXTURES


def test_train_returns_the_summary(bc_run):
    _, summary = bc_run
    assert summary["steps"] == 300 and not summary["interrupted"]
    assert np.isfinite(summary["last_loss"])


def test_eval_sim_returns_the_report(bc_run):
    _, summary = bc_run
    report = mimic.eval_sim(summary["run_dir"], task="transfer_cube", episodes=2, seed=1, workers=2)
    assert report["episodes"] == 2 and len(report["per_episode"]) == 2
    assert 0.0 <= report["success_rate"] <= 1.0
    scripted = mimic.eval_sim(policy="scripted", task="transfer_cube", episodes=1, seed=1)
    assert scripted["success_rate"] == 1.0
    with pytest.raises(ValueError, match="checkpoint"):
        mimic.eval_sim(task="transfer_cube")
    with pytest.raises(ValueError, match="not a mimic checkpoint"):
        mimic.eval_sim("/nonexistent/run", task="transfer_cube", episodes=1)


def test_a_trained_bc_acts_on_gymnasium_observations(bc_run):
    _, summary = bc_run
    policy = mimic.load_policy(summary["run_dir"])
    env = gymnasium.make("mimic/AlohaTransferCube-v0", obs_type="state")
    obs, _ = env.reset(seed=2)
    a = policy.act(obs)
    assert a.dtype == np.float32 and a.shape == (14,) and np.isfinite(a).all()
    # A deterministic policy: the same observation, the same action.
    np.testing.assert_array_equal(policy.act(obs), a)
    with pytest.raises(ValueError, match="agent_pos"):
        policy.act({"top": np.zeros((4, 4, 3), np.uint8)})
    env.close()


def test_the_imported_lerobot_act(tmp_path):
    ckpt = tmp_path / "act_tiny_a"
    imported = mimic.import_lerobot_act(FIXTURES / "act" / "act_tiny_a" / "policy", ckpt)
    assert imported["checkpoint"] == str(ckpt) and imported["params"] > 0
    policy = mimic.load_policy(ckpt)
    rng = np.random.default_rng(0)
    obs = {"agent_pos": rng.normal(0, 0.3, 14), "pixels": {"top": rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)}}
    chunk = policy.chunk(obs)
    assert chunk.shape == (10, 14) and chunk.dtype == np.float32 and np.isfinite(chunk).all()
    policy.reset()
    first = policy.act(obs)
    # The first action of an episode is the first row of the chunk predicted for its observation.
    np.testing.assert_allclose(first, chunk[0], rtol=0, atol=1e-6)
    ensembled = mimic.load_policy(ckpt, ["policy.n_action_steps=1", "policy.temporal_ensemble_coeff=0.01"])
    np.testing.assert_allclose(ensembled.act(obs), chunk[0], atol=1e-6)
    with pytest.raises(ValueError, match="imported ACT takes only"):
        mimic.load_policy(ckpt, ["policy.dropout=0.5"])


@pytest.mark.parametrize("kind", ["promp", "dmp"])
def test_movement_primitives_act_through_the_same_interface(tmp_path, state_demos, kind):
    config = tmp_path / f"{kind}.toml"
    config.write_text(
        f"""
[run]
name = "{kind}_tiny"
output_dir = "{tmp_path}"
[dataset]
path = "{state_demos}"
held_out_fraction = 0.25
[policy]
type = "{kind}"
"""
    )
    summary = mimic.train(config)
    assert summary["run_dir"].endswith(f"{kind}_tiny")
    policy = mimic.load_policy(summary["run_dir"])
    env = gymnasium.make("mimic/AlohaTransferCube-v0", obs_type="state")
    obs, _ = env.reset(seed=3)
    policy.reset()
    first = policy.act(obs)
    assert first.shape == (14,) and np.isfinite(first).all()
    # A primitive replays a trajectory in time: the targets move along it, step by step.
    later = [policy.act(env.step(first)[0]) for _ in range(30)][-1]
    assert np.abs(later - first).max() > 1e-3
    env.close()


def _bc_table(tmp_path, state_demos, **policy):
    return {
        "run": {"name": "bc_dict", "seed": 3, "output_dir": str(tmp_path)},
        "dataset": {"path": str(state_demos), "held_out_fraction": 0.25},
        "policy": {"type": "bc", "hidden": [32, 32], **policy},
        "train": {"steps": 20, "batch_size": 32, "log_every": 10, "checkpoint_every": 20, "eval_every": 20},
    }


def test_train_takes_a_dict_and_eval_offline_reads_its_run(tmp_path, state_demos):
    summary = mimic.train(_bc_table(tmp_path, state_demos))
    assert summary["steps"] == 20 and summary["run_dir"] == str(tmp_path / "bc_dict")
    report = mimic.eval_offline(summary["run_dir"], plot=str(tmp_path / "offline.svg"))
    assert report["frames"] > 0 and np.isfinite(report["mse"]) and len(report["per_joint_mse"]) == 14
    assert (tmp_path / "offline.svg").is_file()


def test_dagger_adds_labelled_rollouts_and_reports_each_round(tmp_path, state_demos):
    table = _bc_table(tmp_path, state_demos)
    table["run"]["name"] = "dagger"
    table["eval"] = {"episodes": 1}
    report = mimic.dagger(table, rounds=1, episodes=1, beta=0.0)
    rounds = report["rounds"]
    assert [r["round"] for r in rounds] == [0, 1] and not report["interrupted"]
    assert (rounds[0]["episodes"], rounds[1]["episodes"], rounds[1]["rollouts"]) == (4, 5, 1)
    assert rounds[1]["frames"] == 5 * 400 and rounds[1]["eval_episodes"] == 1
    assert (tmp_path / "dagger" / "dagger.json").is_file() and (tmp_path / "dagger" / "data" / "round_01" / "meta" / "info.json").is_file()
    with pytest.raises(mimic.MimicError, match="beta must be in"):
        mimic.dagger(table, overrides=["run.name=dagger_bad"], beta=2.0)
    assert not (tmp_path / "dagger_bad").exists()


def test_a_bad_key_raises_mimic_error_naming_it(tmp_path, state_demos):
    with pytest.raises(mimic.MimicError, match=r"policy\.hiden") as caught:
        mimic.train(_bc_table(tmp_path, state_demos, hiden=[8]))
    assert isinstance(caught.value, ValueError)
    assert not (tmp_path / "bc_dict").exists()
    with pytest.raises(mimic.MimicError, match="episodes"):
        mimic.record("transfer_cube", tmp_path / "none", episodes=0)
    assert not (tmp_path / "none").exists()
    with pytest.raises(mimic.MimicError, match="unknown field `episode`"):
        mimic.eval_sim(policy="scripted", episode=3)


def test_mimic_and_the_mujoco_package_share_a_process():
    # mimic is imported (its MuJoCo loaded) first; the `mujoco` package then loads its own
    # library and plugins, and both step their models in this one process.
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body pos='0 0 1'><freejoint/><geom size='0.1'/></body></worldbody></mujoco>")
    data = mujoco.MjData(model)
    for _ in range(10):
        mujoco.mj_step(model, data)
    assert data.qpos[2] < 1.0
    env = gymnasium.make("mimic/AlohaInsertion-v0", obs_type="state")
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.zeros(14))
    assert obs["agent_pos"].shape == (14,)
    env.close()


def test_ctrl_c_stops_training_at_its_next_step_and_the_run_resumes(tmp_path, state_demos):
    import json
    import signal
    import subprocess
    import sys
    import time

    table = _bc_table(tmp_path, state_demos)
    table["train"].update({"steps": 1_000_000, "log_every": 1, "eval_every": 1_000_000, "checkpoint_every": 1_000_000})
    script = tmp_path / "long.py"
    # Python leaves SIGINT ignored when it starts ignored (a test run from a background job of a
    # non-interactive shell, `scripts/test.sh &`): the child sets the handler that raises
    # KeyboardInterrupt, as an interactive Python has it.
    script.write_text(
        "import json, signal, sys, mimic\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        f"table = json.loads({json.dumps(json.dumps(table))})\n"
        "try:\n    mimic.train(table)\nexcept KeyboardInterrupt:\n    print('interrupted', flush=True)\n    sys.exit(3)\n"
    )
    run = tmp_path / "bc_dict"
    child = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (run / "metrics.jsonl").is_file() and time.monotonic() < deadline and child.poll() is None:
        time.sleep(0.1)
    assert child.poll() is None, child.communicate()
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=120)
    assert child.returncode == 3 and "interrupted" in out, (child.returncode, out, err)
    steps = sorted(p.name for p in (run / "checkpoints").iterdir())
    assert steps, "a checkpoint was saved at the step it stopped"
    stopped = int(steps[-1].split("_")[1])
    assert 0 < stopped < 1_000_000
    resumed = mimic.train(resume=run, overrides=[f"train.steps={stopped + 3}"])
    assert resumed["steps"] == stopped + 3 and not resumed["interrupted"]


def _scalars(tb_dir):
    """Every scalar of a run's TensorBoard folder, read by TensorBoard's own reader: {tag: {step: value}}."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tb_dir), size_guidance={"scalars": 0})
    acc.Reload()
    out = {}
    for tag in acc.Tags()["scalars"]:
        points = acc.Scalars(tag)
        steps = [p.step for p in points]
        assert len(steps) == len(set(steps)), f"{tag}: a step twice: {steps}"
        out[tag] = {p.step: p.value for p in points}
    return out


def _jsonl_scalars(path):
    import json

    out = {}
    for line in path.read_text().splitlines():
        row = json.loads(line)
        for k, v in row.items():
            if k != "step" and isinstance(v, (int, float)) and not isinstance(v, bool):
                out.setdefault(k, {})[row["step"]] = float(np.float32(v))
    return out


@pytest.fixture(scope="session")
def camera_demos(tmp_path_factory):
    """Two scripted transfer-cube episodes with the top camera at 48x64."""
    out = tmp_path_factory.mktemp("data") / "tc_camera"
    report = mimic.record("transfer_cube", out, episodes=2, width=64, height=48, render_quality="fast", seed=5)
    assert report["kept"] == 2
    return out


def _camera_act_table(tmp_path, camera_demos):
    return {
        "run": {"name": "act_camera", "output_dir": str(tmp_path)},
        "dataset": {"path": str(camera_demos), "held_out_episodes": [1]},
        "policy": {"type": "act", "chunk_size": 8, "n_action_steps": 4, "backbone": "small", "dim_model": 32, "n_heads": 4,
                   "dim_feedforward": 64, "n_encoder_layers": 1, "n_vae_encoder_layers": 1, "latent_dim": 4},
        "train": {"batch_size": 4},
    }


@pytest.mark.parametrize("policy", ["state_bc", "camera_act"])
def test_tensorboard_shows_one_curve_across_a_kill_and_a_resume(tmp_path, request, policy):
    import json
    import os
    import subprocess
    import sys

    if policy == "state_bc":
        table, run = _bc_table(tmp_path, request.getfixturevalue("state_demos")), tmp_path / "bc_dict"
    else:
        table, run = _camera_act_table(tmp_path, request.getfixturevalue("camera_demos")), tmp_path / "act_camera"
    table["train"].update({"steps": 40, "log_every": 5, "checkpoint_every": 20, "eval_every": 10})
    # The first try dies at step 27 (after its checkpoint at 20, its rows up to 25 logged).
    script = f"import json, mimic\nmimic.train(json.loads({json.dumps(json.dumps(table))}))\n"
    killed = subprocess.run([sys.executable, "-c", script], env={**os.environ, "MIMIC_FAULT": "train.step:kill@27"}, capture_output=True, text=True, timeout=300)
    assert killed.returncode != 0, killed.stderr
    before = _scalars(run / "tb")
    assert max(before["loss"]) == 25, before["loss"]
    summary = mimic.train(resume=run)
    assert summary["steps"] == 40
    seen, logged = _scalars(run / "tb"), _jsonl_scalars(run / "metrics.jsonl")
    for tag in ("loss", "lr", "grad_norm", "steps_per_s", "held_out_loss") + (("l1", "kld") if policy == "camera_act" else ()):
        assert tag in seen, sorted(seen)
    # Every number of metrics.jsonl at its step, once: the killed try's steps after its
    # checkpoint (25) are replaced by the resumed run's.
    assert seen.keys() == logged.keys(), (sorted(seen), sorted(logged))
    for tag, points in logged.items():
        assert seen[tag] == points, tag
    assert sorted(seen["loss"]) == list(range(5, 45, 5))
    assert sorted(seen["held_out_loss"]) == [10, 20, 30, 40]


def test_tensorboard_off(tmp_path, state_demos):
    table = _bc_table(tmp_path, state_demos)
    table["train"]["tensorboard"] = False
    mimic.train(table)
    assert not (tmp_path / "bc_dict" / "tb").exists()


def test_the_success_curve_goes_to_tensorboard_and_the_report_page(tmp_path, state_demos):
    import json

    table = _bc_table(tmp_path, state_demos)
    table["train"].update({"checkpoint_every": 10, "keep_last": 5})
    run = tmp_path / "bc_dict"
    mimic.train(table)
    curve = mimic.eval_sim(run, all_checkpoints=True, episodes=2, max_steps=30, seed=3)
    assert [r["step"] for r in curve["checkpoints"]] == [10, 20, 20]
    assert curve == json.loads((run / "success_curve.json").read_text())
    for _ in range(2):  # a second evaluation replaces the curve in TensorBoard, not adds to it
        mimic.eval_sim(run, all_checkpoints=True, episodes=2, max_steps=30, seed=3)
    seen = _scalars(run / "tb" / "eval")
    expected = {r["step"]: r["success_rate"] for r in curve["checkpoints"] if not r["best"]}
    assert seen["success_rate"] == pytest.approx(expected), seen
    assert sorted(seen["reached_stage_1"]) == [10, 20]
    page = mimic.report(run)
    assert page["path"] == str(run / "report.html") and page["runs"] == 1 and page["plots"] >= 1
    html = (run / "report.html").read_text()
    assert "closed-loop success by checkpoint" in html and "<script" not in html
    with pytest.raises(mimic.MimicError, match="not a run folder"):
        mimic.report(tmp_path)
