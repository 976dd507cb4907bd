#!/usr/bin/env bash
# Simulation speed, mimic beside gym-aloha 0.1.5 on this machine in the same run: control steps
# per second without rendering, and top-camera frames per second at 640x480 and 160x120 (ours
# also at --render-quality fast).
#   scripts/bench/sim.sh [STEPS] [FRAMES]
# gym-aloha runs from the venv named by GYM_ALOHA_VENV (default third_party/venv-gym-aloha,
# created with `pip install gym-aloha==0.1.5` when missing). Rendering on both sides goes
# through EGL (MUJOCO_GL=egl for dm_control).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
steps="${1:-2000}"
frames="${2:-50}"
bash scripts/bootstrap.sh
# The same build as scripts/test.sh (one feature set: burn compiles once for both).
cargo build --locked -q --workspace --all-targets
bin="${CARGO_TARGET_DIR:-target}/debug/mimic"
venv="${GYM_ALOHA_VENV:-third_party/venv-gym-aloha}"
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q gym-aloha==0.1.5
fi
ours=$("$bin" bench sim --steps "$steps" --frames "$frames" --json)
theirs=$(MUJOCO_GL=egl "$venv/bin/python" scripts/bench/sim_gym_aloha.py "$steps" "$frames" 2>/dev/null | tail -n 1)
echo "mimic:     $ours"
echo "gym-aloha: $theirs"
python3 - "$ours" "$theirs" <<'PY'
import json, sys
a, b = json.loads(sys.argv[1]), json.loads(sys.argv[2])
print(f"steps/s without rendering: mimic {a['steps_per_s']:.0f}, gym-aloha physics {b['steps_per_s']:.0f}, ratio {a['steps_per_s'] / b['steps_per_s']:.1f}x")
print(f"gym-aloha env.step as users run it (480x640 image every step): {b['env_steps_per_s_as_users_run_it']:.1f} steps/s")
for ra, rf, rd, rb in zip(a["render"], a["render_fast"], a["render_draft"], b["render"]):
    print(f"top camera {ra['width']}x{ra['height']}: mimic {ra['render_fps']:.1f} fps (--render-quality fast: {rf['render_fps']:.1f}, draft: {rd['render_fps']:.1f}), gym-aloha {rb['render_fps']:.1f} fps")
    print(f"  steps/s with that image every step: mimic {ra['steps_per_s_with_render']:.1f} (fast: {rf['steps_per_s_with_render']:.1f}, draft: {rd['steps_per_s_with_render']:.1f})")
PY
