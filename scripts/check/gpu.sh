#!/usr/bin/env bash
# The one script a GPU machine runs. GPU machines here are offline and take at most 64 MiB of
# files, so the work is split in two:
#
#   scripts/check/gpu.sh pack [DIR]   here: builds mimic with `--features cuda,wgpu` and without
#       the default features (CI's GPU build, after `scripts/bootstrap.sh --gpu`): no FFmpeg, whose codec libraries
#       alone are over 50 MiB compressed, and no MPI. It strips the binary and gathers what it
#       loads that a bare machine may lack (MuJoCo), CUDA's libdevice, and a tiny camera dataset
#       recorded here with PNG frames, into DIR (default gpu_bundle/, git-ignored) and DIR.tar.xz;
#       prints the sizes against the 64 MiB a GPU machine takes.
#   scripts/check/gpu.sh slim | unslim   what travels to a GPU machine is the whole checkout
#       besides what is carried: `slim` deletes the tracked files the check does not need and that
#       would not fit (the ACT fixture's 44 MiB of ResNet weights; only when unmodified), `unslim`
#       restores them from git.
#   A device call then runs, carrying gpu_bundle.tar.xz:
#       tar -xJf gpu_bundle.tar.xz && bash gpu_bundle/gpu.sh run gpu_bundle
#   scripts/check/gpu.sh run [DIR]    on the GPU machine (or here, to try everything up to the
#       GPU): `mimic doctor`; a tiny BC and a tiny camera ACT trained 20 steps on the CPU, on
#       `cuda` and on `wgpu` (Vulkan on an NVIDIA machine), each GPU loss curve against the CPU's (relative gap below TOL,
#       1e-3); ACT at LeRobot's defaults (480x640, width 512, feed-forward 3200, batch 8,
#       ResNet18) timed per training step and per inference on each GPU device. One JSON line
#       last. A device that does not open is reported as such, not as a failure of the others.
#       Meant to finish in under 8 minutes.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
mode="${1:-}"
dir="${2:-gpu_bundle}"
# Tracked files the GPU check does not read, too large to travel with it.
heavy=(tests/fixtures/act/act_tiny_a/policy/model.safetensors)
# The checkout's files that would travel once the heavy ones are gone: tracked and untracked
# but not ignored, NUL-separated.
travelling() {
  git ls-files -z --cached --others --exclude-standard | while IFS= read -r -d '' f; do
    [ -e "$f" ] || continue
    case " ${heavy[*]} " in *" $f "*) continue ;; esac
    printf '%s\0' "$f"
  done
}

