#!/usr/bin/env bash
# Evaluation and recording with cameras on 1 and N worker processes, in the same run,
# alternating rounds (medians printed with the rounds, and the ratio N workers / 1 worker):
#   - `mimic eval sim` of a camera ACT at its training size (CHECKPOINT, default the best/ of
#     `scripts/reproduce.sh act_transfer_cube`'s seed-0 run), fast quality, EVAL_EPISODES (12);
#   - `mimic record` of the scripted transfer-cube expert at 96x128 fast (REC_EPISODES, 4), and at
#     480x640 fast and reference (BIG_EPISODES, 2).
#   scripts/bench/workers.sh [WORKERS] [ROUNDS]      (defaults 2 3)
# The results of N workers must equal one worker's (the script checks the evaluations' episodes
# and the datasets' bytes). Run it on a quiet machine: every episode is CPU-bound.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
workers="${1:-2}"; rounds="${2:-3}"
ckpt="${CHECKPOINT:-checkpoints/reproduce/runs/act_transfer_cube_s0/best}"
eval_eps="${EVAL_EPISODES:-12}"; rec_eps="${REC_EPISODES:-4}"; big_eps="${BIG_EPISODES:-2}"
if [ ! -f "$ckpt/model.safetensors" ] && [ ! -f "$ckpt/policy.json" ]; then
  echo "bench_workers: no camera ACT at $ckpt: run 'scripts/reproduce.sh act_transfer_cube' or set CHECKPOINT" >&2
  exit 2
fi
if [ -z "${MIMIC_BIN:-}" ]; then
  bash scripts/bootstrap.sh >/dev/null
  cargo build --locked -q -p mimic-cli
fi
bin="${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
log="$tmp/log.jsonl"
now() { python3 -c 'import time; print(time.time())'; }
eval_case() {  # workers
  local t0 t1
  t0=$(now)
  "$bin" eval sim --task transfer_cube --episodes "$eval_eps" --render-quality fast --checkpoint "$ckpt" --workers "$1" --json 2>/dev/null >"$tmp/eval_$1.json"
  t1=$(now)
  python3 - "$tmp/eval_$1.json" "$1" "$t0" "$t1" >>"$log" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))
wall = float(sys.argv[4]) - float(sys.argv[3])
print(json.dumps({"case": "eval camera ACT", "workers": int(sys.argv[2]), "episodes": r["episodes"], "wall_s": wall,
                  "episodes_per_s": r["episodes"] / wall, "per_episode": r["per_episode"]}))
PY
}
record_case() {  # name workers episodes width height quality
  local t0 t1 out="$tmp/rec_$1_$2"
  rm -rf "$out"
  t0=$(now)
  "$bin" record --task transfer_cube --episodes "$3" --seed 5 --width "$4" --height "$5" --render-quality "$6" --workers "$2" --out "$out" 2>/dev/null
  t1=$(now)
  local digest
  digest=$(cd "$out" && find . -type f | sort | xargs sha256sum | sha256sum | cut -c1-16)
  python3 -c "import json,sys; w=float(sys.argv[4])-float(sys.argv[3]); print(json.dumps({'case': sys.argv[1], 'workers': int(sys.argv[2]), 'episodes': int(sys.argv[5]), 'wall_s': w, 'episodes_per_s': int(sys.argv[5]) / w, 'digest': sys.argv[6]}))" \
    "record $4x$5 $6" "$2" "$t0" "$t1" "$3" "$digest" >>"$log"
  rm -rf "$out"
}
for r in $(seq "$rounds"); do
  echo "round $r of $rounds" >&2
  for w in 1 "$workers"; do
    eval_case "$w"
    record_case small "$w" "$rec_eps" 128 96 fast
    record_case big_fast "$w" "$big_eps" 640 480 fast
    record_case big_ref "$w" "$big_eps" 640 480 reference
  done
done
python3 - "$log" "$workers" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
n = int(sys.argv[2])
ok = True
for case in dict.fromkeys(r["case"] for r in rows):
    one = [r for r in rows if r["case"] == case and r["workers"] == 1]
    many = [r for r in rows if r["case"] == case and r["workers"] == n]
    key = "per_episode" if "per_episode" in one[0] else "digest"
    same = all(r[key] == one[0][key] for r in one + many)
    ok &= same
    a = [r["episodes_per_s"] for r in one]
    b = [r["episodes_per_s"] for r in many]
    show = lambda v: f"{statistics.median(v):.3f} (rounds {', '.join(f'{x:.3f}' for x in v)})"
    print(f"{case}, {one[0]['episodes']} episodes: 1 worker {show(a)} episodes/s, {n} workers {show(b)}: "
          f"{statistics.median(b) / statistics.median(a):.2f}x; results identical: {same}")
sys.exit(0 if ok else 1)
PY
