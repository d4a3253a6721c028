"""``anycontact up <profile> --demo``: the main job's experiment, from readiness to verdict.

1. The launcher has started every service (dependency order, each alive).
2. **Readiness barrier** (:meth:`Launcher.wait_ready`): every service reports ready at once —
   perception able to locate, estimator and controller running, the recorder writing — and the
   robot is in torque command mode; a progress line says what is still awaited.
3. The virtual human's scenario starts (:meth:`Launcher.start_scenario`: the sim bridge holds it
   until asked; its times count from that KRC time t0). The demo runs until the scenario's last
   contact has ended plus :data:`TAIL_S` (``--seconds`` overrides), with a progress line (one line
   redrawn on a terminal, a line every :data:`PROGRESS_EVERY_S` otherwise).
4. Everything stops (the recorder closes its file), then the recording is read back and
   :mod:`anycontact.launcher.demo_report` computes the table per push, the timing line and the
   rules. The table, the rules and the verdict are printed and written as
   ``<recording>.summary.json`` next to the recording; the exit code is 0 only when no rule failed.

An emulator holds its scenario when it is configured to (``scenario_start = "on_request"``: the
sim bridge's, or the robot service's in-process backend as in ``sim-inproc``). One that runs it from
its own start (``secure``) cannot: its times are KRC times from the emulator's start, the table uses
them as they are (pushes before the recording started are reported as not recorded).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from anycontact.common import messages as m
from anycontact.common.profile import Profile
from anycontact.common.timing_watch import TimingWatch
from anycontact.launcher import demo_report as dr
from anycontact.launcher.supervisor import READY_TIMEOUT_S, Launcher

#: [s] the demo runs this long after the scenario's last contact ended (the release settles)
TAIL_S = 1.5
#: [s] demo length of a profile without a scenario (and without --seconds)
DEFAULT_SECONDS = 20.0
#: [s] a progress line this often when stdout is not a terminal
PROGRESS_EVERY_S = 5.0
#: the KRC clock for the progress line and the end of the demo: every n-th ground-truth sample is decoded
CLOCK_EVERY = 20


class Progress:
    """One status line: redrawn in place on a terminal, else printed every PROGRESS_EVERY_S."""

    def __init__(self, enabled: bool, stream: Any = None) -> None:
        self.stream = stream or sys.stdout
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last = -1e9
        self._width = 0

    def show(self, text: str) -> None:
        if not self.enabled:
            return
        if self.tty:
            pad = max(0, self._width - len(text))
            self.stream.write("\r" + text + " " * pad)
            self._width = len(text)
            self.stream.flush()
        elif time.monotonic() - self._last >= PROGRESS_EVERY_S:
            self._last = time.monotonic()
            self.stream.write(text + "\n")
            self.stream.flush()

    def done(self) -> None:
        if self.enabled and self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


class KrcClock:
    """The emulator's KRC time [s] from its ground-truth stream (every CLOCK_EVERY-th sample)."""

    def __init__(self) -> None:
        self.decoder = m.Decoder(m.GroundTruth)
        self.n = 0
        self.time: float | None = None

    def on_sample(self, sample: Any) -> None:
        self.n += 1
        if self.n % CLOCK_EVERY == 1:
            g = self.decoder.decode_sample(sample)
            if g is not None:
                self.time = float(g.time)


def impedance_stiffness(profile: Profile) -> np.ndarray | None:
    """K_p [N/m] (3x3) of the profile's controller when it runs the contact law in impedance mode
    (the displacement column applies), else None."""
    spec = profile.services.get("controller")
    if spec is None or not spec.enabled:
        return None
    from anycontact.common.config import convert_config
    from anycontact.common.control.law import law_config
    from anycontact.services.controller.config import ControllerServiceConfig

    try:
        cfg = convert_config(ControllerServiceConfig, spec.config, "[services.controller.config]")
        if cfg.law != "contact":
            return None
        ccfg = law_config("contact", cfg.law_table(), "[services.controller.config.laws.contact]").controller_config()
    except (ValueError, TypeError):
        return None
    if ccfg.mode != "impedance":
        return None
    return np.asarray(ccfg.impedance.K_p, float).reshape(3, 3)


