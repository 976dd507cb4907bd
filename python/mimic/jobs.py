"""mimic's jobs from Python: the application library's typed functions, in this process.

- `train(config, overrides=(), **settings)`: `config` is a TOML path or a dict with the TOML's
  keys (`{"dataset": {...}, "policy": {"type": "bc", ...}, "train": {...}, "run": {...}}`);
  returns the run's summary (`train_summary.json` of neural policies, `metrics.json` of
  primitives) with `run_dir` and `interrupted` added. Ctrl-C stops a neural run at its next step
  with a checkpoint (resume with `train(resume=run_dir)`), then raises KeyboardInterrupt.
- `record(task, out, episodes=50, ...)`: scripted demonstrations into a LeRobot v3.0 dataset
  (`expert="replanning"`: the closed-loop expert; `noise=STD`: DART).
- `dagger(config, overrides=(), rounds=..., episodes=..., beta=...)`: DAgger rounds with the
  re-planning expert labelling the policy's own states; returns every round's figures.
- `eval_offline(checkpoint, ...)`: a policy against its run's held-out episodes.
- `eval_sim(checkpoint=None, task=..., ...)`: closed-loop evaluation; `policy="scripted"` runs the
  task's expert.

Each takes the settings of its `mimic` command by their names (`episodes`, `seed`, `workers`,
`render_quality`, ...), with the command's defaults, and `threads=N` for a thread pool of its
own. Bad settings or inputs raise `MimicError` (a ValueError) whose message is what the command
line prints: the file, the key, the reason. Progress goes to the `mimic` logger, and to a bar
on stderr where that is a terminal.
"""

import json
import logging
import os
import sys
import time
from pathlib import Path

from . import _native
from ._native import MimicError

_log = logging.getLogger("mimic")


class _Progress:
    """Renders a job's progress: a bar on a terminal, `logging` lines at every tenth otherwise."""

    def __init__(self):
        self.tty = sys.stderr.isatty()
        self.what, self.total, self.start = None, 0, 0.0

    def __call__(self, kind, text, done, total):
        if kind == "message":
            if self.tty:
                sys.stderr.write(("\r\033[K" if self.what else "") + text + "\n")
                sys.stderr.flush()
            _log.info("%s", text)
        elif kind == "begin":
            self.what, self.total, self.start, self.done = text, total, time.monotonic(), 0
        elif kind == "set" and self.what:
            before, self.done = self.done, done
            if self.tty:
                width = 30
                filled = width * done // max(self.total, 1)
                note = f", {text}" if text else ""
                sys.stderr.write(f"\r{self.what} [{'=' * filled}{' ' * (width - filled)}] {done}/{self.total}{note}")
                sys.stderr.flush()
            elif self.total and done * 10 // self.total != before * 10 // self.total:
                _log.info("%s: %d/%d, %.0f s", self.what, done, self.total, time.monotonic() - self.start)
        elif kind == "end":
            if self.tty and self.what:
                sys.stderr.write("\r\033[K")
                sys.stderr.flush()
            self.what = None


def _run(kind, spec, threads=None):
    spec = {k: (os.fspath(v) if isinstance(v, os.PathLike) else v) for k, v in spec.items()}
    out = _native.job(kind, json.dumps(spec), _Progress(), None if threads is None else int(threads))
    return json.loads(out)


def _strings(values):
    if isinstance(values, (str, bytes)):
        raise MimicError(f"overrides: a list of KEY=VALUE strings, not the string {values!r}")
    return [str(v) for v in values]


def train(config=None, overrides=(), *, resume=None, workers=1, threads=None):
    """Trains `config` (a TOML path, or a dict of the TOML's keys) with `overrides`
    (`KEY=VALUE` strings as `--set` takes them), or continues the run `resume`."""
    if config is not None and not isinstance(config, dict):
        config = os.fspath(config)
    spec = {"config": config, "overrides": _strings(overrides), "resume": None if resume is None else os.fspath(resume), "workers": int(workers)}
    report = _run("train", spec, threads)
    summary = dict(report.get("summary") or {})
    summary["run_dir"] = report["run_dir"]
    summary["interrupted"] = report["interrupted"]
    return summary


def run_dir(config, overrides=()):
    """The run folder `train(config, overrides)` writes, without training."""
    if not isinstance(config, dict):
        config = os.fspath(config)
    return Path(_native.run_dir(json.dumps({"config": config, "overrides": _strings(overrides)})))


