"""An experiment on the full multi-process stack, every service its own OS process, over Zenoh:

    launcher (hub) -> sim_bridge (the emulator as a KRC, FRI 1.x over UDP, real-time pacing,
    the experiment's human as its scenario) -> robot service (FRI backend) -> estimator ->
    controller (law ``contact``: the experiment's request and safety box) -> robot -> UDP -> KRC
    camera (simulated Kinect) -> perception -> estimator (contact points)        [perception=True]
    recorder (every evaluation stream into one MCAP file)

The profile is ``deploy/profiles/sim.toml`` with, for this run: a unique robot name, run files in
the output directory, the experiment's human written as a scenario TOML file, monitor off (CPU).
The sim bridge holds the scenario (``scenario_start = "on_request"``) and the launcher's
readiness barrier starts it (:meth:`anycontact.launcher.supervisor.Launcher.wait_ready`): once
every service reports ready — the recorder writing, perception able to locate, estimator and
controller running — and the robot is in torque command mode. The experiment's t = 0 is the KRC
time t0 the sim bridge started it at (``scenario_t0_krc_ms`` in summary.json), however long the
services took to come up; no warm-up guess, no special start order.

Data capture does not depend on this process receiving the control streams: the **recorder**
service writes them (estimate, command: DROP QoS; ground truth: BLOCK) into
``<out>/run/recording.mcap`` and the Recording is built from that file after the launcher has
stopped every service. The recorder counts what it found missing by sequence number
(``recorder_*`` counters in summary.json); ``estimates`` vs ``estimates_expected`` says how many of
the run's control cycles are in the file.

Without perception (``perception=False``) the ``contact_relay`` service
(:mod:`anycontact.services.contact_relay.service`) relays the emulator's ground-truth contact point to
the estimator as the contact location (``ContactLocation`` on the perception topic, at the Kinect
rate) — flagged ``contact_point: ground_truth`` in summary.json.

The controller's internal signals (x_d, e, phase) are not on the fabric: they are recovered by
replaying the recorded estimate stream through a fresh :class:`ContactLaw` with the same
configuration (the law is deterministic); the replayed torques are compared with the ones the
controller published (``replay_max_tau_diff_nm_x1e6``) — a consistency check of the recording.

Deadline misses (``summary.json`` ``timing``, from the recorded CycleTiming + estimate + command
streams, :mod:`anycontact.experiments.timing`): the pipeline's end-to-end time is ~2-3 ms p50 on
this host (three Zenoh hops of ~0.4 ms, estimator and controller ~0.5 ms each in the service). A
command that misses the robot's deadline (lock-step: 0.98 T here) is replaced by the robot's
damping fallback for that cycle: a 5 ms torque gap, a real force transient through the hand's
damper (~0.6 N, ~1.2 N on F̂ one cycle later). The misses are not one hop's: every segment is
blamed in turn (the host descheduling whichever process runs), 0.1-0.5 % of the cycles on a quiet
host, up to 5 % and in bursts of 10-40 within a second while other stacks run on the 2 cores.
The checks therefore judge the law on the cycles it commanded (anycontact/experiments/checks.py:
0.1 s after each fallback left out of the static-force windows, 0.3 s after a burst of >= 3, 0.3 s
of the V-A window, the kick's samples left out of the V-B fit; at least half of each window
undisturbed, else the check fails) and report the raw figures beside them.

Status (2-core shared host, lock-step, ground-truth point, after merging main's direct command send;
``anycontact experiment <name> --backend stack``, 4 rounds of the four at load average 2.4-7.6, the
last after merging main's perception/KRC changes): 16 of 16 checks passed — V-A 0.3-0.4 / 2.2-2.4 /
3.4 %; V-B ω_n/ζ x 7.5-9.2 / 6.1-6.9 %, y 0.1-0.4 / 0.2-0.5 %, z 6.9-10.0 / 1.2-3.5 % (ω_n is 7.5 %
low on x and z on the in-process emulator too: V-B's margin is thin, z reached 9.99 % once); V-C
static 0.10-0.41 N, |v_y| 1.04 m/s, guard at 6.145 s 0.106 m inside the box; V-D static 0.13-0.45 N
(link 5, then pushed along (0.6, 0, -0.8), 0.44-0.45 N: thin; link 3 0.31-0.44 N), followed 38.5 of
40 mm, 3 releases, no trip. Deadline misses 0-35 per run (0-1.2 %), end-to-end p50 1.6-2.2 ms.
tests/test_experiments_stack.py passed 7 of 7 with this code. Before (the relay in this process,
main's robot loop): 2 of 3 per check, failures from bursts of 10-40 misses while other engineers'
stacks ran and from the relay stalling. Under such load it still fails.

Real time (``--pacing realtime``, the robot's deadline 0.55 T, ground-truth point; 3 rounds of the
four with the KRC's late-send / stall handling and the remote's newest-MSR rule, load average 2.2-6.4,
host one-liner 0.18-0.61 s): natural-inertia, modified-inertia, force-drift 3 of 3 (V-A 0.3 / 2.3 /
3.4-3.5 %; V-B ω_n x 7.5-8.8 %, z 6.9-8.5 %), force-compatible 1 of 3 (94 and 473 fallbacks in the
failing rounds; link 5 at 0.45 N of 0.5 in lock step too). Cause: V-D's link-5 push ran along J_c's
weakest direction (lever arm 0.13 m, force-loop inertia 54 kg: ~1 Hz ringing for seconds, residual
noise x 7.7 on F̂), and following the receding hand took σ_3 under the estimator's 7 cm (rank 2,
F̂ 15 -> 4.7 N at t = 11.5 s with the true force at 15 N; the law pushed and the guard tripped at
1 m/s: measured here once with only 3 fallbacks). The push is now down and towards -X (0.70 m,
8.9 kg: anycontact/experiments/geometry.py, tests/test_experiments_geometry.py), and after a burst of
>= 3 fallbacks (the robot's joint-impedance hold) the static windows leave out 0.3 s
(``checks.BURST_SETTLE_S``, measured with injected fallbacks on the emulator). Since then (the
four 6 times, force-compatible once more alone, load average 4.2-15, host 0.21-2.6 s, other
engineers' stacks and tests running): force-compatible 5 of 6 run (links 3 / 5 / 6 0.24-0.33 /
0.09-0.18 / 0.13-0.23 N, 4-15 fallbacks per run, no trip; the failure at load 7.3-15: 351
fallbacks, every pipeline hop 1.5-2x its usual time, e2e p99 2.9 ms > the 2.75 ms deadline, 8-34 %
of each window undisturbed: fails MIN_UNDISTURBED_SHARE; a 7th did not start at load 13: the sim
bridge not alive after its 30 s start timeout), force-drift 6 of 6, modified-inertia 4 of 6,
natural-inertia 3 of 6. The impedance experiments' losses: in two rounds the KRC left command mode
— the robot service received no measurement for 20-55 ms while the emulated KRC kept sending
(ground truth continuous, up to 9 MSRs unanswered, FRI quality 3 -> 0), which a real KRC also
answers with a controlled stop. Cause (measured with ``anycontact bench stalls`` beside the runs):
the kernel's fair deadline server (Linux 6.12+; 50 ms per 1 s per CPU for normal tasks, not
switched off by sched_rt_runtime_us = -1) stops every SCHED_FIFO thread of one CPU for up to 50 ms
when SCHED_FIFO work has starved that CPU's normal tasks (a lock-step stack of another engineer at
~90 % of one CPU: 25-50 ms blackouts of that CPU; the KRC on the other CPU kept sending). The sim
profiles now pin the sim bridge and the robot to one CPU, so the robot answers whenever the KRC
runs; in another, six scattered fallbacks left 23 % of V-A's
link-4 window outside IMPEDANCE_SETTLE_S (1.4 % error, fails MIN_UNDISTURBED_SHARE).

With perception (``--contact-point perception``; camera + perception SCHED_FIFO 50; measured with a
30 s warm-up, before the barrier):
natural-inertia V-A 0.3-0.4 / 2.4-2.5 / 3.6-3.7 % (passed twice), every hold cycle with a usable
point on the right link, 0.5-0.8 mm from the true point (p50), 65-75 ms old (p50). Before these settings
(SCHED_OTHER camera + perception, 12 s warm-up, 0.5 s age limit): 35-59 % off — not a wrong point (it was
0.6-2.2 mm from the truth, on the right link) but a late one (0.3-0.8 s old, stale in 10-20 % of
the cycles, each stale spell a release and re-capture of x_d), and a first push never localised.
"""

