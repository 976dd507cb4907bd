#!/usr/bin/env bash
# Fuzzes mimic's parsers with cargo fuzz (libFuzzer): LeRobot metadata, parquet data files, mp4
# containers, experiment TOML, checkpoint files (safetensors, stats, policy.json), MATLAB v5
# (LASA) files and LeRobot ACT policy folders (config.json, safetensors header, processors). Each corpus is seeded from the repository's fixtures (fuzz/corpus/, git-ignored).
#
# usage: scripts/check/fuzz.sh [SECONDS] [TARGET...]   (default 600 s for each of the seven targets)
#
# Targets run FUZZ_JOBS at a time (default 2, one per core here), in libFuzzer's fork mode, without a sanitizer: the project has no unsafe
# code of its own, and panics, hangs (-timeout) and memory blow-ups are what is looked for. A
# single allocation over 2 GB is a finding (-malloc_limit_mb=2048): without it libFuzzer's
# malloc limit equals its RSS limit and an allocation bomb (a 620 GB request sized by a file) is
# refused by the allocator and ends as an abort the report does not tell apart. Crashing inputs land in fuzz/artifacts/TARGET/; the report (executions, crashes per
# target) is printed and written to fuzz/report.json. cargo fuzz needs nightly rustc flags: the
# machine's stable toolchain takes them with RUSTC_BOOTSTRAP=1.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$root"
secs="${1:-600}"
shift || true
all=(lerobot_meta parquet_data mp4 config_toml checkpoint lasa_mat lerobot_policy)
targets=("$@")
((${#targets[@]})) || targets=("${all[@]}")

bash scripts/bootstrap.sh
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz.sh: installing cargo-fuzz from crates.io" >&2
  cargo install cargo-fuzz --locked --version 0.13.2
fi
fx=tests/fixtures
corpus=fuzz/corpus
mkdir -p "$corpus" fuzz/artifacts
seed() {  # target name: writes stdin as a seed file
  mkdir -p "$corpus/$1"
  cat > "$corpus/$1/$2"
}
# LeRobot metadata: info.json [NUL episodes.jsonl]
seed lerobot_meta v30_info < "$fx/lerobot/tiny_v30_a/meta/info.json"
{ cat "$fx/lerobot/tiny_v21_a/meta/info.json"; printf '\0'; cat "$fx/lerobot/tiny_v21_a/meta/episodes.jsonl"; } | seed lerobot_meta v21_info_episodes
# Parquet: a selector byte, then the file.
{ printf '\0'; cat "$fx/lerobot/tiny_v30_a/data/chunk-000/file-000.parquet"; } | seed parquet_data v30_data
{ printf '\1'; cat "$fx/lerobot/tiny_v30_a/meta/episodes/chunk-000/file-000.parquet"; } | seed parquet_data v30_episodes
{ printf '\2'; cat "$fx/lerobot/tiny_v30_a/meta/tasks.parquet"; } | seed parquet_data v30_tasks
{ printf '\3'; cat "$fx/lerobot/tiny_v21_a/data/chunk-000/episode_000000.parquet"; } | seed parquet_data v21_episode
# mp4: the fixtures' videos.
seed mp4 v30_file < "$fx/lerobot/tiny_v30_a/videos/observation.images.top/chunk-000/file-000.mp4"
for f in "$fx"/lerobot/tiny_v21_a/videos/chunk-000/observation.images.top/*.mp4; do seed mp4 "v21_$(basename "$f")" < "$f"; done
# Configs: every shipped one.
for f in configs/*.toml; do seed config_toml "$(basename "$f")" < "$f"; done
# Checkpoint files: a tiny BC run on 2-D particle demos (the target's model), and the ACT fixture's
# small safetensors files for the reader.
ckdir="$(mktemp -d)"
trap 'rm -rf "$ckdir"' EXIT
# The same selection as scripts/test.sh, so the build there is reused (a `-p` build unifies
# features differently and recompiles burn).
cargo build --workspace --all-targets --locked -q
mimic="${CARGO_TARGET_DIR:-target}/debug/mimic"
"$mimic" record --task particle --dims 2 --episodes 4 --out "$ckdir/particle" >/dev/null 2>&1
printf '[run]\nname = "seed"\noutput_dir = "%s"\n[dataset]\npath = "%s"\nheld_out_episodes = [3]\n[policy]\ntype = "bc"\nhidden = [16]\n[train]\nsteps = 1\nbatch_size = 4\n' \
  "$ckdir/runs" "$ckdir/particle" > "$ckdir/seed.toml"
"$mimic" train "$ckdir/seed.toml" >/dev/null 2>&1
run="$ckdir/runs/seed/checkpoints/step_00000001"
{ printf '\0'; cat "$run/model.safetensors"; } | seed checkpoint bc_weights
{ printf '\1'; cat "$run/stats.json"; } | seed checkpoint bc_stats
{ printf '\2'; cat "$run/policy.json"; } | seed checkpoint bc_policy
{ printf '\3'; cat "$fx/act/act_tiny_a/outputs.safetensors"; } | seed checkpoint act_outputs
{ printf '\4'; cat "$run/optimizer.bin"; } | seed checkpoint bc_optimizer
# MATLAB v5: the LASA files bootstrap fetched.
for f in third_party/lasa/*.mat; do seed lasa_mat "$(basename "$f")" < "$f"; done

cd fuzz
# The instrumented build lives in fuzz/target, apart from the project's own. RUSTC_BOOTSTRAP is
# set only here: cargo fingerprints it, and the project's build above must stay the one test.sh
# made.
unset CARGO_TARGET_DIR
export RUSTC_BOOTSTRAP=1
for t in "${targets[@]}"; do cargo fuzz build -s none "$t"; done
# The policy-folder target writes its template export's files as seeds on its first run.
if [[ " ${targets[*]} " == *" lerobot_policy "* ]]; then
  mkdir -p corpus/lerobot_policy
  MIMIC_FUZZ_SEED_DIR="$PWD/corpus/lerobot_policy" cargo fuzz run -s none lerobot_policy -- -runs=1 >/dev/null 2>&1 || true
  ls corpus/lerobot_policy/template_config.json >/dev/null
fi
run_one() {  # target
  local t="$1" log="artifacts/$1.log"
  mkdir -p "artifacts/$t"
  # Fork mode goes on after a finding, so every target gets its full time.
  cargo fuzz run -s none "$t" "corpus/$t" -- -max_total_time="$secs" -timeout=20 -rss_limit_mb=3072 \
    -malloc_limit_mb=2048 \
    -max_len=262144 -artifact_prefix="artifacts/$t/" -fork=1 -ignore_crashes=1 -ignore_ooms=1 \
    -ignore_timeouts=1 > "$log" 2>&1 || true
}
pids=()
for t in "${targets[@]}"; do
  run_one "$t" &
  pids+=($!)
  if ((${#pids[@]} >= ${FUZZ_JOBS:-2})); then wait "${pids[0]}"; pids=("${pids[@]:1}"); fi
done
wait
python3 - "$secs" "${targets[@]}" <<'PY'
import json, os, re, sys
secs, targets = int(sys.argv[1]), sys.argv[2:]
rows = []
for t in targets:
    log = open(f"artifacts/{t}.log", errors="replace").read()
    # Fork mode's status lines: "#EXECS: cov: ... corp: ... exec/s: ... time: ...".
    m = re.findall(r"^#(\d+): cov:", log, re.M) or re.findall(r"stat::number_of_executed_units:\s*(\d+)", log)
    execs = int(m[-1]) if m else None
    cov = re.findall(r"cov: (\d+)", log)
    crashes = sorted(f for f in os.listdir(f"artifacts/{t}") if f.split("-")[0] in ("crash", "oom", "timeout", "leak", "slow-unit"))
    rows.append({"target": t, "seconds": secs, "executions": execs, "coverage": int(cov[-1]) if cov else None,
                 "corpus": len(os.listdir(f"corpus/{t}")), "findings": crashes})
json.dump(rows, open("report.json", "w"), indent=1)
print(f"{'target':14} {'seconds':>7} {'executions':>11} {'coverage':>8} {'corpus':>6}  findings")
for r in rows:
    print(f"{r['target']:14} {r['seconds']:>7} {str(r['executions']):>11} {str(r['coverage']):>8} {r['corpus']:>6}  {', '.join(r['findings']) or 'none'}")
PY
