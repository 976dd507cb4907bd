#!/usr/bin/env bash
# Ranks against threads on this machine: BC and ACT training steps/s and camera evaluation
# episodes/s for 1 process x 2 threads against `mpirun -n 2` (2 ranks x 1 thread), both against
# 1 process x 1 thread (the scaling efficiency: speed-up over one core / 2), the time per step in
# the gradient all-reduce, and a projection on paper to 16 and 64 ranks.
#   scripts/bench/mpi.sh [ACT_STEPS BC_STEPS EPISODES]   (default 300 300 4)
# ACT has configs/act_transfer_cube.toml's shape (96x128 top camera, small ResNet, width 128,
# chunk 50, batch 8) on a few freshly recorded demos; BC has scripts/bench/bc.sh's shape (21
# inputs, 14 actions, 256x256, batch 256) on the same demos. ROUNDS (default 2) alternates the
# two set-ups and reports medians. Needs OpenMPI (scripts/bootstrap.sh installs it).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
act_steps="${1:-300}" bc_steps="${2:-300}" episodes="${3:-4}" rounds="${ROUNDS:-2}"
cargo build --locked -q --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
work="$(mktemp -d "${TMPDIR:-/tmp}/mimic-bench-mpi.XXXXXX")"
trap 'rm -rf "$work"' EXIT
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
mpi=(mpirun --oversubscribe -n 2)

"$bin" record --task transfer_cube --episodes 6 --width 128 --height 96 --render-quality fast --out "$work/tc" >/dev/null 2>&1
common=(--set "dataset.path=$work/tc"
        --set run.output_dir="$work/runs" --set train.checkpoint_every=100000 --set train.eval_every=100000)
act=(configs/act_transfer_cube.toml "${common[@]}" --set train.steps="$act_steps" --set train.log_every=50)
cat > "$work/bc.toml" <<EOF
[run]
name = "bc"
[dataset]
path = "$work/tc"
[policy]
type = "bc"
hidden = [256, 256]
use_environment_state = true
[train]
steps = $bc_steps
batch_size = 256
grad_clip_norm = 10.0
EOF
bc=("$work/bc.toml" "${common[@]}" --set train.log_every=50)

# rate RUN: the median steps/s of the logged windows after the first (warm-up) one, and the
# median all-reduce time per step where there is one.
rate() {
  python3 - "$1/metrics.jsonl" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if '"steps_per_s"' in l][1:]
sps = statistics.median(r["steps_per_s"] for r in rows)
ar = [r["allreduce_ms"] for r in rows if "allreduce_ms" in r]
print(json.dumps({"steps_per_s": sps, "allreduce_ms": statistics.median(ar) if ar else None}))
PY
}

results="$work/results.txt"
for r in $(seq "$rounds"); do
  for what in act bc; do
    declare -n cfg="$what"
    "$bin" --threads 1 train "${cfg[@]}" --set run.name="${what}_1x1_$r" >/dev/null 2>&1
    "$bin" --threads 2 train "${cfg[@]}" --set run.name="${what}_1x2_$r" >/dev/null 2>&1
    "${mpi[@]}" "$bin" train "${cfg[@]}" --set run.name="${what}_2x1_$r" >/dev/null 2>&1
    single="$(rate "$work/runs/${what}_1x1_$r")" one="$(rate "$work/runs/${what}_1x2_$r")" two="$(rate "$work/runs/${what}_2x1_$r")"
    printf '%s 1x1 %s\n%s 1x2 %s\n%s 2x1 %s\n' "$what" "$single" "$what" "$one" "$what" "$two" >> "$results"
    echo "round $r $what: 1 rank x 1 thread $single; 1 rank x 2 threads $one; 2 ranks x 1 thread $two"
  done
done