from __future__ import annotations

import copy
import time
import uuid
from collections.abc import Callable
from datetime import datetime, timezone
from pathlib import Path

import msgspec
import numpy as np

from anycontact.common import messages as m
from anycontact.common.config import convert_config, to_builtins
from anycontact.common.control.law import ControlInput, make_law
from anycontact.common.control.stage import ControlStage
from anycontact.common.pipeline import input_from_estimate_message
from anycontact.common.profile import ServiceSpec, load_profile
from anycontact.common.robot_params import RobotParams, load_robot_params
from anycontact.experiments.definitions import Experiment
from anycontact.experiments.inprocess import Recording
from anycontact.experiments.timing import timing_report
from anycontact.services.controller.config import ControllerServiceConfig
from anycontact.services.robot.config import RobotConfig

#: [s] how long the readiness barrier may wait (imports, EGL and kernel loading on a loaded host)
READY_TIMEOUT_S = 240.0
#: the emulated KRC's pacing: "lockstep" (the next measurement leaves when the answer is in: the
#: KRC's communication quality does not depend on host load — on this 2-core host in real time
#: ~4 % of the answers missed the KRC's window under load and the KRC fell back to monitor mode
#: in the middle of a contact) or "realtime"
PACINGS = ("lockstep", "realtime")
LOCKSTEP_DEADLINE_FRACTION = 0.98  # robot service's command deadline in lock-step runs [periods], see _profile
LOCKSTEP_LATENCY_S = 2e-4  # [s] anycontact.hal.sim.krc_udp.KrcLinkConfig.lockstep_latency_s (its default)
REALTIME_LATENCY_S = 1.5e-3  # [s] measured answer latency p50 on this host (1-2 ms)
RECORDER_RT_PRIORITY = 40  # SCHED_FIFO of the recorder, see _profile
PERCEPTION_RT_PRIORITY = 50  # SCHED_FIFO of camera + perception in perception runs, see _profile
CAMERA_RATE_HZ = 15.0  # [Hz] simulated Kinect rate for these runs (the paper's is 30)
#: ground truth every n-th KRC period (the evaluation holds the latest sample for the periods between)
GROUND_TRUTH_EVERY = 2
#: the ground-truth relay sends every n-th ground-truth sample: 3 x 2 periods = 30 ms, the paper's
#: Kinect rate (33 Hz). At 100 Hz the estimator handled 3x the location messages for nothing, in
#: the same process and thread pool that must answer the robot state within the deadline
RELAY_EVERY = 3
RELAY_RT_PRIORITY = 60  # SCHED_FIFO of the relay service: below the control chain (70-85)
#: [s] the estimator's contact-point age limit for these runs, see _profile. (When the relay was a
#: callback in the experiment's SCHED_OTHER process it once sent nothing for 0.85 s: the point went
#: stale mid-hold and the force law released; with 1.2 s instead, a stall at the hand's release
#: kept the old point alive and the force law pushed 15 N into free space until the guard tripped.
#: The relay is now its own SCHED_FIFO service and the limit stays tight.)
MAX_POINT_AGE_S = 0.5
PERCEPTION_MAX_POINT_AGE_S = 1.2  # [s] the same with camera + perception in the loop, see _profile


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace('"', '\\"') + '"'
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def write_scenario(exp: Experiment, path: Path, shift_s: float = 0.0) -> Path:
    lines = [f"name = {_toml_value('experiment_' + exp.name)}", f"description = {_toml_value(exp.title)}", ""]
    for c in exp.contacts:
        lines.append("[[contact]]")
        for k, v in c.items():
            lines.append(f"{k} = {_toml_value(float(v) + shift_s if k == 't_start' else v)}")
        lines.append("")
    path.write_text("\n".join(lines))
    return path


