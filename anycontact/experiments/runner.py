"""Run one experiment on a backend, write its data, summary JSON and figure.

Backends
--------
- ``rigid``: in-process, lock-step, the rigid reference plant (Pinocchio ABA) with the scenario's
  human replayed by :class:`~anycontact.experiments.hand.ScenarioContact` and an *ideal* contact
  estimate (true point and force). Checks the laws, not the estimator.
- ``stack``: the full multi-process stack (:mod:`anycontact.experiments.stack`): launcher,
  sim_bridge (the emulator as a KRC over UDP FRI, lock-step pacing by default), robot service,
  estimator, controller, recorder, over Zenoh; the data come from the recorder's MCAP file. The
  contact point is the emulator's ground truth relayed as the contact location by default
  (``perception=True``: camera + perception services instead; summary.json says which).
- ``emulator``: in-process, lock-step, the elastic MuJoCo emulator (``anycontact.hal.sim.emulator``) with its
  virtual human, the real estimator algorithm (``anycontact.services.estimator``) on the measured joint
  torques, and the true contact point as the perception stand-in. Available once
  ``anycontact.hal.sim.emulator`` is importable.

Output directory (default ``.run/experiments/<name>-<backend>/``): ``data.npz`` (every recorded
array), ``summary.json`` (configuration, checks, counters, timing), ``figure.png``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from anycontact.common.config import to_builtins
from anycontact.common.control.gains import ControllerConfig, apply_request, config_to_dict
from anycontact.common.robot_params import load_robot_params
from anycontact.experiments.checks import CHECKS
from anycontact.experiments.definitions import Experiment
from anycontact.experiments.hand import ScenarioContact
from anycontact.experiments.inprocess import Recording, run_rigid
from anycontact.experiments.plots import plot_experiment

BACKENDS = ("rigid", "emulator", "stack")


class ProgressBar:
    """A one-line text progress bar on stderr, redrawn at most every 1 %."""

    def __init__(self, label: str, total_s: float, stream=None, width: int = 40) -> None:
        self.label, self.total_s, self.width = label, total_s, width
        self.stream = stream or sys.stderr
        self._last = -1
        self._t0 = time.monotonic()

    def __call__(self, k: int, n: int) -> None:
        pct = int(100 * (k + 1) / n)
        tty = getattr(self.stream, "isatty", lambda: False)()
        if pct == self._last or (not tty and pct % 10 and k + 1 != n):
            return
        self._last = pct
        fill = int(self.width * (k + 1) / n)
        t_sim = self.total_s * (k + 1) / n
        wall = time.monotonic() - self._t0
        self.stream.write(f"{chr(13) if tty else ''}{self.label} [{'#' * fill}{'.' * (self.width - fill)}] {pct:3d}% "
                          f"t={t_sim:5.1f}/{self.total_s:.1f} s  wall {wall:5.1f} s")
        if k + 1 == n or not tty:
            self.stream.write("\n")
        self.stream.flush()


def controller_config(exp: Experiment) -> ControllerConfig:
    cfg, _ = apply_request(ControllerConfig(), exp.request)
    return cfg


def run_backend(exp: Experiment, backend: str, progress: bool = True, out: Path | None = None,
                perception: bool = False, pacing: str = "lockstep", robot: str = "lwr4") -> Recording:
    """Run ``exp`` on ``backend`` with the robot of ``common/robots/<robot>.toml`` (the stack: that
    robot's simulated profile, :func:`anycontact.experiments.stack.sim_profile_for`)."""
    params = load_robot_params(robot)
    cfg = controller_config(exp)
    bar = ProgressBar(f"{exp.name} ({backend})", exp.duration_s) if progress else None
    q0 = np.radians(exp.start_deg(params))
    if backend == "rigid":
        segs = [ScenarioContact(c, params) for c in exp.contacts]
        return run_rigid(params, q0, cfg, segs, exp.duration_s, safety=exp.safety, on_cycle=bar)
    if backend == "emulator":
        from anycontact.experiments.emulated import run_emulated  # needs anycontact.hal.sim.emulator

        return run_emulated(params, exp, cfg, on_cycle=bar)
    if backend == "stack":
        from anycontact.experiments.stack import run_stack  # the multi-process stack

        return run_stack(params, exp, (out or Path(".run/experiments") / f"{exp.name}-stack"), on_cycle=bar,
                         perception=perception, pacing=pacing)
    raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")


def run_experiment(exp: Experiment, backend: str = "rigid", out_dir: str | Path | None = None,
                   progress: bool = True, plot: bool = True, perception: bool = False,
                   pacing: str = "lockstep", robot: str = "lwr4") -> dict[str, Any]:
    """Run, check, and write data.npz / summary.json / figure.png; returns the summary."""
    out = Path(out_dir) if out_dir else Path(".run/experiments") / f"{exp.name}-{backend}"
    out.mkdir(parents=True, exist_ok=True)
    exp = exp.for_robot(load_robot_params(robot))  # the robot's start pose and contact placement
    t0 = time.monotonic()
    load_before = os.getloadavg()[0]
    rec = run_backend(exp, backend, progress, out, perception, pacing, robot)
    wall = time.monotonic() - t0
    # the host's load: on a shared 2-core host the stack's deadline misses grow with it
    load = {"load_avg_1min_start": round(load_before, 2), "load_avg_1min_end": round(os.getloadavg()[0], 2),
            "cpus": os.cpu_count()}
    params = load_robot_params(robot)
    try:
        checks = CHECKS[exp.name](exp, rec, params)
    except (ValueError, IndexError) as exc:  # e.g. an empty window: data missing from the run
        checks = {"passed": False, "error": f"check could not be computed: {exc}"}
    np.savez_compressed(out / "data.npz", **rec.arrays())
    summary = {
        "experiment": exp.name, "section": exp.section, "title": exp.title, "backend": backend, "robot": robot,
        "q0_deg": list(exp.start_deg(params)),
        "estimate": {"rigid": "ideal (true contact point and force)",
                     "emulator": "estimator algorithm on measured torques; contact point = ground truth",
                     "stack": ("estimator service; contact point from camera + perception services" if perception
                               else "estimator service; contact point = ground truth relayed as the contact location"),
                     }[backend],
        "contact_point": "ground_truth" if backend != "stack" or not perception else "perception",
        **({"krc_pacing": pacing} if backend == "stack" else {}),
        "duration_s": exp.duration_s, "wall_s": round(wall, 2), "cycles": len(rec.t), "host": load,
        "controller": config_to_dict(controller_config(exp)),
        "safety": to_builtins(exp.safety),
        "human": exp.scenario_dict(), "checks": checks, "passed": bool(checks["passed"]),
        "counters": rec.counters, "guard_trip": rec.trip_reason, **rec.reports,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    if plot:
        plot_experiment(exp, rec, out / "figure.png", backend)
    summary["out_dir"] = str(out)
    return summary


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(type(o).__name__)
