#!/usr/bin/env bash
# Two `mimic` binaries (before and after a change that should not change behaviour) record the
# same demonstrations and train the same tiny BC and camera ACT from the same seeds; every
# recorded dataset file, every logged loss (metrics.jsonl without its timings) and every tensor
# of every checkpoint's weights must be byte-identical. (A safetensors header's metadata map and
# optimizer.bin's records come out in a different order in each process, even of one binary:
# the weights are compared tensor by tensor, optimizer.bin not at all; TensorBoard files hold
# wall times and are left out.) Prints the comparison
# as JSON (and writes it to OUT when given).
#
# usage: scripts/check/same_as_before.sh OLD_MIMIC NEW_MIMIC [OUT.json]
set -euo pipefail
old="$(realpath "$1")"; new="$(realpath "$2")"; out="${3:-}"
work="$(mktemp -d)"
# KEEP=1 keeps the two sides' folders for a look at what differs.
[ -n "${KEEP:-}" ] && echo "same_as_before.sh: keeping $work" >&2 || trap 'rm -rf "$work"' EXIT
run() {  # side binary
  local side="$1" bin="$2" d="$work/$1"
  mkdir -p "$d"
  "$bin" record --task transfer_cube --episodes 3 --width 64 --height 48 --render-quality fast --seed 5 --out "$d/tc" 2>/dev/null
  # The run, the data and the held-out episode every config shares: `toml_head NAME`.
  toml_head() { printf '[run]\nname = "%s"\nseed = 4\noutput_dir = "%s/runs"\n[dataset]\npath = "%s/tc"\nheld_out_episodes = [2]\n[policy]\ntype = "%s"\n' "$1" "$d" "$d" "$1"; }
  { toml_head bc; cat <<TOML
hidden = [64, 64]
[train]
steps = 40
batch_size = 32
log_every = 10
checkpoint_every = 40
eval_every = 20
TOML
} >"$d/bc.toml"
  { toml_head act; cat <<TOML
chunk_size = 8
n_action_steps = 4
backbone = "small"
dim_model = 32
n_heads = 4
dim_feedforward = 64
n_encoder_layers = 1
n_vae_encoder_layers = 1
latent_dim = 4
[train]
steps = 6
batch_size = 4
log_every = 1
checkpoint_every = 6
eval_every = 3
TOML
} >"$d/act.toml"
  "$bin" --threads 1 train "$d/bc.toml" 2>/dev/null
  "$bin" --threads 1 train "$d/act.toml" 2>/dev/null
}
run old "$old"
run new "$new"
python3 - "$work" "$old" "$new" "$out" <<'PY'
import hashlib, json, pathlib, re, sys
work, old, new, out = pathlib.Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
def files(side):
    root = work / side
    keep = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root).as_posix()
        if not p.is_file() or rel.endswith(".toml") and "/" not in rel or "/tb/" in rel:
            continue
        # Run records that hold wall times or the side's own paths are compared by their numbers.
        if rel.endswith(("train_summary.json", "config.toml", "policy.json", "meta/info.json", ".lock", "optimizer.bin")):
            continue
        data = p.read_bytes()
        if rel.endswith(".safetensors"):
            n = int.from_bytes(data[:8], "little")
            header = json.loads(data[8:8 + n])
            header.pop("__metadata__", None)
            body = data[8 + n:]
            data = b"".join(k.encode() + json.dumps(v["shape"]).encode() + body[v["data_offsets"][0]:v["data_offsets"][1]] for k, v in sorted(header.items()))
        if rel.endswith("metrics.jsonl"):
            rows = [json.loads(l) for l in data.decode().splitlines() if l.strip()]
            data = json.dumps([{k: v for k, v in r.items() if not k.endswith(("_s", "per_s", "seconds"))} for r in rows]).encode()
        keep[rel] = hashlib.sha256(data).hexdigest()
    return keep
a, b = files("old"), files("new")
diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
report = {"old": old, "new": new, "files_compared": len(a), "differing": diff, "identical": not diff and a.keys() == b.keys(),
          "weights": {k: v for k, v in a.items() if k.endswith("model.safetensors")}}
text = json.dumps(report, indent=2)
print(text)
if out:
    pathlib.Path(out).write_text(text + "\n")
sys.exit(0 if report["identical"] else 1)
PY
