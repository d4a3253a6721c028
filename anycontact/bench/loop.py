"""``anycontact bench loop``: the control loop's per-hop and end-to-end latency and deadline misses.

Configurations, each at every ``--periods`` value (default 5 ms and 1 ms):

- ``bare``: the host's floor, measured in the same run: three processes relaying a 400-byte
  payload over the same Zenoh settings (peers of one hub, the control QoS, the profile's
  priorities) with no computation (:mod:`._relay`); its round trip is three hops. Every other
  configuration's end-to-end p50 is reported against it (``x bare``), so figures from different
  hosts compare;
- ``monolithic``: the baseline. The *same* service objects (RobotService, EstimatorService,
  ControllerService, with their encode/decode, validation and algorithms) in one process,
  publishers replaced by direct calls into the next stage's decoder: no Zenoh, no processes.
- ``chain``: the control chain alone through the launcher: robot, estimator, controller, each its
  own process over Zenoh (profile ``sim`` by default: the emulator as a KRC over UDP FRI; ``sim-inproc``:
  as in the baseline, so the difference is the middleware and the process boundaries).
- ``composed``: the same chain as one process (``anycontact up --composed``: robot, estimator and
  controller as services of one process sharing its Zenoh session, in-process delivery);
- ``full``: the whole profile (camera rendering, perception, recorder, monitor) loading the cores
  as in use; ``full-composed``: the same with the chain composed.
- ``monolithic-light`` / ``chain-light``: the same with the controller on the robot state running
  the joint damping law and no estimator: robot -> controller -> robot, mostly middleware.

For each it reports, over the commanding cycles measured after the robot is in torque mode:
cycles, deadline misses (and rate), fallbacks by reason, KRC command-mode losses, and exact p50 /
p99 / p99.9 / max per hop and end to end (measurement received -> command handed to the backend);
for the misses, how long after the deadline their fallback reached the backend
(``fallback_after_deadline_us``: the robot loop's wake-up, the fallback and the send).
The ratio chain/monolithic of the end-to-end p50 is the middleware's cost. Launched configurations
also report each service's share of one core over the measured seconds (``cpu_percent``, from the
processes' CPU time in /proc) and, per chain service, its hot callback (estimator, controller,
robot_command: tag check, decode, step, encode, put) and the robot's publish path in wall and
thread-CPU time (``spans_us``: p50/p99 from the services' status histograms, differenced over the
measured window, :class:`~anycontact.common.timing.SpanClock`; CPU is a 1-in-4 sample). The stamp
hops (``compute``) are narrower: the estimator's is the step alone. Wall ≈ CPU means the span ran
slowly rather than being preempted. In the composed configurations with ``[zenoh] control_callbacks
= "direct"`` the estimator's span contains the controller's and the command's (they run inside its
put). Every run carries ``host_probe``: a fixed workload timed once a second through that run
(:class:`~anycontact.bench._host.HostSpeedTrace`), because this VM's speed moves by up to 2x over
seconds and a run's tails follow it. JSON goes to
``--out`` (default ``.bench/loop.json``). ``--seconds`` per configuration (default 20; the targets
are stated for ``--full``: 60 s, i.e. 12 000 cycles at 5 ms).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from anycontact.bench import bench_parser, write_report
from anycontact.common import messages as m
from anycontact.common import rt
from anycontact.common.paths import child_cwd
from anycontact.common.profile import Profile, load_profile
from anycontact.common.timing import HOPS, exact_stats_us, span_stats
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, ZenohSettings, peer_settings

CHAIN = ("robot", "estimator", "controller")


# --------------------------------------------------------------------------- shared analysis

def analyse(items: list[m.CycleTiming], period_s: float) -> dict[str, Any]:
    """Figures over the commanding cycles of one run."""
    commanding = [t for t in items if t.commanding]
    drops = sum(1 for a, b in itertools.pairwise(items) if a.commanding and not b.commanding)
    misses = [t for t in commanding if not t.deadline_met]
    reasons: dict[str, int] = {}
    for t in misses:
        reasons[t.fallback_reason] = reasons.get(t.fallback_reason, 0) + 1
    hops: dict[str, list[int]] = {name: [] for name, _, _ in HOPS}
    for t in commanding:
        if not t.deadline_met:
            continue
        s = t.stamps
        for name, a, b in HOPS:
            ta, tb = getattr(s, a), getattr(s, b)
            if ta and tb and tb >= ta:
                if name == "state->controller" and s.est_pub:
                    continue
                hops[name].append(tb - ta)
    # end to end over every commanding cycle (fallback cycles too: their latency is the deadline)
    hops["end_to_end"] = [t.latency for t in commanding]
    # a miss's fallback: how long after the deadline it reached the backend
    late = [t.latency - t.deadline for t in misses if t.stamps.cmd_sent and t.deadline]
    return {
        "period_s": period_s,
        "cycles": len(items),
        "commanding_cycles": len(commanding),
        "deadline_misses": len(misses),
        "miss_rate": len(misses) / len(commanding) if commanding else None,
        "miss_reasons": reasons,
        "command_mode_losses": drops,
        "hops_us": {k: exact_stats_us(v) for k, v in hops.items() if v},
        "fallback_after_deadline_us": exact_stats_us(late) if late else None,
    }


# --------------------------------------------------------------------------- monolithic baseline

class _DirectPub:
    """Stands in for a Zenoh publisher: hands the encoded bytes to the next stage at once."""

    def __init__(self, deliver) -> None:
        self.deliver = deliver

    def put(self, payload: bytes) -> None:
        self.deliver(payload)


def run_monolithic(profile_name: str, period_s: float, seconds: float, light: bool = False) -> dict[str, Any]:
    from anycontact.hal.backends import make_backend
    from anycontact.services.controller.service import ControllerService
    from anycontact.services.estimator.service import EstimatorService
    from anycontact.services.robot.mode_control import in_torque_mode
    from anycontact.services.robot.service import RobotService
    from anycontact.services.runtime import ServiceContext

    prof = _profile_for(profile_name, period_s, robot="mono", light=light)
    if prof.services["robot"].config.get("backend", {}).get("kind") != "sim":
        prof = _profile_for("sim-inproc", period_s, robot="mono", light=light)
    ctx = {n: ServiceContext(prof, prof.services[n]) for n in CHAIN}
    robot = RobotService(ctx["robot"])
    est = EstimatorService(ctx["estimator"])
    ctrl = ControllerService(ctx["controller"])
    dec_state, dec_est, dec_cmd = m.Decoder(m.RobotState), m.Decoder(m.ContactEstimate), m.Decoder(m.TorqueCommand)
    dec_timing = m.Decoder(m.CycleTiming)
    items: list[m.CycleTiming] = []
    recording = threading.Event()

    def to_estimator(b: bytes) -> None:
        st = dec_state.decode(b)
        if st is not None:
            if light:
                ctrl.on_state(st)
            else:
                est.on_state(st)

    def to_controller(b: bytes) -> None:
        e = dec_est.decode(b)
        if e is not None:
            ctrl.on_estimate(e)

    def to_robot(b: bytes) -> None:
        c = dec_cmd.decode(b)
        if c is not None:
            robot.slot.offer(c)

    def to_timing(b: bytes) -> None:
        t = dec_timing.decode(b)
        if t is not None and recording.is_set():
            items.append(t)

    robot.pub_state, robot.pub_timing, robot.pub_gt = _DirectPub(to_estimator), _DirectPub(to_timing), None
    est.pub = _DirectPub(to_controller)
    ctrl.pub = _DirectPub(to_robot)
    robot.producer_alive = True
    robot.backend = make_backend(robot.cfg.backend, period_s, prof.robot_params)
    robot.backend.open()
    spec = prof.services["robot"]
    for line in (rt.set_fifo(spec.rt_priority), rt.request_cpu_latency(spec.cpu_latency_request_us), rt.quiet_gc()):
        print(f"  {line}", flush=True)
    try:
        t_cmd = None
        end_setup = time.monotonic() + 30
        while time.monotonic() < end_setup:
            meas = robot.backend.receive(0.1)
            if meas is not None:
                robot.cycle(meas)
                if in_torque_mode(meas):
                    t_cmd = time.monotonic()
                    break
        if t_cmd is None:
            raise RuntimeError("monolithic: the emulated KRC never entered command mode")
        for _ in range(round(1.0 / period_s)):  # settle 1 s
            meas = robot.backend.receive(0.1)
            if meas is not None:
                robot.cycle(meas)
        recording.set()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            meas = robot.backend.receive(0.1)
            if meas is not None:
                robot.cycle(meas)
    finally:
        robot.backend.close()
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return analyse(items, period_s)


# --------------------------------------------------------------------------- through the launcher

#: ``--set service.key=value`` overrides applied to every run's profile (A/B comparisons)
OVERRIDES: list[tuple[str, str, Any]] = []


def parse_override(text: str) -> tuple[str, str, Any]:
    """``robot.send_in_callback=false`` -> ("robot", "send_in_callback", False); the value is JSON
    (a bare word that is not JSON is taken as a string)."""
    key, sep, raw = text.partition("=")
    service, dot, name = key.partition(".")
    if not sep or not dot or not service or not name:
        raise argparse.ArgumentTypeError(f"--set wants service.key=value, not {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return service, name, value


def apply_zenoh_overrides(prof: Profile) -> Profile:
    """``--set zenoh.key=value``: the profile's [zenoh] settings changed (validated as in a file)."""
    changes = {key: value for service, key, value in OVERRIDES if service == "zenoh"}
    if changes:
        prof.zenoh = ZenohSettings.from_dict({**prof.zenoh.to_dict(), **changes})
    return prof


