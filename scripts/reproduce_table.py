#!/usr/bin/env python3
"""The results of scripts/reproduce.sh: one committed record per evaluated seed, and the table.

    reproduce_table.py record OUT ROW SEED RESULTS
        Reads what reproduce.sh left under OUT for ROW's training seed SEED and writes
        RESULTS/<ROW>_s<SEED>.json (atomically): OUT/evals/<ROW>_s<SEED>.json (the
        `mimic eval sim --json` report), .args (the extra `eval sim` arguments) and .run (the run
        it evaluated: an evaluation-only row reads another row's run), and from that run
        OUT/runs/<run>/config.toml (the resolved config), train_summary.json (neural policies),
        OUT/runs/<run>.seconds (wall time of every training invocation) and the dataset's
        meta/info.json (how many demos were kept).

    reproduce_table.py table [--readme FILE] RESULTS OUT [ROW ...]
        Builds the table from every record in RESULTS (rows named first in that order, then the
        rest by name) and writes OUT/results.json and OUT/results.md. With --readme, the table
        also replaces what stands between the lines `<!-- reproduce.sh results -->` and
        `<!-- end of reproduce.sh results -->` of FILE.

The records live in the repository (results/reproduce/), so the table survives the machine that
measured it, and a later run that adds or re-measures a row rebuilds the whole table: checkpoints
and datasets (large, git-ignored) are not needed for that.
"""
import datetime
import json
import math
import os
import platform
import re
import subprocess
import sys
import tomllib
from pathlib import Path


def wilson(k, n, z=1.96):
    if n == 0:
        return [0.0, 1.0]
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return [max(0.0, c - h), min(1.0, c + h)]


def mcnemar_exact(b, c):
    """Two-sided exact McNemar p-value: b and c are the discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, i) for i in range(min(b, c) + 1)) / 2 ** n
    return min(1.0, 2 * tail)


def paired(this_episodes, base_episodes):
    """Episode-by-episode comparison of two evaluations on the same episode seeds, or None.

    Each argument is a report's `per_episode` list (dicts with `seed` and `success`)."""
    a = {e["seed"]: e["success"] for e in this_episodes or []}
    b = {e["seed"]: e["success"] for e in base_episodes or []}
    if not a or set(a) != set(b):
        return None
    both = sum(1 for k in a if a[k] and b[k])
    only_this = sum(1 for k in a if a[k] and not b[k])
    only_base = sum(1 for k in a if b[k] and not a[k])
    return {"both": both, "only_this": only_this, "only_base": only_base,
            "neither": len(a) - both - only_this - only_base,
            "mcnemar_p": mcnemar_exact(only_this, only_base)}