case "$mode" in
pack)
  export CUDARC_CUDA_VERSION="${CUDARC_CUDA_VERSION:-12080}"
  cargo build --locked -q -p mimic-cli --no-default-features --features cuda,wgpu
  bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
  if ldd "$bin" | grep -q libavcodec; then
    echo "gpu.sh: $bin still links FFmpeg" >&2; exit 1
  fi
  rm -rf "$dir"; mkdir -p "$dir/lib"
  strip -o "$dir/mimic" "$bin"
  # The shared libraries it loads, but glibc's own and the GPU drivers (the machine's).
  ldd "$bin" | awk '/=> \// { print $3 }' | while read -r lib; do
    case "$(basename "$lib")" in
      libc.so*|libm.so*|libdl.so*|libpthread.so*|librt.so*|ld-linux*|libgcc_s.so*|libstdc++.so*) ;;
      *) cp -L "$lib" "$dir/lib/" ;;
    esac
  done
  # wgpu opens the Vulkan loader at run time: a GPU machine's image may not have one.
  cp -L /usr/lib/x86_64-linux-gnu/libvulkan.so.1 "$dir/lib/"
  strip --strip-unneeded "$dir/lib/"*.so* 2>/dev/null || true
  mkdir -p "$dir/cuda/nvvm/libdevice"
  cp third_party/cuda_nvcc/nvvm/libdevice/libdevice.10.bc "$dir/cuda/nvvm/libdevice/"
  "$bin" record --task transfer_cube --episodes 2 --width 64 --height 48 --render-quality draft --frames png --out "$dir/tc" >/dev/null
  cp scripts/check/gpu.sh "$dir/"
  tar -C "$(dirname "$dir")" -cJf "$dir.tar.xz" "$(basename "$dir")"
  size=$(stat -c %s "$dir.tar.xz")
  echo "gpu.sh: packed $dir ($(du -sh "$dir" | cut -f1) unpacked, $(du -h "$dir.tar.xz" | cut -f1) as $dir.tar.xz; the limit is 64 MiB)"
  echo "gpu.sh: the largest files of the bundle (unpacked):"
  (cd "$dir" && du -b mimic lib/* | sort -rn | head -n 5 | awk '{ printf "  %6.1f MiB  %s\n", $1 / 1048576, $2 }')
  # What travels to a GPU machine is the checkout's tracked and untracked files plus what is
  # carried, 64 MiB in all: the checkout's own files (after `slim`) count against the bundle.
  tree=$(travelling | xargs -0 du -b | awk '{ s += $1 } END { print s + 0 }')
  echo "gpu.sh: the checkout after \`slim\` is $((tree / 1024 / 1024)) MiB, the bundle $((size / 1024 / 1024)) MiB: $(((size + tree) / 1024 / 1024)) MiB of the 64 MiB"
  if [ $((size + tree)) -gt $((64 * 1024 * 1024)) ]; then
    echo "gpu.sh: the bundle and the checkout are over the 64 MiB a GPU machine takes: not ready to ship" >&2
    exit 1
  fi
  ;;
slim)
  for f in "${heavy[@]}"; do
    [ -e "$f" ] || continue
    git diff --quiet -- "$f" || { echo "gpu.sh: $f has changes git does not hold: not deleting it" >&2; exit 1; }
    rm -- "$f"; echo "gpu.sh: deleted $f (\`scripts/check/gpu.sh unslim\` restores it)"
  done
  ;;
unslim)
  git checkout -- "${heavy[@]}" && echo "gpu.sh: restored ${heavy[*]}"
  ;;
run)
  tol="${TOL:-1e-3}"
  if [ -x "$dir/mimic" ]; then bin="$dir/mimic"; else bin="${MIMIC_BIN:-${CARGO_TARGET_DIR:-target}/debug/mimic}"; fi
  export LD_LIBRARY_PATH="$dir/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
  export CUDA_PATH="${CUDA_PATH:-$PWD/$dir/cuda}"
  # NVIDIA's Vulkan driver where the machine's loader does not look for it by itself.
  nvidia_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$nvidia_icd" ]; then export VK_DRIVER_FILES=$nvidia_icd; fi
  data="$dir/tc"; [ -d "$data" ] || data="${DATASET:?no $dir/tc: pack first, or give DATASET}"
  work="$(mktemp -d "${TMPDIR:-/tmp}/mimic-gpu.XXXXXX")"
  # The logs come back from a device call under $OUT; KEEP=1 keeps the folder here.
  finish() {
    if [ -n "${OUT:-}" ] && [ -d "$OUT" ]; then tar -C "$work" -czf "$OUT/gpu_logs.tar.gz" --exclude='*.safetensors' --exclude='*.bin' . || true; fi
    if [ "${KEEP:-0}" = 1 ]; then echo "gpu.sh: kept $work" >&2; else rm -rf "$work"; fi
  }
  trap finish EXIT
  export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$work}"
  "$bin" doctor --json > "$work/doctor.json" 2>/dev/null || true
  python3 - "$work/doctor.json" <<'PY'
import json, sys
try:
    d = json.load(open(sys.argv[1]))
except Exception as e:
    sys.exit(f"gpu.sh: mimic doctor gave no report ({e})")
for dev in d["devices"]:
    print("gpu.sh: device", dev["device"], "opens" if dev["ok"] else "does not open: " + dev["why"])
PY
  write() {  # name policy-lines
    printf '[run]\nname = "%s"\noutput_dir = "%s"\n[dataset]\npath = "%s"\nheld_out_episodes = [1]\n[policy]\n%b\n[train]\nsteps = 20\nbatch_size = 4\nlog_every = 1\ncheckpoint_every = 20\neval_every = 20\n' \
      "$1" "$work/runs" "$data" "$2" > "$work/$1.toml"
  }
  write bc 'type = "bc"\nhidden = [32, 32]'
  write act 'type = "act"\nchunk_size = 8\nn_action_steps = 4\nbackbone = "small"\ndim_model = 32\nn_heads = 4\ndim_feedforward = 64\nn_encoder_layers = 1\nn_vae_encoder_layers = 1\nlatent_dim = 4\ndropout = 0.0'
  for name in bc act; do
    for device in cpu cuda wgpu; do
      if ! timeout 300 "$bin" train "$work/$name.toml" --set "run.name=${name}_$device" --set "run.device=\"$device\"" > "$work/${name}_$device.log" 2>&1; then
        tail -n 3 "$work/${name}_$device.log" | sed "s/^/gpu.sh: $name on $device: /"
      fi
    done
  done
  for device in cuda wgpu; do
    timeout 180 "$bin" bench act --device "$device" --size 480x640 --dim 512 --ff 3200 --batch 8 --steps 10 --calls 20 \
      > "$work/bench_$device.txt" 2> "$work/bench_$device.log" || tail -n 3 "$work/bench_$device.log" | sed "s/^/gpu.sh: bench act on $device: /"
  done
  python3 - "$work" "$tol" <<'PY'
import json, os, sys
work, tol = sys.argv[1], float(sys.argv[2])
def curve(name, device):
    p = os.path.join(work, "runs", f"{name}_{device}", "metrics.jsonl")
    if not os.path.exists(p):
        return None
    return [r["loss"] for r in map(json.loads, open(p)) if "loss" in r]
out = {"doctor": {d["device"]: (d["ok"] or d["why"]) for d in json.load(open(os.path.join(work, "doctor.json")))["devices"]}}
status = 0
for name in ("bc", "act"):
    cpu = curve(name, "cpu")
    if cpu is None:
        out[name] = "the CPU run failed"; status = 1; continue
    for device in ("cuda", "wgpu"):
        gpu = curve(name, device)
        if gpu is None:
            out[f"{name}_{device}"] = "did not run"; continue
        gap = max(abs(a - b) / max(abs(a), 1e-12) for a, b in zip(cpu, gpu))
        out[f"{name}_{device}"] = {"steps": len(gpu), "max_relative_gap": gap, "pass": gap < tol and len(gpu) == len(cpu)}
        status |= 0 if out[f"{name}_{device}"]["pass"] else 1
for device in ("cuda", "wgpu"):
    p = os.path.join(work, f"bench_{device}.txt")
    text = open(p).read().strip() if os.path.exists(p) else ""
    out[f"act_lerobot_defaults_{device}"] = text.splitlines() if text else "did not run"
print(json.dumps(out))
sys.exit(status)
PY
  ;;
*)
  echo "usage: scripts/check/gpu.sh pack [DIR] | run [DIR] | slim | unslim" >&2; exit 2 ;;
esac