def _profile_for(name: str, period_s: float, robot: str, light: bool = False):
    """The profile with the period changed; time constants scale with it (deadline 0.6 T).
    ``light``: the controller reads the robot state and runs the joint damping law (no estimator):
    the chain is then robot -> controller -> robot, mostly middleware."""
    prof = load_profile(name)
    if light and "controller" in prof.services:
        prof.services["controller"].config.update({"input": "state", "law": "joint_damping"})
        prof.services["controller"].after = ["robot"]
        # nobody pushes: a damping-only arm pushed by the virtual human drifts into a joint limit
        prof.services["robot"].config.get("backend", {}).pop("scenario", None)
        if "sim_bridge" in prof.services:
            prof.services["sim_bridge"].config.pop("scenario", None)
    prof.robot = robot
    prof.period_s = period_s
    rc = prof.services["robot"].config
    rc["deadline_s"] = 0.6 * period_s
    be = rc.get("backend", {})
    if be.get("kind") == "sim":
        be["period_s"] = period_s
        if period_s < 0.002:
            # The emulated KRL program starts command mode only after quality PERFECT (mean latency
            # <= 0.3 T, jitter <= 0.05 T) held 0.5 s: 300 / 50 us at 1 ms, which a Python remote on
            # this loaded VM never holds. The bench relaxes that start gate (not the fall-back rules)
            # so the 1 ms loop can be measured at all; the JSON says so.
            be["quality"] = {"perfect": [0.01, 0.6, 0.2]}
    if "sim_bridge" in prof.services:
        prof.services["sim_bridge"].config.setdefault("emulator", {})["period_s"] = period_s
    apply_zenoh_overrides(prof)
    for service, key, value in OVERRIDES:
        if service == "zenoh":
            continue
        if service not in prof.services:
            raise ValueError(f"--set {service}.{key}: profile {name!r} has no service {service!r}")
        prof.services[service].config[key] = value
    return prof


