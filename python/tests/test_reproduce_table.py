"""scripts/reproduce_table.py: the records reproduce.sh commits, and the table built from them."""

import importlib.util
import json
import subprocess
import sys

from conftest import REPO

SCRIPT = REPO / "scripts" / "reproduce_table.py"
spec = importlib.util.spec_from_file_location("reproduce_table", SCRIPT)
rt = importlib.util.module_from_spec(spec)
spec.loader.exec_module(rt)


def fake_out(tmp_path):
    """What reproduce.sh leaves for row `own` (seed 0, its own run) and `other` (an
    evaluation-only row that evaluated own's run with other arguments), on 4 episodes."""
    out = tmp_path / "out"
    data = out / "data" / "ins_state_d0"
    (data / "meta").mkdir(parents=True)
    (data / "meta" / "info.json").write_text(json.dumps({"total_episodes": 48}))
    run = out / "runs" / "own_s0"
    run.mkdir(parents=True)
    (run / "config.toml").write_text(
        f'[run]\nseed = 0\n[dataset]\npath = "{data}"\n'
        '[policy]\ntype = "act"\nchunk_size = 50\nn_action_steps = 25\n'
        '[train]\nsteps = 1000\nbatch_size = 8\n')
    (run / "train_summary.json").write_text(json.dumps({"steps": 1000, "last_loss": 0.1, "best_held_out_loss": 0.2}))
    (out / "runs" / "own_s0.seconds").write_text("100.0\n150.0\n")
    evals = out / "evals"
    evals.mkdir()

    def report(successes):
        return {"task": "insertion", "episodes": 4, "success_rate": sum(successes) / 4, "errors": 0,
                "reached_stage": [1, 1, 0.5, 0.25], "mean_max_reward": 2.5,
                "per_episode": [{"seed": 100 + i, "success": ok, "max_reward": 4 if ok else 1}
                                for i, ok in enumerate(successes)]}

    (evals / "own_s0.json").write_text(json.dumps(report([True, True, False, False])))
    (evals / "own_s0.args").write_text("--set policy.n_action_steps=1 --set policy.temporal_ensemble_coeff=0.01\n")
    (evals / "own_s0.run").write_text("own_s0\n")
    (evals / "other_s0.json").write_text(json.dumps(report([True, False, True, True])))
    (evals / "other_s0.args").write_text("\n")
    (evals / "other_s0.run").write_text("own_s0\n")
    return out


def test_records_then_table(tmp_path):
    out = fake_out(tmp_path)
    results = tmp_path / "results"
    own = rt.record(out, "own", 0, results)
    rt.record(out, "other", 0, results)
    assert own["successes"] == 2 and own["episodes"] == 4 and own["demos"] == 48 and own["demo_seed"] == 0
    assert own["train_seconds"] == 250.0 and own["train_invocations"] == 2 and own["steps_per_second"] == 4.0
    assert own["policy"] == "ACT, state, ensembled m=0.01, 1000 steps of 8"
    assert own["config"]["train"]["steps"] == 1000
    # A record is all the table needs: the run and evaluation files can go.
    for f in (out / "evals").iterdir():
        f.unlink()
    table = rt.build(rt.load_records(results), ["own", "other"])
    assert [r["row"] for r in table] == ["own", "other"]
    other = table[1]["seeds"][0]
    # Episode by episode: both succeed on 100, only `other` on 102 and 103, only `own` on 101.
    assert {k: other["paired"][k] for k in ("both", "only_this", "only_base", "neither", "against")} == \
        {"both": 1, "only_this": 2, "only_base": 1, "neither": 0, "against": "own"}
    assert other["paired"]["mcnemar_p"] == 1.0
    md = rt.markdown(table)
    assert "| `own` | insertion | ACT, state, ensembled m=0.01, 1000 steps of 8 | 48 | 2/4 (s0/d0) | 50% |" in md
    assert "| 4.2 min | 4.0 |" in md
    assert "| `other` | insertion | ACT, state, 25 of 50 per chunk, 1000 steps of 8 | 48 | 3/4 (s0/d0) | 75% |" in md
    assert "runs of `own` | runs of `own` |" in md
    assert "- `other` against `own`: s0 1/2/1/0 (p 1.00)" in md


