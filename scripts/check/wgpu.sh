#!/usr/bin/env bash
# burn's wgpu backend on this machine's Vulkan driver (on a CPU-only box, Mesa's software Vulkan,
# lavapipe: Debian's mesa-vulkan-drivers): builds mimic with `--features wgpu`, trains a tiny BC
# and a tiny camera ACT a few steps with run.device = "wgpu" and on the CPU, and checks that the
# two loss curves agree (relative gap below TOL, default 1e-3: the GPU kernels sum in another
# order). Prints each curve's largest gap and PASS, or what failed.
#   scripts/check/wgpu.sh [STEPS]   (default 5)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
steps="${1:-5}" tol="${TOL:-1e-3}"
if ! dpkg-query -W -f='${Status}' mesa-vulkan-drivers 2>/dev/null | grep -q "install ok installed"; then
  sudo_cmd=(); [ "$(id -u)" != 0 ] && sudo_cmd=(sudo)
  DEBIAN_FRONTEND=noninteractive "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends mesa-vulkan-drivers libvulkan1 >/dev/null
fi
# FEATURES=cuda,wgpu (what .ci/run builds, after `scripts/bootstrap.sh --gpu`) also compiles the
# CUDA backend: with no NVIDIA driver here, `mimic doctor` must say so for `cuda`. The build is
# without the default features (no FFmpeg, no MPI), the one `scripts/check/gpu.sh pack` ships
# to GPU machines, so its camera data is recorded with PNG frames.
features="${FEATURES:-wgpu}"
export CUDARC_CUDA_VERSION="${CUDARC_CUDA_VERSION:-12080}"
cargo build --locked -q -p mimic-cli --no-default-features --features "$features"
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
work="$(mktemp -d "${TMPDIR:-/tmp}/mimic-wgpu.XXXXXX")"
trap 'rm -rf "$work"' EXIT
# The Vulkan loader wants a runtime folder.
export XDG_RUNTIME_DIR="${XDG_RUNTIME_DIR:-$work}"

"$bin" doctor --json > "$work/doctor.json"
python3 -c 'import json,sys; [print("check_wgpu: device", d["device"], "ok" if d["ok"] else "no: " + d["why"]) for d in json.load(open(sys.argv[1]))["devices"]]' "$work/doctor.json"
case ",$features," in
  *,cuda,*)
    driver=0
    for d in /usr/lib/x86_64-linux-gnu /usr/lib64 /usr/lib; do [ -e "$d/libcuda.so.1" ] && driver=1; done
    if [ "$driver" = 1 ]; then
      echo "check_wgpu: an NVIDIA driver is here: the missing-driver checks do not apply"
    else
      python3 - "$work/doctor.json" <<'PY' || exit 1
import json, sys
cuda = next(d for d in json.load(open(sys.argv[1]))["devices"] if d["device"].startswith("cuda"))
if cuda["ok"] or "no NVIDIA driver" not in cuda["why"] or "built without" in cuda["why"]:
    sys.exit("check_wgpu: FAIL: with the cuda backend built and no driver, doctor says: " + cuda.get("why", "ok"))
print("check_wgpu: cuda backend built; no NVIDIA driver here, as doctor says")
PY
      # The device code of this build on the host: asking a run for `cuda` here is a clear error
      # naming the device and the driver's library, before any work, and no panic. (A `cargo
      # test` of the crate with these features would unify features differently and build burn
      # again.)
      printf '[run]\nname = "c"\noutput_dir = "%s"\ndevice = "cuda"\n[dataset]\npath = "%s"\n[policy]\ntype = "bc"\n' "$work/runs" "$work/none" > "$work/cuda.toml"
      if "$bin" train "$work/cuda.toml" > "$work/cuda.log" 2>&1; then
        echo "check_wgpu: FAIL: training on cuda without a driver succeeded"; exit 1
      fi
      if grep -q "device \`cuda" "$work/cuda.log" && grep -q "libcuda.so.1" "$work/cuda.log" && ! grep -q panicked "$work/cuda.log"; then
        echo "check_wgpu: run.device = \"cuda\" without a driver: $(grep -m1 error "$work/cuda.log" | cut -c1-160)"
      else
        echo "check_wgpu: FAIL: run.device = \"cuda\" without a driver said:"; cat "$work/cuda.log"; exit 1
      fi
    fi
    ;;