def run_bare(profile_name: str, period_s: float, seconds: float, tmp: Path) -> dict[str, Any]:
    """Three relay processes (robot's, estimator's and controller's place) through a hub (see
    :mod:`._relay`): the round trip of three Zenoh hops with no computation."""
    from anycontact.common.zenoh_session import router_settings
    from anycontact.launcher.supervisor import resolve_router

    prof = load_profile(profile_name)
    prio = {n: (prof.services[n].rt_priority if n in prof.services else None) for n in CHAIN}
    topics = Topics(f"bare-{uuid.uuid4().hex[:8]}")
    keys = [topics.state, topics.estimate, topics.command()]
    endpoint = resolve_router("tcp/127.0.0.1:0")
    base = [sys.executable, "-m", "anycontact.bench._relay", "--router", endpoint]
    env = dict(os.environ)
    procs: list[subprocess.Popen] = []
    with ZenohSession(router_settings(endpoint), handle_signals=False):
        try:
            for name, k_in, k_out in (("estimator", keys[0], keys[1]), ("controller", keys[1], keys[2])):
                p = subprocess.Popen([*base, "--role", "relay", "--key-in", k_in, "--key-out", k_out,
                                      "--rt-priority", str(prio[name] or 0)], env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, start_new_session=True)
                procs.append(p)
                if p.stdout is None or p.stdout.readline().strip() != "ready":
                    raise RuntimeError(f"bare: relay {name} did not start")
            src = subprocess.run([*base, "--role", "source", "--key-out", keys[0], "--key-in", keys[2],
                                  "--rt-priority", str(prio["robot"] or 0), "--period", str(period_s),
                                  "--seconds", str(seconds)], env=env, capture_output=True, text=True,
                                 timeout=seconds + 60)
            rtt = json.loads(src.stdout.strip().splitlines()[-1])["rtt_ns"]
        finally:
            for p in procs:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(10)
    sent = round(seconds / period_s)
    return {"period_s": period_s, "cycles": sent, "commanding_cycles": len(rtt), "deadline_misses": 0,
            "miss_rate": 0.0, "miss_reasons": {}, "command_mode_losses": 0, "lost": sent - len(rtt),
            "hops_us": {"end_to_end": exact_stats_us(rtt)}}