RECORDED_STREAMS = ["estimate", "command", "ground_truth", "timing"]


#: the simulated profile of each robot (its robot_params, its protocol: FRI 1.x or Sunrise FRI)
SIM_PROFILES = ("sim", "sim-iiwa")


def sim_profile_for(robot: str) -> str:
    """The shipped simulated profile whose ``robot_params`` is ``robot`` (ValueError if none)."""
    for name in SIM_PROFILES:
        if load_profile(name).robot_params == robot:
            return name
    raise ValueError(f"no simulated profile for robot {robot!r} (profiles {SIM_PROFILES})")


def keep_earlier_run(run_dir: Path) -> Path:
    """``run_dir`` ready for a new run: an earlier run's directory there (an experiment re-run into
    the same ``--out``) is renamed ``run-<its UTC time>`` beside it, never overwritten (the recorder
    refuses an existing file)."""
    if (run_dir / "recording.mcap").exists():
        stamp = datetime.fromtimestamp((run_dir / "recording.mcap").stat().st_mtime, timezone.utc)
        kept = run_dir.with_name(f"{run_dir.name}-{stamp:%Y%m%dT%H%M%SZ}")
        n = 2
        while kept.exists():
            kept, n = run_dir.with_name(f"{run_dir.name}-{stamp:%Y%m%dT%H%M%SZ}-{n}"), n + 1
        run_dir.rename(kept)
    return run_dir