esac
if ldd "$bin" | grep -q libavcodec; then
  echo "check_wgpu: FAIL: the build without the default features links FFmpeg"; exit 1
fi
"$bin" record --task transfer_cube --episodes 2 --width 64 --height 48 --render-quality fast --frames png --out "$work/tc" >/dev/null 2>&1
# A video is a clear error in this build, before anything is written.
if "$bin" record --task transfer_cube --episodes 1 --width 64 --height 48 --out "$work/tc_video" > "$work/video.log" 2>&1 \
  || [ -e "$work/tc_video" ] || ! grep -q "built without FFmpeg" "$work/video.log" || grep -q panicked "$work/video.log"; then
  echo "check_wgpu: FAIL: recording video without FFmpeg said:"; cat "$work/video.log"; exit 1
fi
echo "check_wgpu: no FFmpeg in this build: $(grep -m1 error "$work/video.log" | cut -c1-140)"
runs="$work/runs"
write() {  # name policy-lines
  printf '[run]\nname = "%s"\noutput_dir = "%s"\n[dataset]\npath = "%s"\nheld_out_episodes = [1]\n[policy]\n%b\n[train]\nsteps = %s\nbatch_size = 4\nlog_every = 1\ncheckpoint_every = %s\neval_every = %s\n' \
    "$1" "$runs" "$work/tc" "$2" "$steps" "$steps" "$steps" > "$work/$1.toml"
}
write bc 'type = "bc"\nhidden = [32, 32]'
write act 'type = "act"\nchunk_size = 8\nn_action_steps = 4\nbackbone = "small"\ndim_model = 32\nn_heads = 4\ndim_feedforward = 64\nn_encoder_layers = 1\nn_vae_encoder_layers = 1\nlatent_dim = 4\ndropout = 0.1'
status=0
for name in bc act; do
  for device in cpu wgpu; do
    if ! "$bin" train "$work/$name.toml" --set "run.name=${name}_$device" --set "run.device=\"$device\"" > "$work/${name}_$device.log" 2>&1; then
      echo "check_wgpu: $name on $device failed:"; tail -n 20 "$work/${name}_$device.log"; status=1
    fi
  done
  [ "$status" = 0 ] || continue
  python3 - "$runs/${name}_cpu/metrics.jsonl" "$runs/${name}_wgpu/metrics.jsonl" "$name" "$tol" <<'PY' || status=1
import json, sys
a, b = ([r["loss"] for r in map(json.loads, open(p)) if "loss" in r] for p in sys.argv[1:3])
gap = max(abs(x - y) / max(abs(x), 1e-12) for x, y in zip(a, b))
ok = len(a) == len(b) and gap < float(sys.argv[4])
print(f"check_wgpu: {sys.argv[3]}: {len(a)} steps, largest relative loss gap wgpu vs cpu {gap:.2e} ({'ok' if ok else 'TOO LARGE'})")
sys.exit(0 if ok else 1)
PY
  # The wgpu checkpoint evaluates on the CPU (checkpoints do not depend on the device).
  "$bin" eval offline --checkpoint "$runs/${name}_wgpu" --json > /dev/null || { echo "check_wgpu: the wgpu checkpoint of $name does not load on the CPU"; status=1; }
  # A run resumes in this build: burn reads the optimizer state back on its default device,
  # which in a CUDA build is CUDA unless mimic sets it (no driver here: a panic).
  if "$bin" train --resume "$runs/${name}_cpu" --set "train.steps=$((steps + 2))" > "$work/${name}_resume.log" 2>&1; then
    echo "check_wgpu: $name: resumed for 2 more steps in this build"
  else
    echo "check_wgpu: $name: resuming failed in this build:"; tail -n 5 "$work/${name}_resume.log"; status=1
  fi
done
[ "$status" = 0 ] && echo PASS || echo FAIL
exit "$status"