def unheld_scenario(profile: Profile) -> dict[str, Any] | None:
    """The scenario of an emulator that runs it from its own start (the robot's in-process backend
    or a sim bridge with ``scenario_start = "immediate"``), as the sim bridge would describe it
    (t0 = 0), or None."""
    from anycontact.hal.sim.human import load_scenario
    from anycontact.hal.sim.scenario_clock import describe_contacts

    name = None
    sb = profile.services.get("sim_bridge")
    if sb is not None and sb.enabled:
        name = sb.config.get("scenario") or sb.config.get("emulator", {}).get("scenario")
    robot = profile.services.get("robot")
    if name is None and robot is not None:
        backend = robot.config.get("backend", {})
        if backend.get("kind") == "sim":
            name = backend.get("scenario")
    if not name:
        return None
    try:
        sc = load_scenario(name)
    except (OSError, ValueError):
        return None
    contacts = describe_contacts(sc)
    return {"ok": True, "scenario": sc.name, "state": "running", "t0": 0.0, "held": False, "contacts": contacts,
            "duration_s": max((c["t_start"] + c["ramp_s"] + c["hold_s"] + c["release_s"] for c in contacts),
                              default=0.0)}


def recording_of(launcher: Launcher, since_epoch: float) -> Path | None:
    """The file this run's recorder wrote (its configured ``path`` or the newest in its directory)."""
    rec = launcher.procs.get("recorder")
    if rec is None or rec.state in ("skipped", "pending"):
        return None
    from anycontact.services.recorder.service import latest_recording, recording_dir

    path = rec.spec.config.get("path")
    if path:
        p = Path(path)
        return p if p.exists() else None
    return latest_recording(recording_dir(launcher.run_dir, rec.spec.config), since=since_epoch - 1.0)


def _push_at(pushes: list[dr.Push], t: float) -> str:
    for p in pushes:
        if p.t_touch - 0.5 <= t <= p.t_end:
            return f"push {p.index}/{len(pushes)} link {p.link}"
    nxt = next((p for p in pushes if p.t_touch > t), None)
    return f"next push {nxt.index}/{len(pushes)} in {nxt.t_touch - t:4.1f} s" if nxt else "pushes done"


