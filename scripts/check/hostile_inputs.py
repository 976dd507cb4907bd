#!/usr/bin/env python3
"""Runs `mimic` on the hostile inputs of tests/hostile.rs and prints, for each, the exit status,
the wall time, the peak resident memory of the process and its `error:` line: the figures
behind "each ends with a one-line error, exit 1 or 2, within 2 s and under 200 MB".

usage: scripts/check/hostile_inputs.py [MIMIC_BIN]   (default: $CARGO_TARGET_DIR or target, debug)
"""
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
FIX = ROOT / "tests/fixtures"


def binary() -> str:
    if len(sys.argv) > 1:
        return sys.argv[1]
    return str(Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "debug/mimic")


def edit(path: Path, f) -> None:
    v = json.loads(path.read_text())
    f(v)
    path.write_text(json.dumps(v, indent=1))


def run(args: list) -> dict:
    """The child's own peak resident memory comes from wait4's rusage."""
    t = time.monotonic()
    p = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = p.stdout.read(), p.stderr.read()
    _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    secs = time.monotonic() - t
    errors = [l for l in err.splitlines() if l.startswith("error: ")]
    return {"exit": p.returncode, "seconds": round(secs, 2), "peak_mb": round(usage.ru_maxrss / 1024, 1),
            "error": errors[0] if errors else err.strip()[-300:]}


def main() -> int:
    mimic = binary()
    tmp = Path(tempfile.mkdtemp())
    cases = []
    # 1. A billion-wide state in info.json.
    ds = tmp / "wide"
    shutil.copytree(FIX / "lerobot/tiny_v30_a", ds)
    edit(ds / "meta/info.json", lambda v: v["features"]["observation.state"].__setitem__("shape", [1_000_000_000]))
    cases.append(("shape [1e9] (dataset info)", [mimic, "dataset", "info", str(ds)]))
    # 2. A LeRobot ACT config with terabyte layers.
    pol = tmp / "policy"
    shutil.copytree(FIX / "act/act_tiny_a/policy", pol)
    edit(pol / "config.json", lambda v: v.update({"dim_model": 1048576, "dim_feedforward": 4194304}))
    cases.append(("dim_model 2^20 (import lerobot-act)", [mimic, "import", "lerobot-act", str(pol), "--out", str(tmp / "imported")]))
    # 3. data_path out of the dataset.
    out = tmp / "outside/x"
    shutil.copytree(FIX / "lerobot/tiny_v30_a", out)
    shutil.copy(out / "data/chunk-000/file-000.parquet", out / "stolen.parquet")
    ds = tmp / "ds"
    shutil.copytree(FIX / "lerobot/tiny_v30_a", ds)
    shutil.rmtree(ds / "data")
    edit(ds / "meta/info.json", lambda v: v.__setitem__("data_path", "../outside/x/stolen.parquet"))
    cases.append(("data_path ../ (dataset info)", [mimic, "dataset", "info", str(ds)]))
    cases.append(("data_path ../ (dataset sample)", [mimic, "dataset", "sample", str(ds), "--index", "0", "--json"]))
    ok = True
    print(f"{'case':38} {'exit':>4} {'seconds':>7} {'peak MB':>8}  error")
    for name, args in cases:
        r = run(args)
        ok &= r["exit"] in (1, 2)
        print(f"{name:38} {r['exit']:>4} {r['seconds']:>7} {str(r['peak_mb']):>8}  {r['error']}")
    shutil.rmtree(tmp)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