def record(task, out, *, threads=None, **settings):
    """Records scripted demonstrations of `task` into the new dataset folder `out`; settings:
    episodes, seed, cameras, width, height, no_images, keep_failed, workers, dims,
    render_quality, noise, noise_fraction, expert ("scripted", "replanning" or "hybrid"), frames ("video"
    or "png": PNG images in the parquet files instead of mp4 videos). Returns the
    report (dataset, episodes, successes, kept, frames, seconds)."""
    return _run("record", {"task": task, "out": os.fspath(out), **settings}, threads)


def dagger(config, overrides=(), *, rounds=None, episodes=None, beta=None, eval_episodes=None, task=None, expert=None, takeover=None,
           workers=1, threads=None):
    """DAgger on `config` (a TOML path or a dict of its keys, as `train` takes): round 0 trains on
    its demonstrations; each further round rolls the last policy out for `episodes` episodes (the
    re-planning expert acting at a step with probability beta**round), labels every visited
    state with the expert, adds them to the data and trains again. Settings left None come from
    the config's [dagger] table, else mimic's defaults (3 rounds, 20 episodes, beta 0.5).
    `expert` is "replanning" or "hybrid"; `takeover=(FROM, TO)` makes takeover rollouts instead
    (the learner drives to a step in FROM..=TO, the expert takes over, only its successful part is
    kept). Goes on where an interrupted job stopped. Returns {run_dir, rounds: [...], interrupted}."""
    if not isinstance(config, dict):
        config = os.fspath(config)
    spec = {"config": config, "overrides": _strings(overrides), "rounds": rounds, "episodes": episodes, "beta": beta,
            "eval_episodes": eval_episodes, "task": task, "expert": expert,
            "takeover": None if takeover is None else [int(t) for t in takeover], "workers": int(workers)}
    return _run("dagger", spec, threads)


def eval_offline(checkpoint, *, threads=None, **settings):
    """Evaluates `checkpoint` on its run's held-out episodes; settings: dataset, plot, set,
    device. Returns the report (mse, l1, per_joint_mse, mse_by_horizon, plot, ...)."""
    return _run("eval_offline", {"checkpoint": os.fspath(checkpoint), **settings}, threads)


def eval_sim(checkpoint=None, task="transfer_cube", *, policy=None, overrides=(), all_checkpoints=False, threads=None, **settings):
    """Closed-loop evaluation of `checkpoint` (or `policy="scripted"` / `"replanning"` / `"hybrid"`) on `task`;
    settings: episodes, seed, workers, max_steps, render_quality, width, height, dims, video,
    video_episodes, device, perturb (a dict: noise, noise_steps, push, push_step). `overrides` are `policy.KEY=VALUE` strings. Returns the report.
    `all_checkpoints=True` evaluates every kept checkpoint of the run `checkpoint` and its
    `best/` on the same episodes and returns the success curve (RUN/success_curve.json), whose
    `most_successful` names the step checkpoint to choose (the latest of equals) and its path."""
    if (checkpoint is None) == (policy is None):
        raise MimicError("give a checkpoint or policy='scripted' (or 'replanning', 'hybrid')")
    spec = {"task": task, "policy": policy, "checkpoint": None if checkpoint is None else os.fspath(checkpoint), "set": _strings(overrides), **settings}
    if all_checkpoints:
        if checkpoint is None:
            raise MimicError("all_checkpoints needs the run folder as checkpoint")
        return _run("eval_all_checkpoints", spec, threads)
    return _run("eval_sim", spec, threads)


def import_lerobot_act(source, out):
    """Imports the LeRobot ACT folder `source` (a `save_pretrained` folder) into the new mimic
    checkpoint folder `out`; returns (checkpoint, params, stats)."""
    return _run("import_lerobot_act", {"source": os.fspath(source), "out": os.fspath(out)})


def export_lerobot_act(checkpoint, out, resize=True):
    """Exports a mimic ACT checkpoint into the new LeRobot folder `out`, with its processors."""
    return _run("export_lerobot_act", {"source": os.fspath(checkpoint), "out": os.fspath(out), "resize": bool(resize)})


def report(*runs, out=None):
    """Writes the HTML report page of one run folder (`RUN/report.html`), or one page laying
    several runs over each other (`report.html` in their common parent, or `out`). Returns
    (path, runs, plots, beside)."""
    if not runs:
        raise MimicError("give at least one run folder")
    return _run("report", {"runs": [os.fspath(r) for r in runs], "out": None if out is None else os.fspath(out)})