class DemoRun:
    """One demo: barrier, scenario, supervised run, analysis (the module docstring)."""

    def __init__(self, launcher: Launcher, seconds: float | None, ready_timeout_s: float = READY_TIMEOUT_S,
                 progress: bool = True) -> None:
        self.launcher = launcher
        self.seconds = seconds
        self.ready_timeout_s = ready_timeout_s
        self.progress = Progress(progress)
        self.watch = TimingWatch(window=5000)
        self.clock = KrcClock()
        self.started_epoch = time.time()
        self.started_mono = time.monotonic()  # the launch (the CLI builds this right before start())
        self.ready_after_launch_s: float | None = None
        self.readiness: Any = None
        self.scenario: dict[str, Any] | None = None
        self.scenario_error = ""
        self.start_error = ""
        self.timing_live: dict[str, Any] = {}
        self.services_end: dict[str, dict[str, Any]] = {}
        self.krc_window: tuple[float, float] | None = None
        self.wall_s = 0.0

    # -------------------------------------------------------------------------------- running
    def run(self, start_ok: bool = True) -> None:
        """Barrier, scenario, supervision until the scenario is over (the launcher stays up).
        ``start_ok`` False (a service failed to start): nothing runs, the rules say why."""
        la = self.launcher
        assert la.zs is not None
        if not start_ok:
            failed = [n for n, p in la.procs.items() if p.state == "failed"]
            self.start_error = f"{', '.join(failed) or 'a service'} failed to start"
            la.say(f"demo: not run: {self.start_error}")
            return
        la.zs.subscriber(la.topics.ground_truth, self.clock.on_sample)

        def waiting(what: dict[str, str], waited: float) -> None:
            self.progress.show(f"[demo] waiting {waited:5.1f} s for ready: "
                               + ", ".join(f"{n} ({w})" for n, w in what.items()))

        self.readiness = la.wait_ready(self.ready_timeout_s, on_wait=waiting)
        self.progress.done()
        self.ready_after_launch_s = time.monotonic() - self.started_mono
        if not self.readiness.ok:
            la.say(f"demo: readiness barrier not passed after {self.readiness.waited_s:.0f} s: "
                   f"{self.readiness.describe()}")
            return
        la.say(f"demo: every service ready {self.ready_after_launch_s:.1f} s after the launch "
               f"({', '.join(la.barrier_services())}{', loop closed' if la.closes_loop() else ''})")
        la.zs.subscriber(la.topics.timing, self.watch.on_sample)
        if la.holds_scenario():
            reply = la.start_scenario()
            if reply.get("ok"):
                self.scenario = {**reply, "held": True}
                la.say(f"demo: scenario {reply['scenario']!r} started at KRC t0 = {reply['t0']:.3f} s "
                       f"({len(reply['contacts'])} pushes over {reply['duration_s']:.1f} s)")
            else:
                self.scenario_error = str(reply.get("error", reply))
                la.say(f"demo: the scenario did not start: {self.scenario_error}")
                return
        else:
            self.scenario = unheld_scenario(la.profile)
            if self.scenario is not None:
                la.say(f"demo: scenario {self.scenario['scenario']!r} runs on the emulator's own clock "
                       "(not held by the barrier in this profile)")
        duration = self.seconds
        if duration is None:
            held = self.scenario is not None and self.scenario["held"]
            duration = self.scenario["duration_s"] + TAIL_S if held else DEFAULT_SECONDS
        self._supervise(duration)

    def _supervise(self, duration: float) -> None:
        la = self.launcher
        pushes = self.pushes()
        t_wall0 = time.monotonic()
        k0 = self.clock.time
        held = bool(self.scenario and self.scenario["held"])
        t0 = float(self.scenario["t0"]) if held else (k0 if k0 is not None else 0.0)
        la.say(f"demo: running for {duration:.1f} s")
        # the KRC clock decides (lock-step KRCs may run faster or slower than the wall); the wall
        # clock bounds it when the emulator stalls or there is none
        wall_limit = t_wall0 + (duration if self.clock.time is None else 2.0 * duration + 30.0)
        k = k0
        while not la.stop.is_set():
            now = time.monotonic()
            k = self.clock.time
            elapsed = (k - t0) if (k is not None and held) else (now - t_wall0)
            if elapsed >= duration or now >= wall_limit:
                break
            la.supervise_once()
            rep = self.watch.report()
            where = _push_at(pushes, k) if (k is not None and pushes) else ""
            self.progress.show(f"[demo] {min(elapsed, duration):5.1f}/{duration:.1f} s  {where:<28} "
                               f"cycles {rep['commanding_cycles']:6d}  misses {rep['deadline_misses']}")
            la.stop.wait(0.1 if self.progress.tty else 0.25)
        self.progress.done()
        self.wall_s = time.monotonic() - t_wall0
        k1 = self.clock.time
        if k is not None and k1 is not None:
            self.krc_window = (t0, k1)
        self.timing_live = self.watch.report()
        self.services_end = self.service_states()

    def service_states(self) -> dict[str, dict[str, Any]]:
        """Per started service, now: alive (process running and its token there), restarts, state."""
        la = self.launcher
        out = {}
        for name, p in la.procs.items():
            if p.state == "skipped" and not p.reason.startswith("dependency"):
                continue  # an optional dependency is missing: said loudly at start, not a failure
            alive = p.running() and (not p.spec.liveliness or name in la.alive)
            out[name] = {"alive_at_end": bool(alive and p.state == "alive"), "restarts": p.restarts,
                         "state": p.state, "reason": p.reason}
        return out

    def pushes(self) -> list[dr.Push]:
        if not self.scenario:
            return []
        return dr.pushes_from_scenario(self.scenario["contacts"], float(self.scenario["t0"]))

    # -------------------------------------------------------------------------------- analysis
    def analyse(self) -> dict[str, Any]:
        """After the launcher stopped: read the recording, build table, timing, rules (JSON-able)."""
        la = self.launcher
        if not self.services_end:  # the run ended before it started (barrier, scenario)
            self.services_end = {n: {**s, "alive_at_end": False} for n, s in self.service_states().items()}
        path = recording_of(la, self.started_epoch)
        pushes = self.pushes()
        # a run shortened by --seconds judges the pushes that ended inside it
        cut = [p for p in pushes if self.krc_window is not None and p.t_end > self.krc_window[1]]
        pushes = [p for p in pushes if p not in cut]
        period = float(la.profile.period_s)
        K_p = impedance_stiffness(la.profile)
        estimator = "estimator" in la.procs or "estimator" in la.profile.compose
        rows: list[dict[str, Any]] = []
        info: dict[str, Any] = {}
        timing: dict[str, Any] = {}
        t_from = float(self.scenario["t0"]) if self.scenario else None
        if path is not None:
            data, info = dr.load_run(path, la.topics)
            if t_from is None or not self.scenario or not self.scenario.get("held"):
                t_from = float(data.est_t[0]) if data.est_t.size else 0.0
            t_to = self.krc_window[1] if self.krc_window else (float(data.est_t[-1]) if data.est_t.size else t_from)
            gt_idx = data.truth_at_estimates()
            kin = dr.model_kinematics(la.profile.robot_params) if K_p is not None and pushes else None
            rows = [dr.push_row(data, p, gt_idx, K_p, kin, period) for p in pushes]
            timing = dr.timing_summary(data, t_from, t_to)
            if data.est_t.size:
                info["first_krc_s"] = round(float(data.est_t[0]), 3)
                info["last_krc_s"] = round(float(data.est_t[-1]), 3)
                info["ends_before_the_demo_s"] = round(max(0.0, t_to - float(data.est_t[-1])), 3)
        else:
            live = self.timing_live
            timing = {"cycles": live.get("cycles_seen", 0), "commanding_cycles": live.get("commanding_cycles", 0),
                      "misses": live.get("deadline_misses", 0), "deadline_us": 0.0, "source": "live timing stream"}
            e2e = live.get("hops_total", {}).get("end_to_end", {})
            for p in ("50", "99", "99.9"):
                timing[f"e2e_p{p}_us"] = round(e2e[f"p{p}"] / 1e3, 1) if f"p{p}" in e2e else None
            n = timing["commanding_cycles"]
            timing["miss_share"] = round(timing["misses"] / n, 5) if n else None
        barrier = None
        if self.start_error:
            barrier = {"ok": False, "figure": f"not run: {self.start_error}"}
        elif self.readiness is not None and (la.holds_scenario() or not self.readiness.ok):
            fig = (f"ready {self.ready_after_launch_s:.1f} s after the launch "
                   f"({self.readiness.waited_s:.1f} s after the last service was alive)" if self.readiness.ok
                   else f"not ready after {self.readiness.waited_s:.0f} s: {self.readiness.describe()}")
            if self.readiness.ok and self.scenario_error:
                fig += f"; the scenario did not start: {self.scenario_error}"
            barrier = {"ok": self.readiness.ok and not self.scenario_error, "figure": fig}
        rules = dr.evaluate(rows, timing, self.services_end, barrier=barrier, estimates=estimator,
                            recording=path is not None)
        ok, failed = dr.verdict(rules)
        return {
            "profile": la.profile.name, "robot": la.profile.robot,
            "host": {"load_avg_1_5_15": [round(x, 2) for x in os.getloadavg()], "cpus": os.cpu_count()},
            "readiness": None if self.readiness is None else {"ok": self.readiness.ok,
                                                              "waited_s": round(self.readiness.waited_s, 2),
                                                              "after_launch_s": None if self.ready_after_launch_s
                                                              is None else round(self.ready_after_launch_s, 2),
                                                              "waiting": self.readiness.waiting},
            "scenario": None if not self.scenario else {k: self.scenario[k] for k in
                                                        ("scenario", "t0", "duration_s", "held", "contacts")},
            "wall_s": round(self.wall_s, 2), "krc_window_s": self.krc_window,
            "recording": str(path) if path else None, "recording_info": info,
            "controller_K_p": None if K_p is None else K_p.tolist(),
            "settled_window_s": dr.SETTLED_WINDOW_S,
            "pushes": rows, "pushes_after_the_end": [p.index for p in cut], "timing": timing,
            "services": self.services_end,
            "rules": [r.as_dict() for r in rules], "passed": ok, "failed_rules": failed,
        }


