"""mimic from Python: gymnasium ALOHA environments, a LeRobot dataset reader and trained policies.

    import gymnasium, mimic
    env = gymnasium.make("mimic/AlohaInsertion-v0", obs_type="pixels_agent_pos")
    ds = mimic.LeRobotDataset("datasets/transfer_cube", delta_timestamps={"action": [i / 50 for i in range(100)]})
    policy = mimic.load_policy("checkpoints/act_transfer_cube")

The heavy work runs in Rust (`mimic._native`) with the GIL released.
"""

import ctypes as _ctypes
import os as _os
from pathlib import Path as _Path

# The wheel carries MuJoCo's library and the ALOHA scenes (`_third_party/`, copied in by
# scripts/bootstrap.sh before the build). MuJoCo is loaded here by path before the extension
# module needs it, so nothing depends on LD_LIBRARY_PATH or on the `mujoco` PyPI package.
_here = _Path(__file__).resolve().parent
_tp = _here / "_third_party"
if (_tp / "aloha").is_dir() and "MIMIC_THIRD_PARTY" not in _os.environ:
    _os.environ["MIMIC_THIRD_PARTY"] = str(_tp)
for _lib in sorted((_tp / "mujoco" / "lib").glob("libmujoco.so.*")):
    # RTLD_LOCAL: MuJoCo's symbols stay out of the process's global namespace, so the `mujoco`
    # package (its own libmujoco, plugins that register decoders) shares the process with mimic.
    _ctypes.CDLL(str(_lib), mode=_os.RTLD_LOCAL)
    break

from . import _native  # noqa: E402
from ._native import MUJOCO_VERSION, __version__  # noqa: E402,F401
from .data import LeRobotDataset, Loader  # noqa: E402,F401
from ._native import MimicError  # noqa: E402,F401
from .policy import Policy, load_policy  # noqa: E402,F401
from .jobs import dagger, eval_offline, eval_sim, export_lerobot_act, import_lerobot_act, record, report, train  # noqa: E402,F401
from . import envs as _envs  # noqa: E402

_envs.register_all()

__all__ = ["LeRobotDataset", "Loader", "Policy", "MimicError", "load_policy", "train", "record", "eval_offline", "eval_sim", "import_lerobot_act", "export_lerobot_act", "report", "MUJOCO_VERSION", "__version__"]
