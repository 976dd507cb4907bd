#!/usr/bin/env python3
"""Builds the results table of scripts/reproduce.sh from what has finished under OUT.

Reads OUT/runs/<row>_s<seed>/config.toml (the resolved config), train_summary.json (neural
policies), <row>_s<seed>.seconds (wall time of every training invocation) and
OUT/evals/<row>_s<seed>.json (the `mimic eval sim --json` report; <row>_s<seed>.run, where
present, names the run it evaluated: an evaluation-only row reads another row's run), and writes
OUT/results.json and OUT/results.md. Usage: reproduce_table.py [--readme FILE] OUT [ROW ...] (rows in that order
first). With --readme, the table also replaces what stands between the lines
`<!-- reproduce.sh results -->` and `<!-- end of reproduce.sh results -->` of FILE.
"""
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


def paired(this_report, base_report):
    """Episode-by-episode comparison of two evaluations on the same episode seeds, or None."""
    a = {e["seed"]: e["success"] for e in this_report.get("per_episode", [])}
    b = {e["seed"]: e["success"] for e in base_report.get("per_episode", [])}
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


def cpu_model():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_commit():
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout.strip()
        return out + ("+changes" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def describe(cfg, eval_sets):
    p, t = cfg["policy"], cfg.get("train", {})
    kind = p["type"]
    if kind in ("promp", "dmp"):
        return f"{kind}, closed-form fit"
    if kind == "act":
        what = "ACT, camera " + "+".join(p.get("cameras", [])) if p.get("cameras") else "ACT, state"
        size = cfg["dataset"].get("image_size")
        if size and p.get("cameras"):
            what += f" {size[0]}x{size[1]}, {p.get('backbone', 'resnet18')}"
        if t.get("augment_shift"):
            what += f", random shifts of {t['augment_shift']} px"
        te = p.get("temporal_ensemble_coeff")
        if "temporal_ensemble_coeff" in eval_sets:
            te = eval_sets["temporal_ensemble_coeff"]
        acting = f"ensembled m={te}" if te is not None else f"{eval_sets.get('n_action_steps', p.get('n_action_steps', p.get('chunk_size')))} of {p.get('chunk_size')} per chunk"
        return f"{what}, {acting}, {t.get('steps')} steps of {t.get('batch_size')}"
    if kind == "bc":
        return f"BC MLP {p.get('hidden')}, {p.get('loss', 'mse')}, {t.get('steps')} steps of {t.get('batch_size')}"
    if kind == "ibc":
        return f"IBC, {p.get('inference', 'dfo')} inference, {t.get('steps')} steps of {t.get('batch_size')}"
    return kind


BEGIN, END = "<!-- reproduce.sh results -->", "<!-- end of reproduce.sh results -->"


def splice(readme, md):
    text = readme.read_text()
    if BEGIN not in text or END not in text:
        sys.exit(f"reproduce_table: {readme} has no {BEGIN} ... {END} block to replace")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    tmp = readme.with_name(f".{readme.name}.tmp")
    tmp.write_text(head + BEGIN + "\n" + md + END + tail)
    tmp.replace(readme)


def main():
    args = sys.argv[1:]
    readme = None
    if args[:1] == ["--readme"]:
        readme, args = Path(args[1]), args[2:]
    sys.argv = [sys.argv[0]] + args
    out = Path(sys.argv[1])
    runs = out / "runs"
    evals = out / "evals"
    rows = {}
    for ev in sorted(evals.glob("*.json")):
        m = re.fullmatch(r"(.+)_s(\d+)\.json", ev.name)
        if not m:
            continue
        row, seed = m.group(1), int(m.group(2))
        # An evaluation-only row evaluated another row's run; <row>_s<seed>.run names it.
        run_file = evals / f"{ev.stem}.run"
        run_id = run_file.read_text().strip() if run_file.exists() else ev.stem
        run = runs / run_id
        trained_by = re.sub(r"_s\d+$", "", run_id)
        try:
            report = json.loads(ev.read_text())
            cfg = tomllib.loads((run / "config.toml").read_text())
        except (OSError, ValueError) as e:
            print(f"reproduce_table: skipping {ev}: {e}", file=sys.stderr)
            continue
        summary = {}
        if (run / "train_summary.json").exists():
            summary = json.loads((run / "train_summary.json").read_text())
        seconds_file = runs / f"{run_id}.seconds"
        seconds = sum(float(x) for x in seconds_file.read_text().split()) if seconds_file.exists() else None
        invocations = len(seconds_file.read_text().split()) if seconds_file.exists() else 0
        n = report["episodes"]
        k = round(report["success_rate"] * n)
        steps = summary.get("steps")
        # How the policy acted: the `--set policy.KEY=VALUE` arguments reproduce.sh evaluated with.
        args_file = evals / f"{ev.stem}.args"
        eval_args = args_file.read_text().split() if args_file.exists() else []
        sets = {}
        for a in eval_args:
            if a.startswith("policy.") and "=" in a:
                key, value = a.split("=", 1)
                sets[key.removeprefix("policy.")] = value
        entry = rows.setdefault(row, {"row": row, "task": report["task"], "seeds": [], "config": cfg, "sets": sets, "eval_args": eval_args})
        comparison = None
        if run_id != ev.stem and (evals / f"{run_id}.json").exists():
            # The row that trained this run evaluated it on the same episode seeds.
            try:
                comparison = paired(report, json.loads((evals / f"{run_id}.json").read_text()))
            except (OSError, ValueError) as e:
                print(f"reproduce_table: no paired comparison for {ev}: {e}", file=sys.stderr)
            if comparison is not None:
                comparison["against"] = trained_by
        entry["seeds"].append({
            "run": run_id,
            "trained_by": trained_by,
            "demos": demo_count(cfg),
            "paired": comparison,
            "train_seed": cfg["run"].get("seed", 0),
            "demo_seed": int(re.search(r"_d(\d+)$", cfg["dataset"]["path"]).group(1)) if re.search(r"_d(\d+)$", cfg["dataset"]["path"]) else None,
            "successes": k,
            "episodes": n,
            "success_rate": k / n,
            "wilson95": wilson(k, n),
            "mean_max_reward": report.get("mean_max_reward"),
            "reached_stage": report.get("reached_stage"),
            "eval_errors": report.get("errors"),
            "train_seconds": seconds,
            "train_invocations": invocations,
            "steps": steps,
            "steps_per_second": (steps / seconds) if steps and seconds else None,
            "last_loss": summary.get("last_loss"),
            "best_held_out_loss": summary.get("best_held_out_loss"),
        })
    order = {name: i for i, name in enumerate(sys.argv[2:])}
    table = []
    for row, e in sorted(rows.items(), key=lambda kv: (order.get(kv[0], len(order)), kv[0])):
        s = sorted(e["seeds"], key=lambda x: x["train_seed"])
        rates = [x["success_rate"] for x in s]
        k = sum(x["successes"] for x in s)
        n = sum(x["episodes"] for x in s)
        table.append({
            "row": row,
            "task": e["task"],
            "policy": describe(e["config"], e["sets"]),
            "eval_args": e["eval_args"],
            "policy_type": e["config"]["policy"]["type"],
            "seeds": s,
            "mean_success": sum(rates) / len(rates),
            "min_success": min(rates),
            "max_success": max(rates),
            "pooled_successes": k,
            "pooled_episodes": n,
            "pooled_wilson95": wilson(k, n),
        })
    meta = {
        "machine": {"cpu": cpu_model(), "cores": os.cpu_count(), "system": platform.platform()},
        "commit": git_commit(),
        "rows": table,
    }
    tmp = out / ".results.json.tmp"
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    tmp.replace(out / "results.json")

    pct = lambda x: f"{100 * x:.0f}%"
    lines = [
        f"Measured by `scripts/reproduce.sh` at commit {meta['commit']} on {meta['machine']['cpu']} ({meta['machine']['cores']} cores).",
        "",
        "| result | task | policy | demos per seed | success per training seed (demo seed) | mean (range) | pooled 95% CI | training time per seed (wall) | steps/s (wall) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in table:
        per = ", ".join(f"{x['successes']}/{x['episodes']} (s{x['train_seed']}/d{x['demo_seed']})" for x in r["seeds"])
        times = [x["train_seconds"] for x in r["seeds"] if x["train_seconds"] is not None]
        if times:
            fmt = (lambda t: f"{t:.1f} s") if max(times) < 60 else (lambda t: f"{t / 60:.1f} min")
            tt = ", ".join(fmt(t) for t in times)
        else:
            tt = "-"
        sps = [x["steps_per_second"] for x in r["seeds"] if x["steps_per_second"]]
        sp = ", ".join(f"{v:.1f}" for v in sps) if sps else "-"
        borrowed = {x["trained_by"] for x in r["seeds"]} - {r["row"]}
        if borrowed:
            # An evaluation-only row: its training is the other row's.
            tt = sp = "runs of " + ", ".join(f"`{b}`" for b in sorted(borrowed))
        rng = f"{pct(r['mean_success'])} ({pct(r['min_success'])}-{pct(r['max_success'])})" if len(r["seeds"]) > 1 else pct(r["mean_success"])
        ci = f"{pct(r['pooled_wilson95'][0])}-{pct(r['pooled_wilson95'][1])}"
        demos = ", ".join(str(x["demos"]) if x["demos"] is not None else "?" for x in r["seeds"])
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
    md = "\n".join(lines) + "\n"
    tmp = out / ".results.md.tmp"
    tmp.write_text(md)
    tmp.replace(out / "results.md")
    if readme is not None:
        splice(readme, md)
    print(md, end="")


if __name__ == "__main__":
    main()