def _profile(exp: Experiment, out: Path, scenario: Path, controller_cfg: dict, safety: dict, perception: bool,
             pacing: str, params: RobotParams | None = None):
    prof = copy.deepcopy(load_profile(sim_profile_for(params.name if params is not None else "lwr4")))
    prof.robot = f"exp-{exp.name}-{uuid.uuid4().hex[:6]}"
    prof.run_dir = keep_earlier_run((out / "run").resolve())
    off = ["monitor"] + ([] if perception else ["camera", "perception"])
    for name in off:
        if name in prof.services:
            prof.services[name].enabled = False
    sb = prof.services["sim_bridge"].config
    sb["scenario"] = str(scenario.resolve())
    sb["scenario_start"] = "on_request"  # the readiness barrier starts it (t = 0 of the experiment)
    sb["pacing"] = pacing
    sb["ground_truth_every"] = GROUND_TRUTH_EVERY
    if pacing == "lockstep":
        # the lock-step KRC waits for every answer (no answer window), so the robot service may wait
        # for the controller up to nearly the period: at the profile's 0.55 T, 12 % of the cycles
        # were fallbacks (controller late) at load average 7.6 here, each a force transient; at
        # 0.9 T most of the remaining misses had the command in at 4.5-5.1 ms (the pipeline's
        # end-to-end p50 is ~3 ms on this host: three Zenoh hops of ~0.4 ms, estimator and
        # controller ~0.5 ms each). 0.98 T leaves the robot 0.1 ms to send a fallback; the
        # robot's next measurement waits for the answer in lock-step, so nothing overlaps
        prof.services["robot"].config["deadline_s"] = LOCKSTEP_DEADLINE_FRACTION * prof.period_s
        # and no shared CPU for the KRC and the robot: the profile pins them together against one-CPU
        # blackouts in real time, but lock-step runs the chain flat out, and pinned so it took > 150 s
        # for force-drift's 9 s instead of 27 s (measured on this host, idle)
        for name in ("sim_bridge", "robot"):
            prof.services[name].cpus = None
    q0_deg = exp.start_deg(params if params is not None else load_robot_params(prof.robot_params))
    sb["emulator"] = {**dict(sb.get("emulator", {})), "q0": np.radians(q0_deg).tolist()}
    if perception and "camera" in prof.services:  # CPU: the 2-core host cannot render 30 Hz next to the loop
        prof.services["camera"].config["rate_hz"] = CAMERA_RATE_HZ
    if perception:
        # lock-step runs the control chain flat out (~1.5x real time, one core busy); SCHED_OTHER
        # rendering and localisation then shared the other core with everything else on the host:
        # 44 locations in a 46 s run at load 5-9 (15 Hz asked), point ages 0.3-0.8 s, one push never
        # localised. SCHED_FIFO below the control chain (70-85) gives them that core first
        for name in ("camera", "perception"):
            if name in prof.services:
                prof.services[name].rt_priority = PERCEPTION_RT_PRIORITY

    if not perception:
        # the perception stand-in, its own process (anycontact.services.contact_relay.service)
        prof.services["contact_relay"] = ServiceSpec(
            name="contact_relay", module="anycontact.services.contact_relay", after=["recorder"],
            rt_priority=RELAY_RT_PRIORITY, config={"every": RELAY_EVERY})
    # start order: the profile's own. The KRC's clock runs from the sim bridge's start, but the
    # experiment's scenario waits for the readiness barrier (before it, the recorder, started last,
    # missed up to 25 s of lock-step KRC time and the first pushes came before perception's first frame)
    # a contact point is given in its link's frame: while the hand does not slide it stays valid as
    # the arm moves. Capture-to-use age of the simulated Kinect + perception measured on this host:
    # 0.12-0.36 s (15 Hz, rendering on a loaded 2-core box) > the estimator's default 0.15 s, which
    # marked ~75 % of the contact cycles stale (the controller then releases); the ground-truth relay
    # (this process) had single gaps of 0.15 s wall time, each a release + re-capture of x_d mid-hold.
    # An ended contact is announced at once (an empty location), so the limit only bridges gaps.
    # With perception in the loop the age was larger still: p50 0.27-0.37 s, max 0.76 s (natural-
    # inertia, 15 Hz, load 5-9): at 0.5 s 10-20 % of each hold's cycles were stale, each stale spell a
    # release and a re-capture of x_d (22 in one run) — V-A then measured the displacement from a
    # reference captured mid-push (35-59 % off) although the point itself was right (p50 0.6-2.2 mm
    # from the true one, on the right link). A contact that ends is still announced at once (the
    # camera sees no hand: an empty location), so the longer limit only bridges the latency.
    prof.services["estimator"].config["max_point_age_s"] = PERCEPTION_MAX_POINT_AGE_S if perception else MAX_POINT_AGE_S
    rec = prof.services["recorder"]
    rec.enabled = True
    # the data of the run: at load 9.5 the SCHED_OTHER recorder lost 242 of 3200 estimates (DROP
    # QoS), a whole V-A window among them. SCHED_FIFO below everything of the loop and perception
    rec.rt_priority = RECORDER_RT_PRIORITY
    rec.config.clear()
    # and the contact locations (perception's or the relay's: where and how late the points came)
    streams = [*RECORDED_STREAMS, "contacts"]
    rec.config.update({"path": str(prof.run_dir / "recording.mcap"), "streams": streams,
                       "scene_hz": 0.0})
    c = prof.services["controller"].config
    c.clear()
    # the deployed loop's velocity cut-off, for the feedback-delay compensation of a chosen M_d
    qd_fc = float(prof.services["robot"].config.get("qd_cutoff_hz", RobotConfig().qd_cutoff_hz))
    # answer latency: lock-step gives every answer the link's fixed latency; real time ≈ 1.5 ms here
    lat = LOCKSTEP_LATENCY_S if pacing == "lockstep" else REALTIME_LATENCY_S
    c.update({"input": "estimate", "law": "contact", "safety": safety,
              "laws": {"contact": {**controller_cfg, "qd_cutoff_hz": qd_fc, "answer_latency_s": lat}}})
    return prof