# Camera evaluation of the trained ACT, 100 control steps per episode.
ckpt="$work/runs/act_1x2_1"
ev=(eval sim --task transfer_cube --episodes "$episodes" --max-steps 100 --render-quality fast --checkpoint "$ckpt" --json)
eps() { python3 -c 'import json,sys; r=json.loads(sys.stdin.read()); print(r["episodes"]/r["seconds"])'; }
e_1x1="$("$bin" --threads 1 "${ev[@]}" --workers 1 2>/dev/null | eps)"
e_1x2_w1="$("$bin" --threads 2 "${ev[@]}" --workers 1 2>/dev/null | eps)"
e_1x2_w2="$("$bin" --threads 2 "${ev[@]}" --workers 2 2>/dev/null | eps)"
e_2x1="$("${mpi[@]}" "$bin" "${ev[@]}" --workers 1 2>/dev/null | eps)"
params_bytes="$(stat -c %s "$ckpt/checkpoints/"*/model.safetensors | head -n 1)"
bc_bytes="$(stat -c %s "$work/runs/bc_1x2_1/checkpoints/"*/model.safetensors | head -n 1)"

python3 - "$rounds" "$e_1x2_w1" "$e_1x2_w2" "$e_2x1" "$params_bytes" "$bc_bytes" "$results" "$e_1x1" <<'PY'
import json, statistics, sys
rounds = int(sys.argv[1]); e11, e12, e21 = map(float, sys.argv[2:5]); act_bytes, bc_bytes = int(sys.argv[5]), int(sys.argv[6])
e1 = float(sys.argv[8])
res = {}
for line in open(sys.argv[7]):
    what, setup, row = line.split(" ", 2)
    res.setdefault((what, setup), []).append(json.loads(row))
med = lambda what, setup, key: statistics.median(x[key] for x in res[(what, setup)])
print(f"\nmedians of {rounds} alternating rounds on this machine ({__import__('os').cpu_count()} cores):")
for what, name, nbytes in [("act", "ACT (act_transfer_cube shape, batch 8)", act_bytes), ("bc", "BC (256x256, batch 256)", bc_bytes)]:
    s1, a, b = med(what, "1x1", "steps_per_s"), med(what, "1x2", "steps_per_s"), med(what, "2x1", "steps_per_s")
    ar = med(what, "2x1", "allreduce_ms")
    step_ms = 1e3 / b
    print(f"{name}: 1 rank x 1 thread {s1:.1f} steps/s; 1 rank x 2 threads {a:.1f} (efficiency {50 * a / s1:.0f}%); "
          f"2 ranks x 1 thread {b:.1f} (efficiency {50 * b / s1:.0f}%, {b / a:.2f}x the threads); "
          f"all-reduce (with any wait for the other rank) {ar:.2f} ms of a {step_ms:.1f} ms step ({100 * ar / step_ms:.1f}%), {nbytes / 1e6:.1f} MB of weights")
print(f"camera ACT evaluation: 1 rank x 1 thread {e1:.3f} episodes/s; 1 rank x 2 threads {e11:.3f} (1 worker), {e12:.3f} (2 workers); "
      f"2 ranks x 1 thread {e21:.3f} episodes/s (efficiency {50 * e21 / e1:.0f}%, {e21 / max(e11, e12):.2f}x the better 1-rank figure)")

# On paper: weak scaling with each rank keeping the measured per-rank batch (4 rows of ACT), a
# ring all-reduce of the f32 gradients (2 (N-1)/N of the bytes each way per rank, 2 (N-1)
# latencies), no overlap of communication with compute (as mimic runs it).
a = "act"
compute_ms = 1e3 / med(a, "2x1", "steps_per_s") - med(a, "2x1", "allreduce_ms")
links = [("10 Gb/s, 50 us", 1.25e9, 50e-6), ("100 Gb/s, 5 us", 12.5e9, 5e-6)]
print(f"\nprojection for ACT (compute {compute_ms:.0f} ms per step per rank at 4 rows, {act_bytes / 1e6:.1f} MB of gradients):")
for n in (2, 16, 64):
    cells = []
    for name, bw, lat in links:
        comm = 1e3 * (2 * (n - 1) / n * act_bytes / bw + 2 * (n - 1) * lat)
        cells.append(f"{name}: all-reduce {comm:.1f} ms, efficiency {100 * compute_ms / (compute_ms + comm):.0f}%")
    print(f"  {n:>2} ranks (global batch {4 * n}): " + "; ".join(cells))
PY