def format_demo(summary: dict[str, Any]) -> str:
    """The user's result: table per push, the timing line, the rules and the verdict."""
    lines = ["", "==== anycontact demo: what it showed ===="]
    sc = summary.get("scenario")
    if sc:
        lines.append(f"scenario {sc['scenario']!r}: {len(sc['contacts'])} pushes, "
                     + (f"started at KRC t0 = {sc['t0']:.2f} s after every service was ready"
                        if sc["held"] else "on the emulator's own clock (not held)"))
    if summary.get("pushes_after_the_end"):
        lines.append(f"pushes {summary['pushes_after_the_end']} ended after the demo's end (--seconds): not judged")
    if summary["pushes"]:
        imp = summary.get("controller_K_p") is not None
        lines.append(f"per push (F^ and errors: mean / median over the last {summary['settled_window_s']:g} s of the "
                     "hold; pt age: median; det: detection delay after the touch; valid: F^ valid share of the "
                     "in-contact cycles after detection"
                     + ("; disp vs F/K: displacement from x_d against K_p^-1 F" if imp else "") + ")")
        lines.append(dr.format_table(summary["pushes"], imp))
    info = summary.get("recording_info") or {}
    if summary.get("recording") is None:
        lines.append("recording: none (the table needs the recorder's file)")
    elif not info.get("complete", True):
        lines.append(f"recording: CUT before its end ({info.get('truncated_reason') or 'no footer'}): the recorder "
                     f"did not close it; read {info.get('estimates', 0)} estimates (see the recorder's log)")
    elif info.get("ends_before_the_demo_s", 0.0) > 0.5:
        lines.append(f"recording: ends {info['ends_before_the_demo_s']:.1f} s before the demo's end: the recorder fell "
                     "behind and did not write its queue before it was stopped (see its log)")
    lines.append(dr.format_timing(summary["timing"]))
    lines.append(dr.format_rules([dr.Rule(r["rule"], r["text"], r["figure"], r["passed"]) for r in summary["rules"]]))
    return "\n".join(lines)


def write_summary(summary: dict[str, Any], path: Path) -> Path:
    path.write_text(json.dumps(summary, indent=1, default=_json_default))
    return path


def summary_path(recording: str | Path) -> Path:
    """``<dir>/<stem>.summary.json`` beside ``<dir>/<stem>.mcap``."""
    p = Path(recording)
    return p.with_name(p.stem + ".summary.json")


def _json_default(o: Any) -> Any:
    """numpy arrays and scalars as plain JSON values."""
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(type(o).__name__)