def run_stack(params: RobotParams, exp: Experiment, out: Path,
              on_cycle: Callable[[int, int], None] | None = None, perception: bool = False,
              pacing: str = "lockstep") -> Recording:
    from anycontact.common.recording.mcap_log import LogContents, read_log
    from anycontact.launcher.supervisor import Launcher

    out.mkdir(parents=True, exist_ok=True)
    scenario = write_scenario(exp, out / "scenario.toml")
    prof = _profile(exp, out, scenario, dict(exp.request), to_builtins(exp.safety), perception, pacing, params)
    mcap = prof.run_dir / "recording.mcap"
    dec_g = m.Decoder(m.GroundTruth)
    last_time = [0.0]
    n_gt = [0]

    def on_gt(sample) -> None:  # the clock for the progress bar and the end of the run only
        n_gt[0] += 1
        if n_gt[0] % 40 == 0:
            g = dec_g.decode(sample.payload.to_bytes())
            if g is not None:
                last_time[0] = g.time

    launcher = Launcher(prof, quiet=True)
    n = round(exp.duration_s / prof.period_s)
    try:
        if not launcher.start():
            raise RuntimeError(f"the stack did not start: {launcher.summary()}")
        zs = launcher.zs
        assert zs is not None
        subs = [zs.subscriber(launcher.topics.ground_truth, on_gt)]
        ready = launcher.wait_ready(READY_TIMEOUT_S)
        if not ready.ok:
            raise RuntimeError(f"the stack was not ready after {ready.waited_s:.0f} s: {ready.describe()}")
        reply = launcher.start_scenario()
        if not reply.get("ok"):
            raise RuntimeError(f"the experiment's scenario did not start: {reply.get('error')}")
        t0 = float(reply["t0"])  # KRC time [s] of the experiment's t = 0
        t_end = t0 + exp.duration_s + 0.3
        deadline = time.monotonic() + 2.0 * (exp.duration_s + 0.3) + 60.0
        while time.monotonic() < deadline:
            launcher.supervise_once()
            tk = last_time[0]
            if on_cycle is not None and tk > t0:
                on_cycle(min(n - 1, round((tk - t0) / prof.period_s)), n)
            if tk >= t_end:
                break
            time.sleep(0.1)
        else:
            raise RuntimeError("the stack did not reach the end of the experiment in time")
        for sub in subs:
            sub.undeclare()
        summary = launcher.summary()
    finally:
        launcher.shutdown()  # SIGTERM: the recorder closes its file (footer, report)
    contents = LogContents()
    topics = launcher.topics
    want = {topics.estimate: m.ContactEstimate, topics.command("controller"): m.TorqueCommand,
            topics.ground_truth: m.GroundTruth, topics.timing: m.CycleTiming, topics.contacts: m.ContactLocation}
    decs = {k: msgspec.json.Decoder(t) for k, t in want.items()}
    got: dict[str, list] = {k: [] for k in want}
    for r in read_log(mcap, contents):
        if r.topic in decs:
            got[r.topic].append(decs[r.topic].decode(r.data))
    cmd_msgs = {c.seq: c for c in got[topics.command("controller")]}
    # the replay gets the controller's configuration exactly as the profile gave it to the service
    live_cfg = prof.services["controller"].config
    timing = {t.seq: t for t in got[topics.timing]}
    rec = _recording(params, exp, live_cfg, got[topics.estimate], cmd_msgs, got[topics.ground_truth], timing, n,
                     t0, prof.period_s)
    in_run = {e.seq for e in got[topics.estimate] if e.state.krc_time >= t0 - 1e-9}
    rec.reports["timing"] = timing_report({s: t for s, t in timing.items() if s in in_run},
                                          {e.seq: e for e in got[topics.estimate]}, cmd_msgs)
    rec.reports["timing_before_start"] = timing_report({s: t for s, t in timing.items() if s not in in_run},
                                                 {e.seq: e for e in got[topics.estimate]}, cmd_msgs, max_listed=0)
    rec.counters["services_restarted"] = sum(int(v["restarts"]) for v in summary.values())
    rec.counters["recording_complete"] = int(contents.complete)
    report = contents.metadata.get("recorder_report", {})
    for k, v in report.items():
        if isinstance(v, str) and v.lstrip("-").isdigit():
            rec.counters[f"recorder_{k}"] = int(v)
    rec.counters["contact_point_from_perception"] = int(perception)
    if perception:
        rec.counters["perception_locations"] = len(got[topics.contacts])
    rec.reports["contact_points"] = contact_point_report(exp, got[topics.estimate], got[topics.ground_truth], t0)
    rec.counters["scenario_t0_krc_ms"] = round(1000 * t0)
    rec.counters["ready_after_ms"] = round(1000 * ready.waited_s)
    rec.counters["first_estimate_ms"] = round(1000 * rec.t[0]) if len(rec.t) else -1
    if not perception:
        rec.counters["ground_truth_locations_sent"] = len(got[topics.contacts])  # as recorded
    return rec