def demo_count(cfg):
    """Episodes in the dataset a run learned from (its meta/info.json), or None."""
    try:
        info = json.loads((Path(cfg["dataset"]["path"]) / "meta" / "info.json").read_text())
        return int(info["total_episodes"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def cpuinfo(field):
    # The first value of `field` in /proc/cpuinfo, or None.
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith(field):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def cpu_model():
    return cpuinfo("model name") or platform.processor() or "unknown"


def cpu_simd():
    # The widest x86 vector set the CPU has: burn's kernels pick theirs at run time, so AVX2 and
    # AVX-512 machines give different bits for the same run.
    flags = cpuinfo("flags")
    if flags is None:
        return None
    flags = set(flags.split())
    return "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else "no AVX2"


def git_commit():
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout.strip()
        return out + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def record_commit(rec):
    """The commit a record's figures come from: the evaluating build's, where the record names
    it, else the checkout's when it was written."""
    m = re.search(r"\(commit ([0-9a-f]+(?:\+changes)?)\)", rec.get("mimic") or "")
    return m.group(1) if m else rec.get("commit", "unknown")


def schedule(t):
    """The learning rate and its schedule, from a resolved config's [train] ("" when the config
    does not say: records written before records kept their config)."""
    lr = t.get("optimizer", {}).get("lr")
    kind = t.get("schedule", {}).get("type")
    if lr is None or kind is None:
        return ""
    mantissa, exponent = f"{lr:e}".split("e")
    lr = f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    ema = f", weight average {t['ema_decay']}" if t.get("ema_decay") else ""
    if kind == "constant":
        return f", constant lr {lr}{ema}"
    if kind == "warmup_cosine":
        return f", lr {lr} warmup-cosine{ema}"
    return f", lr {lr} {kind}{ema}"


def eval_sets(eval_args):
    """The `--set policy.KEY=VALUE` settings among a row's extra `eval sim` arguments."""
    return {a.split("=", 1)[0].removeprefix("policy."): a.split("=", 1)[1]
            for a in eval_args if a.startswith("policy.") and "=" in a}


def description(rec):
    """A record's policy description, rebuilt from its config where it keeps one (so a change to
    describe() reaches every row), else the one written with it."""
    cfg = rec.get("config")
    return describe(cfg, eval_sets(rec.get("eval_args", []))) if cfg else rec["policy"]


def describe(cfg, sets):
    p, t = cfg["policy"], cfg.get("train", {})
    kind = p["type"]
    if kind in ("promp", "dmp"):
        return f"{kind}, closed-form fit"
    if kind == "act":
        what = "ACT, camera " + "+".join(p.get("cameras", [])) if p.get("cameras") else "ACT, state"
        size = cfg["dataset"].get("image_size")
        if size and p.get("cameras"):
            what += f" {size[0]}x{size[1]}, {p.get('backbone', 'resnet18')}"
            if p.get("backbone_norm") == "group_norm":
                what += " with group norm"
        if t.get("augment_shift"):
            what += f", random shifts of {t['augment_shift']} px"
        te = p.get("temporal_ensemble_coeff")
        if "temporal_ensemble_coeff" in sets:
            te = sets["temporal_ensemble_coeff"]
        acting = f"ensembled m={te}" if te is not None else f"{sets.get('n_action_steps', p.get('n_action_steps', p.get('chunk_size')))} of {p.get('chunk_size')} per chunk"
        return f"{what}, {acting}, {t.get('steps')} steps of {t.get('batch_size')}{schedule(t)}"
    if kind == "bc":
        return f"BC MLP {p.get('hidden')}, {p.get('loss', 'mse')}, {t.get('steps')} steps of {t.get('batch_size')}{schedule(t)}"
    if kind == "ibc":
        return f"IBC, {p.get('inference', 'dfo')} inference, {t.get('steps')} steps of {t.get('batch_size')}"
    return kind


def write_atomic(path, text):
    """Writes PATH whole or not at all (a temporary beside it, then a rename)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_json(path, value):
    write_atomic(path, json.dumps(value, indent=2) + "\n")


def record(out, row, seed, results):
    """The record of ROW's seed SEED from what reproduce.sh left under OUT."""
    stem = f"{row}_s{seed}"
    evals, runs = out / "evals", out / "runs"
    ev = evals / f"{stem}.json"
    run_file = evals / f"{stem}.run"
    run_id = run_file.read_text().strip() if run_file.exists() else stem
    run = runs / run_id
    def read(path, parse):
        try:
            return parse(path.read_text())
        except (OSError, ValueError) as e:
            sys.exit(f"reproduce_table: cannot record {stem}: {path}: {e}")
    report = read(ev, json.loads)
    cfg = read(run / "config.toml", tomllib.loads)
    summary = read(run / "train_summary.json", json.loads) if (run / "train_summary.json").exists() else {}
    seconds_file = runs / f"{run_id}.seconds"
    times = [float(x) for x in seconds_file.read_text().split()] if seconds_file.exists() else []
    # How the policy acted: the extra `eval sim` arguments, among them `--set policy.KEY=VALUE`.
    args_file = evals / f"{stem}.args"
    eval_args = args_file.read_text().split() if args_file.exists() else []
    sets = eval_sets(eval_args)
    n = report["episodes"]
    k = round(report["success_rate"] * n)
    steps = summary.get("steps")
    seconds = sum(times) if times else None
    # A DAgger row's run is its last round (RUN/round_NN): the demonstrations are round 0's data,
    # and the rounds' figures come from RUN/dagger.json.
    dagger = None
    demo_cfg = cfg
    if re.search(r"/round_\d+$", run_id):
        top = runs / run_id.rsplit("/", 1)[0]
        demo_cfg = read(top / "round_00" / "config.toml", tomllib.loads)
        rounds = read(top / "dagger.json", json.loads)["rounds"]
        dagger = [{k: r[k] for k in ("round", "beta", "episodes", "frames", "rollouts", "rollout_successes", "success_rate", "success_ci95", "eval_episodes", "seconds")}
                  for r in rounds]
    demo_seed = re.search(r"_d(\d+)$", demo_cfg["dataset"]["path"])
    rec = {
        "row": row,
        "task": report["task"],
        "policy": describe(cfg, sets),
        "policy_type": cfg["policy"]["type"],
        "eval_args": eval_args,
        "run": run_id,
        "trained_by": re.sub(r"_s\d+(/round_\d+)?$", "", run_id),
        "train_seed": cfg["run"].get("seed", 0),
        "demo_seed": int(demo_seed.group(1)) if demo_seed else None,
        "demos": demo_count(demo_cfg),
        "dagger_rounds": dagger,
        "successes": k,
        "episodes": n,
        "mean_max_reward": report.get("mean_max_reward"),
        "reached_stage": report.get("reached_stage"),
        "eval_errors": report.get("errors"),
        "per_episode": [{"seed": e["seed"], "success": e["success"], "max_reward": e.get("max_reward")}
                        for e in report.get("per_episode", [])],
        "train_seconds": seconds,
        "train_invocations": len(times),
        "steps": steps,
        "steps_per_second": (steps / seconds) if steps and seconds else None,
        "last_loss": summary.get("last_loss"),
        "best_held_out_loss": summary.get("best_held_out_loss"),
        "commit": git_commit(),
        # `mimic --version` of the build that evaluated the run (reproduce.sh passes it), which
        # names the commit it was built from: with MIMIC_BIN it can differ from the checkout's.
        "mimic": os.environ.get("MIMIC_VERSION"),
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "simd": cpu_simd(), "system": platform.platform()},
        "recorded": datetime.date.today().isoformat(),
        "config": cfg,
    }
    results.mkdir(parents=True, exist_ok=True)
    write_json(results / f"{stem}.json", rec)
    return rec


def load_records(results):
    recs = []
    for path in sorted(results.glob("*.json")):
        try:
            rec = json.loads(path.read_text())
            if f"{rec['row']}_s{rec['train_seed']}.json" != path.name:
                raise ValueError(f"it names row {rec['row']} seed {rec['train_seed']}")
            for key in ("task", "policy", "successes", "episodes"):
                rec[key]
        except (OSError, ValueError, KeyError, TypeError) as e:
            sys.exit(f"reproduce_table: {path} is not a reproduce.sh record: {e}")
        recs.append(rec)
    return recs


def build(recs, order):
    by_row = {}
    for r in recs:
        by_row.setdefault(r["row"], []).append(r)
    own = {(r["row"], r["train_seed"]): r for r in recs}
    table = []
    rank = {name: i for i, name in enumerate(order)}
    for row, seeds in sorted(by_row.items(), key=lambda kv: (rank.get(kv[0], len(rank)), kv[0])):
        seeds = sorted(seeds, key=lambda x: x["train_seed"])
        for s in seeds:
            s["success_rate"] = s["successes"] / s["episodes"]
            s["wilson95"] = wilson(s["successes"], s["episodes"])
            # An evaluation-only row beside the row that trained its run, on the same episodes.
            trained_by = s.get("trained_by", row)
            base = own.get((trained_by, s["train_seed"]))
            if trained_by != row and base is not None:
                p = paired(s.get("per_episode"), base.get("per_episode")) or s.get("paired")
                if p is not None:
                    p["against"] = s["trained_by"]
                s["paired"] = p
            else:
                s.setdefault("paired", None)
        rates = [x["success_rate"] for x in seeds]
        k = sum(x["successes"] for x in seeds)
        n = sum(x["episodes"] for x in seeds)
        table.append({
            "row": row,
            "task": seeds[-1]["task"],
            "policy": description(seeds[-1]),
            "commits": sorted({record_commit(x) for x in seeds}),
            "seeds": seeds,
            "mean_success": sum(rates) / len(rates),
            "min_success": min(rates),
            "max_success": max(rates),
            "pooled_successes": k,
            "pooled_episodes": n,
            "pooled_wilson95": wilson(k, n),
        })
    return table


def machine_name(m):
    # Records from before the vector set was kept say only the cores.
    simd = f", {m['simd']}" if m.get("simd") else ""
    return f"{m['cpu']} ({m['cores']} cores{simd})"


def markdown(table):
    pct = lambda x: f"{100 * x:.0f}%"
    # Where each row was measured: its commits and machines; the most common pair heads the line.
    def where(r):
        machines = sorted({machine_name(x["machine"]) for x in r["seeds"] if x.get("machine")})
        return f"at commit {', '.join(r['commits'])} on {', '.join(machines) or 'an unrecorded machine'}"
    places = {r["row"]: where(r) for r in table}
    count = {}
    for w in places.values():
        count[w] = count.get(w, 0) + 1
    main_where = max(count, key=lambda w: (count[w], w)) if count else "nowhere yet"
    others = {}
    for row, w in places.items():
        if w != main_where:
            others.setdefault(w, []).append(f"`{row}`")
    at = main_where + "".join(f"; {', '.join(rows)} {w}" for w, rows in others.items())
    lines = [
        f"Measured by `scripts/reproduce.sh` {at}.",
        "",
        "| result | task | policy | demos per seed | success per training seed (demo seed) | mean (range) | pooled 95% CI | training time per seed (wall) | steps/s (wall) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in table:
        per = ", ".join(f"{x['successes']}/{x['episodes']} (s{x['train_seed']}/d{x['demo_seed']})" for x in r["seeds"])
        times = [x["train_seconds"] for x in r["seeds"] if x.get("train_seconds") is not None]
        if times:
            fmt = (lambda t: f"{t:.1f} s") if max(times) < 60 else (lambda t: f"{t / 60:.1f} min")
            tt = ", ".join(fmt(t) for t in times)
        else:
            tt = "-"
        sps = [x["steps_per_second"] for x in r["seeds"] if x.get("steps_per_second")]
        sp = ", ".join(f"{v:.1f}" for v in sps) if sps else "-"
        borrowed = {x.get("trained_by", r["row"]) for x in r["seeds"]} - {r["row"]}
        if borrowed:
            # An evaluation-only row: its training is the other row's.
            tt = sp = "runs of " + ", ".join(f"`{b}`" for b in sorted(borrowed))
        rng = f"{pct(r['mean_success'])} ({pct(r['min_success'])}-{pct(r['max_success'])})" if len(r["seeds"]) > 1 else pct(r["mean_success"])
        ci = f"{pct(r['pooled_wilson95'][0])}-{pct(r['pooled_wilson95'][1])}"
        demos = ", ".join(str(x["demos"]) if x.get("demos") is not None else "?" for x in r["seeds"])
        lines.append(f"| `{r['row']}` | {r['task']} | {r['policy']} | {demos} | {per} | {rng} | {ci} | {tt} | {sp} |")
    compared = [r for r in table if any(x["paired"] for x in r["seeds"])]
    if compared:
        lines += ["", "Evaluation-only rows beside the row whose checkpoints they evaluate, on the same episodes "
                  "(both succeed / only this row / only the other row / neither; exact McNemar p):", ""]
        for r in compared:
            against = next(x["paired"]["against"] for x in r["seeds"] if x["paired"])
            per = ", ".join(
                f"s{x['train_seed']} {p['both']}/{p['only_this']}/{p['only_base']}/{p['neither']} (p {p['mcnemar_p']:.2f})"
                for x in r["seeds"] if (p := x["paired"]))
            lines.append(f"- `{r['row']}` against `{against}`: {per}")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- reproduce.sh results -->", "<!-- end of reproduce.sh results -->"


def splice(readme, md):
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        sys.exit(f"reproduce_table: {readme} has no {BEGIN} ... {END} block to replace")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    write_atomic(readme, head + BEGIN + "\n" + md + END + tail)


USAGE = "usage: reproduce_table.py record OUT ROW SEED RESULTS | table [--readme FILE] RESULTS OUT [ROW ...]"


def main(argv):
    if argv[:1] == ["record"] and len(argv) == 5:
        record(Path(argv[1]), argv[2], int(argv[3]), Path(argv[4]))
        return
    if argv[:1] != ["table"]:
        sys.exit(USAGE)
    args = argv[1:]
    readme = None
    if args[:1] == ["--readme"]:
        if len(args) < 2:
            sys.exit(USAGE)
        readme, args = Path(args[1]), args[2:]
    if len(args) < 2:
        sys.exit(USAGE)
    results, out, order = Path(args[0]), Path(args[1]), args[2:]
    table = build(load_records(results), order)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "results.json", {"rows": table})
    md = markdown(table)
    write_atomic(out / "results.md", md)
    if readme is not None:
        splice(readme, md)
    print(md, end="")


if __name__ == "__main__":
    main(sys.argv[1:])
