#!/usr/bin/env bash
# Where an ACT training step goes: `perf record` of `mimic bench act` (the benchmark's shape by
# default), its samples summed by symbol into parts: matrix products (gemm's microkernels),
# gemm's packing and blocking loops (gemm_common, where the operand packing is inlined), element
# loops (burn's and mimic's own kernels: activations, norms, dropout, AdamW, reductions, the
# convolutions' im2col), copies and fills, allocation, the kernel (page faults, page clearing, the
# scheduler) and the rest. Prints one line per part and the 12 heaviest symbols; then which of
# mimic's kernels the element-loop samples ran for (a second `perf record` with DWARF call
# stacks, 3 steps), and the steady-state page faults a step (`perf stat` of 2 and of 10 timed
# steps: the difference over 8).
#   scripts/bench/act_profile.sh [H W DIM FF CHUNK BATCH STEPS]   (default 120 160 256 1024 100 8 6)
# Needs Debian's linux-perf. The warm-up steps and the inference calls are in the samples too
# (2 of STEPS+2 steps; inference is ~3% of the training time). MIMIC_BIN runs a built `mimic`.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
h="${1:-120}" w="${2:-160}" dim="${3:-256}" ff="${4:-1024}" chunk="${5:-100}" batch="${6:-8}" steps="${7:-6}"
command -v perf > /dev/null || { echo "act_profile.sh: needs perf (Debian's linux-perf)" >&2; exit 1; }
if [ -z "${MIMIC_BIN:-}" ]; then
  cargo build --locked -q --workspace --all-targets
fi
bin="${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
perf record -q -F 999 -o "$tmp/perf.data" -- "$bin" bench act --size "${h}x${w}" --dim "$dim" --ff "$ff" --chunk "$chunk" --batch "$batch" --steps "$steps" --calls 2 > "$tmp/bench.json"
perf report -i "$tmp/perf.data" --stdio --no-children --sort sym 2> /dev/null > "$tmp/report.txt"
python3 - "$tmp/report.txt" "$tmp/bench.json" <<'PY'
import re, sys
rows = []
for line in open(sys.argv[1]):
    m = re.match(r"\s*([\d.]+)%\s+\[(.)\]\s+(.*\S)", line)
    if m:
        rows.append((float(m.group(1)), m.group(2), m.group(3)))
def part(kind, sym):
    s = sym.lower()
    if kind == "k":
        return "kernel: page faults, clearing, scheduling"
    if "microkernel" in s or s.startswith("gemm_f32") or "matmul" in s:
        return "matrix products"
    if "gemm" in s or "pack" in s:
        return "gemm's packing and blocking loops"
    if re.search(r"malloc|free|realloc|calloc|mmap|munmap|madvise|alloc", s):
        return "allocation"
    if re.search(r"memcpy|memmove|memset", s):
        return "copies and fills"
    if re.search(r"burn|mimic|flex|rayon|conv|winograd|adam|norm|dropout|relu|gelu|softmax|exp", s):
        return "element loops and glue (burn, mimic)"
    return "other"
parts = {}
for pct, kind, sym in rows:
    parts[part(kind, sym)] = parts.get(part(kind, sym), 0.0) + pct
total = sum(parts.values())
print(f"profile of {open(sys.argv[2]).read().strip()}")
print(f"{total:.1f}% of the samples attributed to symbols:")
for name, pct in sorted(parts.items(), key=lambda kv: -kv[1]):
    print(f"  {name}: {pct:.1f}%")
print("heaviest symbols:")
for pct, kind, sym in sorted(rows, reverse=True)[:12]:
    print(f"  {pct:5.1f}% [{kind}] {sym[:110]} -> {part(kind, sym)}")
PY
perf record -q --call-graph dwarf,16384 -F 199 -o "$tmp/calls.data" -- "$bin" bench act --size "${h}x${w}" --dim "$dim" --ff "$ff" --chunk "$chunk" --batch "$batch" --steps 3 --calls 1 > /dev/null
perf script -i "$tmp/calls.data" 2> /dev/null > "$tmp/calls.txt"
python3 - "$tmp/calls.txt" <<'PY'
import collections, re, sys
owner, n, loops = collections.Counter(), 0, 0
for block in open(sys.argv[1]).read().split("\n\n"):
    frames = [re.sub(r"^\s*[0-9a-f]+ ", "", l).rsplit(" (", 1)[0] for l in block.split("\n") if l.startswith("\t")]
    if not frames:
        continue
    n += 1
    if not re.search(r"vectorized|call_mut|consume_iter|fill_row|Folder", frames[0]):
        continue
    loops += 1
    name = "unattributed"
    for f in frames[1:]:
        m = re.search(r"(mimic_kernels::\w+::\w+|mimic_policies::[\w:]+|burn_flex::[\w:]+?(?=<|\+|$))", f)
        if m and "simd" not in m.group(1):
            name = m.group(1)
            break
    owner[name] += 1
print(f"element-loop samples by the kernel they ran for ({loops} of {n} samples, start-up and warm-up included):")
for name, k in owner.most_common(10):
    print(f"  {100 * k / n:4.1f}% {name}")
PY
faults() { perf stat -x, -e page-faults "$bin" bench act --size "${h}x${w}" --dim "$dim" --ff "$ff" --chunk "$chunk" --batch "$batch" --steps "$1" --calls 1 2>&1 > /dev/null | tail -n 1 | cut -d, -f1; }
f2=$(faults 2) f10=$(faults 10)
echo "page faults: $f2 with 2 timed steps, $f10 with 10: $(( (f10 - f2) / 8 )) a step in the steady state"