def contact_point_report(exp: Experiment, ests, gts, t0: float = 0.0) -> list[dict]:
    """Per human contact (its hold): how the estimator's contact point compared with the truth.

    ``usable_share``: cycles with a point the controller acts on (detected, a link, not stale);
    ``right_link_share``: of those, on the link the hand touches; ``error_mm``: |p_est − p_true|
    p50/max over them; ``age_s``: the point's capture-to-use age p50/max (perception latency)."""
    from anycontact.experiments.definitions import contact_windows

    gts = sorted(gts, key=lambda g: g.time)
    gt_t = np.array([g.time for g in gts])
    out = []
    for c, (_, t_ramp, t_hold, _) in zip(exp.contacts, contact_windows(exp), strict=True):
        sel = [e for e in ests if t_ramp <= e.state.krc_time - t0 <= t_hold]
        usable = [e for e in sel if e.detected and e.link >= 1 and not e.point_stale]
        errs, right = [], 0
        for e in usable:
            j = int(np.searchsorted(gt_t, e.state.krc_time + 1e-4)) - 1
            if j < 0 or not gts[j].contacts:
                continue
            g = gts[j].contacts[0]
            right += int(e.link == g.link)
            errs.append(float(np.linalg.norm(np.subtract(e.point_world, g.point_world))))
        ages = [e.point_age for e in usable]
        item = {"link": int(c["link"]), "window_s": [round(t_ramp, 3), round(t_hold, 3)], "cycles": len(sel),
                "usable_share": round(len(usable) / max(len(sel), 1), 3),
                "right_link_share": round(right / max(len(usable), 1), 3)}
        if errs:
            item["error_mm"] = [round(1e3 * float(np.median(errs)), 2), round(1e3 * max(errs), 2)]
            item["age_s"] = [round(float(np.median(ages)), 3), round(max(ages), 3)]
        out.append(item)
    return out