def test_rows_from_other_machines_stay_and_are_named(tmp_path):
    out = fake_out(tmp_path)
    results = tmp_path / "results"
    rt.record(out, "own", 0, results)
    old = {"row": "old", "task": "transfer_cube", "policy": "promp, closed-form fit", "train_seed": 1,
           "demo_seed": 1000, "demos": 50, "successes": 9, "episodes": 10, "commit": "abc1234",
           "machine": {"cpu": "Other CPU", "cores": 8}}
    (results / "old_s1.json").write_text(json.dumps(old))
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{rt.BEGIN}\nstale\n{rt.END}\nafter\n")
    code = subprocess.run([sys.executable, SCRIPT, "table", "--readme", readme, results, out / "t", "old"],
                          capture_output=True, text=True)
    assert code.returncode == 0, code.stderr
    text = readme.read_text()
    assert text.startswith(f"intro\n{rt.BEGIN}\nMeasured by `scripts/reproduce.sh` at commit ")
    assert "stale" not in text and text.endswith(f"{rt.END}\nafter\n")
    # Two rows measured in two places: the header names both, with the row of the second.
    header = text.splitlines()[2]
    assert ("at commit abc1234 on Other CPU (8 cores); `own` at commit" in header
            or "; `old` at commit abc1234 on Other CPU (8 cores)" in header), header
    assert text.index("| `old` |") < text.index("| `own` |")
    assert "| 9/10 (s1/d1000) | 90% | 60%-98% | - | - |" in text
    assert json.loads((out / "t" / "results.json").read_text())["rows"][0]["pooled_successes"] == 9


def test_a_bad_record_is_named(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    (results / "row_s0.json").write_text(json.dumps({"row": "row", "train_seed": 1}))
    run = subprocess.run([sys.executable, SCRIPT, "table", results, tmp_path / "t"], capture_output=True, text=True)
    assert run.returncode != 0
    assert f"{results / 'row_s0.json'} is not a reproduce.sh record" in run.stderr
    assert not (tmp_path / "t" / "results.md").exists()


def test_the_table_describes_a_row_from_its_config(tmp_path):
    """A record keeps the description it was written with; the table rebuilds it from the
    record's config (the learning rate and schedule included), so older records follow a change
    to describe(). A record without a config keeps its own."""
    out = fake_out(tmp_path)
    results = tmp_path / "results"
    rt.record(out, "own", 0, results)
    path = results / "own_s0.json"
    rec = json.loads(path.read_text())
    rec["policy"] = "a description from an older describe()"
    rec["config"]["train"]["optimizer"] = {"type": "adamw", "lr": 0.0002}
    rec["config"]["train"]["schedule"] = {"type": "warmup_cosine", "warmup_steps": 200}
    path.write_text(json.dumps(rec))
    old = {"row": "old", "task": "transfer_cube", "policy": "promp, closed-form fit", "train_seed": 0,
           "successes": 1, "episodes": 2}
    (results / "old_s0.json").write_text(json.dumps(old))
    table = rt.build(rt.load_records(results), ["own", "old"])
    assert table[0]["policy"] == "ACT, state, ensembled m=0.01, 1000 steps of 8, lr 2e-4 warmup-cosine"
    assert table[1]["policy"] == "promp, closed-form fit"
    rec["config"]["train"]["schedule"] = {"type": "constant"}
    rec["config"]["train"]["optimizer"]["lr"] = 0.00025
    assert rt.description(rec) == "ACT, state, ensembled m=0.01, 1000 steps of 8, constant lr 2.5e-4"
    rec["config"]["train"]["ema_decay"] = 0.999
    assert rt.description(rec) == "ACT, state, ensembled m=0.01, 1000 steps of 8, constant lr 2.5e-4, weight average 0.999"