def run_launched(profile_name: str, period_s: float, seconds: float, only: list[str] | None, tmp: Path,
                 light: bool = False, composed: bool = False) -> dict:
    robot = f"bench-{uuid.uuid4().hex[:8]}"
    prof = _profile_for(profile_name, period_s, robot, light=light)
    run_dir = tmp / robot
    prof.run_dir = run_dir
    src = run_dir.parent / f"{robot}.json"
    prof.save_json(src)
    log = open(tmp / f"{robot}.launcher.log", "wb")  # noqa: SIM115
    cmd = [sys.executable, "-m", "anycontact", "up", str(src), "--quiet"]
    if only:
        cmd += ["--only", ",".join(only)]
    if composed:
        cmd += ["--composed"]
    env = dict(os.environ)
    env.setdefault("MUJOCO_GL", "egl")
    proc = subprocess.Popen(cmd, cwd=child_cwd(), env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    zs = None
    items: list[m.CycleTiming] = []
    dec = m.Decoder(m.CycleTiming)
    recording = threading.Event()

    def on_timing(sample: Any) -> None:
        t = dec.decode_sample(sample)
        if t is not None and recording.is_set():
            items.append(t)

    status: dict[str, dict[str, int]] = {}  # service -> its latest status counters
    dec_status = m.Decoder(m.ServiceStatus)

    def on_status(sample: Any) -> None:
        st = dec_status.decode_sample(sample)
        if st is not None:
            status[st.name] = dict(st.counters)

    try:
        resolved = run_dir / "profile.json"
        end = time.monotonic() + 60
        while not resolved.exists():
            if proc.poll() is not None or time.monotonic() > end:
                raise RuntimeError(f"launcher did not start: {(tmp / f'{robot}.launcher.log').read_text()[-2000:]}")
            time.sleep(0.1)
        router = json.loads(resolved.read_text())["zenoh"]["router"]
        zs = ZenohSession(peer_settings(router), handle_signals=False)
        zs.open()
        zs.subscriber(Topics(robot).timing, on_timing)
        zs.subscriber(Topics(robot).all_status, on_status)
        last: list[m.CycleTiming] = []
        zs.subscriber(Topics(robot).timing, lambda s: last.append(dec.decode_sample(s)) if len(last) < 10**6 else None)
        end = time.monotonic() + 120
        while time.monotonic() < end:
            tail = [t for t in last[-50:] if t is not None]
            if len(tail) == 50 and all(t.commanding for t in tail):
                break
            if proc.poll() is not None:
                raise RuntimeError("launcher exited")
            time.sleep(0.2)
        else:
            raise RuntimeError("robot never reached torque command mode")
        last.clear()
        time.sleep(1.0)
        ticks0, t0 = cpu_ticks(proc.pid), time.monotonic()
        status0 = {k: dict(v) for k, v in status.items()}
        recording.set()
        time.sleep(seconds)
        recording.clear()
        cpu = cpu_percent(ticks0, cpu_ticks(proc.pid), time.monotonic() - t0)
        spans: dict[str, Any] = {}
        for name, after in sorted(status.items()):
            spans.update(span_stats(status0.get(name, {}), after))
        return {**analyse(list(items), period_s), "cpu_percent": cpu, "spans_us": spans}
    finally:
        if zs is not None:
            zs.close()
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(5)
        log.close()


# --------------------------------------------------------------------------- CPU per service

def _descendants(root: int) -> list[int]:
    """Every live process below ``root`` (from /proc: pid -> ppid)."""
    parent: dict[int, int] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            with contextlib.suppress(OSError, IndexError, ValueError):
                parent[int(d)] = int(Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[1])
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def cpu_ticks(root: int) -> dict[str, int]:
    """CPU time (user + system, clock ticks) of the launcher ``root`` and each service below it,
    by service name (``run_service <name>``; the launcher and its hub as ``launcher``)."""
    out: dict[str, int] = {}
    for pid in [root, *_descendants(root)]:
        try:
            args = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = "launcher"
        if b"anycontact.services.run_service" in args:
            i = args.index(b"anycontact.services.run_service")
            name = args[i + 1].decode() if i + 1 < len(args) else "service"
        out[name] = out.get(name, 0) + int(fields[11]) + int(fields[12])
    return out


def cpu_percent(before: dict[str, int], after: dict[str, int], seconds: float) -> dict[str, float]:
    """Per service: % of one core between two :func:`cpu_ticks` samples ``seconds`` apart."""
    hz = os.sysconf("SC_CLK_TCK")
    return {k: round(100.0 * (after[k] - before.get(k, 0)) / hz / seconds, 1) for k in sorted(after)}


# --------------------------------------------------------------------------- report

def _line(name: str, r: dict[str, Any], bare_p50: float | None = None) -> str:
    e = r["hops_us"].get("end_to_end", {})
    ratio = f"  = {e.get('p50', 0) / bare_p50:4.2f} x bare" if bare_p50 else ""
    fb = r.get("fallback_after_deadline_us")
    late = f"  fallback after the deadline p50 {fb['p50']:.0f} max {fb['max']:.0f} us" if fb else ""
    return (f"{name:<26} cycles {r['commanding_cycles']:6d}  misses {r['deadline_misses']:4d} "
            f"({(r['miss_rate'] or 0) * 100:6.3f} %)  e2e p50 {e.get('p50', 0):7.1f}  p99 {e.get('p99', 0):7.1f}  "
            f"p99.9 {e.get('p99.9', 0):7.1f}  max {e.get('max', 0):8.1f} us  KRC drops {r['command_mode_losses']}"
            f"{ratio}{late}")


def main(argv: list[str]) -> int:
    ap = bench_parser("loop", __doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds per configuration (default 20)")
    ap.add_argument("--full", action="store_true", help="60 s per configuration (the stated targets)")
    ap.add_argument("--periods", default="0.005,0.001", help="comma-separated sample periods [s] (default %(default)s)")
    ap.add_argument("--configs", default="bare,monolithic,chain,composed,full,full-composed",
                    help="comma-separated: bare, monolithic, chain, composed, full, full-composed, "
                         "monolithic-light, chain-light (default: %(default)s)")
    ap.add_argument("--profile", default="sim", help="profile for chain/full (default %(default)s: the emulator as a "
                    "KRC over UDP, the deployed shape; sim-inproc: the emulator inside the robot service)")
    ap.add_argument("--set", dest="overrides", action="append", type=parse_override, default=[],
                    metavar="SERVICE.KEY=VALUE", help="override a service's config (JSON value), repeatable")
    args = ap.parse_args(argv)
    OVERRIDES[:] = args.overrides
    seconds = 60.0 if args.full else args.seconds
    periods = [float(p) for p in args.periods.split(",") if p]
    configs = [c for c in args.configs.split(",") if c]
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"anycontact-bench-loop-{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=True)
    from anycontact.bench._host import HostSpeedTrace, describe, line, trace_line

    host = describe()
    print(line(host), flush=True)
    results: dict[str, Any] = {"seconds": seconds, "profile": args.profile, "host": host, "host_cpus": os.cpu_count(),
                               "overrides": [f"{a}.{b}={c!r}" for a, b, c in OVERRIDES],
                               "load_avg_start": os.getloadavg(), "runs": {}}
    for period in periods:
        for cfg in configs:
            key = f"{cfg}@{period * 1e3:g}ms"
            print(f"[bench loop] {key}: {seconds:g} s ...", flush=True)
            with HostSpeedTrace() as trace:  # the host's speed through this run
                try:
                    bridge = ["sim_bridge"] if "sim_bridge" in load_profile(args.profile).services else []
                    if cfg == "bare":
                        r = run_bare(args.profile, period, seconds, tmp)
                    elif cfg == "monolithic":
                        r = run_monolithic(args.profile, period, seconds)
                    elif cfg == "monolithic-light":
                        r = run_monolithic(args.profile, period, seconds, light=True)
                    elif cfg == "chain":
                        r = run_launched(args.profile, period, seconds, list(CHAIN) + bridge, tmp)
                    elif cfg == "chain-light":
                        r = run_launched(args.profile, period, seconds, ["robot", "controller", *bridge], tmp,
                                         light=True)
                    elif cfg == "composed":
                        r = run_launched(args.profile, period, seconds, list(CHAIN) + bridge, tmp, composed=True)
                    elif cfg == "full":
                        r = run_launched(args.profile, period, seconds, None, tmp)
                    elif cfg == "full-composed":
                        r = run_launched(args.profile, period, seconds, None, tmp, composed=True)
                    else:
                        raise ValueError(f"unknown config {cfg!r}")
                except Exception as exc:
                    r = {"error": f"{type(exc).__name__}: {exc}"[:500]}
                    print(f"[bench loop] {key} FAILED: {r['error']}", flush=True)
            r["host_probe"] = trace.summary()
            results["runs"][key] = r
            if "error" not in r:
                bare = results["runs"].get(f"bare@{period * 1e3:g}ms", {}).get("hops_us", {}).get("end_to_end", {})
                if bare and cfg != "bare":
                    r["x_bare_p50"] = r["hops_us"]["end_to_end"]["p50"] / bare["p50"]
                print(_line(key, r, bare.get("p50") if cfg != "bare" else None), flush=True)
                hops = r["hops_us"]
                print("    compute p50/p99 us: " + "  ".join(
                    f"{h} {hops[h]['p50']:.0f}/{hops[h]['p99']:.0f}"
                    for h in ("robot.publish", "estimator", "controller", "robot.send") if h in hops), flush=True)
                if r.get("spans_us"):
                    print("    callback wall | thread CPU p50/p99 us: " + "  ".join(
                        f"{h} {v['wall']['p50']:.0f}/{v['wall']['p99']:.0f} | "
                        f"{v['cpu']['p50']:.0f}/{v['cpu']['p99']:.0f}"
                        for h, v in r["spans_us"].items() if "wall" in v and "cpu" in v), flush=True)
                print("    " + trace_line(r["host_probe"]), flush=True)
                if r.get("cpu_percent"):
                    print("    CPU % of a core: " + "  ".join(f"{k} {v:.1f}" for k, v in r["cpu_percent"].items()),
                          flush=True)
    for period in periods:
        for suffix in ("", "-light"):
            mono = results["runs"].get(f"monolithic{suffix}@{period * 1e3:g}ms", {})
            chain = results["runs"].get(f"chain{suffix}@{period * 1e3:g}ms", {})
            try:
                ratio = chain["hops_us"]["end_to_end"]["p50"] / mono["hops_us"]["end_to_end"]["p50"]
            except (KeyError, ZeroDivisionError, TypeError):
                continue
            results[f"middleware_ratio_p50{suffix}@{period * 1e3:g}ms"] = ratio
            print(f"[bench loop] {period * 1e3:g} ms: chain{suffix} / monolithic{suffix} end-to-end p50 = {ratio:.2f}")
    results["load_avg_end"] = os.getloadavg()
    results["notes"] = ("below 2 ms the emulator's start gate (quality PERFECT) is relaxed to latency <= 0.6 T, "
                        "jitter <= 0.2 T; fall-back rules unchanged")
    out = write_report(args.out, results)
    print(f"[bench loop] hops per run in {out}")
    return 0