def _recording(params, exp, controller_table, ests, cmds, gts, timing, n, t0: float, period: float) -> Recording:
    """The run as a :class:`Recording`: the recorded estimates replayed through a fresh control stage
    built from the controller service's own configuration table (the same law and safety layer), so
    the recording has the controller's internals and the replayed torque can be checked against the
    commands it sent (``replay_max_tau_diff_nm_x1e6``)."""
    ests = sorted((e for e in ests if e.state.krc_time >= t0 - 1e-9), key=lambda e: e.seq)[:n]
    gts = sorted(gts, key=lambda g: g.time)
    gt_times = np.array([g.time for g in gts])
    rec = Recording.allocate(len(ests), params.n)
    cfg = convert_config(ControllerServiceConfig, controller_table, "[services.controller.config]")
    law = make_law(cfg.law, cfg.law_table(), params, period)
    stage = ControlStage(params, law, period, cfg.safety, model_rotor_inertia=cfg.model_rotor_inertia)
    inp = ControlInput(n=params.n)
    law_cfg_mode = law.ctrl.config.mode
    # warm the replayed law on the states before t = 0 is not possible (not recorded): start it in
    # torque mode at t = 0, as the live controller (hold before any contact either way)
    diffs = []
    missing = 0
    no_timing = 0
    for k, e in enumerate(ests):
        st = e.state
        input_from_estimate_message(e, inp)
        tau = stage.step(inp)
        c = cmds.get(e.seq)
        if c is not None:
            diffs.append(float(np.abs(np.asarray(c.tau) - tau).max()))
            rec.tau[k] = c.tau
        else:
            missing += 1
            rec.tau[k] = np.nan
        rec.t[k] = st.krc_time - t0
        rec.q[k] = st.q
        rec.qd[k] = st.qd
        rec.residual[k] = e.r
        rec.F_hat[k] = e.F_hat if e.detected else 0.0
        j = int(np.searchsorted(gt_times, st.krc_time + 1e-4)) - 1  # latest sample at or before this cycle
        g = gts[j] if j >= 0 and st.krc_time - gt_times[j] < 0.0125 else None
        if g is not None and g.contacts:
            rec.F_true[k] = g.contacts[0].force_world
            rec.x_true[k] = g.contacts[0].point_world
            rec.true_link[k] = g.contacts[0].link
        rec.record_controller(k, law.ctrl, law_cfg_mode, inp.detected, stage.safety.tripped)
        tm = timing.get(e.seq)
        rec.fallback[k] = tm is not None and tm.commanding and not tm.deadline_met
        rec.command_lost[k] = not st.in_torque_mode
        if tm is None:
            no_timing += 1
    rec.trip_reason = stage.safety.reason
    rec.counters = {**law.ctrl.counters, **{f"safety_{a}": b for a, b in stage.safety.counters.items()},
                    "estimates": len(ests), "estimates_expected": n, "commands_missing": missing,
                    "timing_missing": no_timing, "fallback_cycles": int(rec.fallback.sum()),
                    # KRC controlled stops during the run (torque command mode lost), and their cycles
                    "krc_command_losses": int(np.count_nonzero(np.diff(rec.command_lost.astype(np.int8)) == 1)
                                              + int(rec.command_lost[:1].sum())),
                    "krc_command_lost_cycles": int(rec.command_lost.sum()),
                    "ground_truth": len(gts),
                    "replay_max_tau_diff_nm_x1e6": int(1e6 * max(diffs)) if diffs else -1}
    return rec

