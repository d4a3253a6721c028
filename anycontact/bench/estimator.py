"""``anycontact bench estimator``: the estimator's compute per robot cycle (p50/p99/p99.9/max).

Inputs are recorded first from the emulator (lock-step, position command mode along a (1 − cos)
joint profile of 0.4 rad/s peak, scenario ``single_push_link5``: a 20 N push on link 5), as the
robot service would deliver them: quantised noisy positions, q̇ from the robot service's velocity
filter, measured joint torques, and the true contact point every 6th cycle (a 30 Hz camera). Then
each cycle is timed with ``perf_counter_ns``:

- ``step``: :meth:`ContactEstimator.step` (model update, residual, detection, F̂_c);
- ``service_path``: everything the estimator *service* does per state: decode the robot's
  :class:`RobotState` payload (bytes, as it arrives over Zenoh), the step, write the
  :class:`ContactEstimate` payload it publishes (:class:`~anycontact.common.estimation.wire.EstimateWriter`)
  — its share of the robot's deadline (without the put).

The report carries the host's speed and the Pinocchio dynamics floor (:mod:`._host`), so figures
compare across machines. Targets (issue 12, on the project's 2-core host): p50 ≤ 50 µs,
p99 ≤ 100 µs for the service path. Writes ``.bench/estimator.json`` (or ``--out``).

``--accuracy`` instead measures what the estimator gets right in motion (issue 20) on generated
emulator cases, before issue 20 (the algorithm as it was), after its first pass and now, and
prints the table (:mod:`anycontact.evaluation.estimator_motion`): false detections in free motion
per peak speed 0.5-1.5 rad/s with ±5 % link masses, the delay of 3 N steps per link 4-7 (±5 %
masses), per-sample |F̂ − F| of pushes while the arm moves (0.3 and 0.6 rad/s) and at rest (near a
joint axis and elsewhere), and the q̇ candidates for the residual (delay, error, what they leave in
r). Writes ``.bench/estimator_accuracy.json`` (``--quick``: one seed, a fraction of the cases).
"""

from __future__ import annotations

import gc
from pathlib import Path

import msgspec
import numpy as np

from anycontact.bench import add_period, add_robot, add_rt_priority, write_report
from anycontact.bench._host import IDLE_HELP, IDLE_SPIN_HELP, describe, line
from anycontact.common import messages as m
from anycontact.common.cli_help import parser as cli_parser
from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint
from anycontact.common.estimation.wire import EstimateWriter
from anycontact.common.paths import BENCH_DIR
from anycontact.common.robot_params import load_robot_params
from anycontact.common.timing import exact_stats


def record(cycles: int, period_s: float, robot: str = "lwr4") -> list[tuple]:
    """(t, stamp_ns, q, qd, tau_J, points or None, state payload) per cycle from the emulator of ``robot``."""
    from anycontact.common.estimation.velocity import VelocityFilter
    from anycontact.evaluation.estimator_motion import enter_position_command_mode
    from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator

    params = load_robot_params(robot)
    emu = LwrEmulator(EmulatorConfig(scenario="single_push_link5", seed=0, period_s=period_s, robot=robot), params)
    cmd, req = enter_position_command_mode(emu)
    q0, t0 = emu.measurement.msr_jnt_pos.copy(), emu.measurement.timestamp
    vf = VelocityFilter(period_s, 40.0)
    rows = []
    for k in range(cycles):
        cmd.jnt_pos[:] = q0 + 0.2 * (1.0 - np.cos(2.0 * (emu.time + period_s - t0)))
        req.stamp(cmd.krl.int)
        cmd.send_seq = (cmd.send_seq + 1) & 0xFFFF
        meas = emu.step(cmd, 2e-4)
        q = meas.msr_jnt_pos.copy()
        qd = vf.update(q).copy()
        stamp = round(meas.timestamp * 1e9)
        points = None
        if k % 6 == 0:
            points = [ContactPoint(c.link, c.point_link, stamp) for c in emu.ground_truth().contacts]
        st = m.RobotState(robot="bench", seq=k + 1, krc_time=float(meas.timestamp), period=period_s, q=q.tolist(),
                          qd=qd.tolist(), tau_J=meas.msr_jnt_trq.tolist(), gravity=meas.gravity.tolist(),
                          mass_matrix=meas.mass_matrix.ravel().tolist(), in_torque_mode=True,
                          stamps=m.Stamps(meas_recv=stamp, state_pub=stamp))
        rows.append((meas.timestamp, stamp, q, qd, meas.msr_jnt_trq.copy(), points, m.encode(st)))
    return rows


def run(rows: list[tuple], service_path: bool, period_s: float, robot: str = "lwr4",
        idle_s: float = 0.0, idle_spin: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
    """Time each cycle of ``rows``: wall and thread-CPU ns per cycle (wall ≫ CPU: the thread was
    preempted). ``idle_s`` > 0: sleep that long before each (as a service waits for its next state),
    so the figure includes what an idle gap costs the caches (``idle_spin``: spin instead of sleep)."""
    import time

    from anycontact.bench._host import spin_wait

    wait = spin_wait if idle_spin else time.sleep

    params = load_robot_params(robot)
    est = ContactEstimator(params, period_s=period_s)
    dec = m.Decoder(m.RobotStateView)  # what the service decodes
    writer = EstimateWriter(est)
    q, qd, tau = np.zeros(params.n), np.zeros(params.n), np.zeros(params.n)
    times = np.zeros(len(rows))
    cpu = np.zeros(len(rows))
    cpu_now = time.thread_time_ns
    detected = 0
    gc.collect()
    gc.freeze()  # as the service after its setup (common.rt.quiet_gc)
    for i, (t, stamp, q_i, qd_i, tau_i, points, payload) in enumerate(rows):
        if points is not None:
            est.set_contact_points(points)
        if idle_s:
            wait(idle_s)
        c0 = cpu_now()
        if service_path:
            t0 = time.perf_counter_ns()
            st = dec.decode(payload)
            q[:] = st.q
            qd[:] = st.qd
            tau[:] = st.tau_J
            out = est.step(st.krc_time, st.stamps.meas_recv, q, qd, tau)
            writer.stamps[:] = msgspec.structs.astuple(st.stamps)  # as EstimatorService._encode
            writer.encode(st, q, qd)
        else:
            t0 = time.perf_counter_ns()
            out = est.step(t, stamp, q_i, qd_i, tau_i)
        times[i] = time.perf_counter_ns() - t0
        cpu[i] = cpu_now() - c0
        detected += bool(out.detected)
    gc.unfreeze()
    return times, cpu, detected


def main(argv: list[str]) -> int:
    ap = cli_parser("anycontact bench estimator", __doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=2000, help="robot cycles to record and time (default 2000 = 10 s)")
    add_period(ap)
    add_rt_priority(ap, 70)
    ap.add_argument("--out", type=Path, default=None,
                    help="report path (default .bench/estimator.json, with --accuracy .bench/estimator_accuracy.json)")
    ap.add_argument("--accuracy", action="store_true", help="the before/after accuracy table in motion (issue 20)")
    ap.add_argument("--quick", action="store_true", help="with --accuracy: one seed per case family")
    ap.add_argument("--seeds", type=int, nargs="+", default=None,
                    help="with --accuracy: the case generator's seeds (default 1 2; fresh seeds = fresh cases)")
    add_robot(ap)
    ap.add_argument("--idle-ms", type=float, default=0.0, help=IDLE_HELP)
    ap.add_argument("--idle-spin", action="store_true", help=IDLE_SPIN_HELP)
    args = ap.parse_args(argv)
    if args.cycles < 10:
        ap.error("--cycles must be >= 10")
    if args.accuracy:
        return accuracy(args.out or BENCH_DIR / "estimator_accuracy.json", args.quick, args.robot,
                        tuple(args.seeds) if args.seeds else None)
    args.out = args.out or BENCH_DIR / "estimator.json"
    from anycontact.common import rt
    from anycontact.common.pipeline import warm_up

    host = describe()
    print(line(host))
    sched = rt.set_fifo(args.rt_priority) if args.rt_priority else "scheduler: unchanged"
    print(sched)
    warm_up(load_robot_params(args.robot), args.period)
    rows = record(args.cycles, args.period, args.robot)
    results = {}
    for name, service in (("step", False), ("service_path", True)):
        times, cpu, detected = run(rows, service, args.period, args.robot, args.idle_ms / 1e3, args.idle_spin)
        stats = {k: (v / 1e3 if k not in ("n",) else v) for k, v in exact_stats(times[5:]).items()}  # µs
        stats["cpu"] = {k: (v / 1e3 if k not in ("n",) else v) for k, v in exact_stats(cpu[5:]).items()}
        stats["detected_cycles"] = detected
        results[name] = stats
        print(f"estimator {name:<13} p50 {stats['p50']:7.1f} µs  p99 {stats['p99']:7.1f}  p99.9 {stats['p99.9']:7.1f}"
              f"  max {stats['max']:7.1f}  ({stats['n']} cycles, contact detected in {detected}); thread CPU p50 "
              f"{stats['cpu']['p50']:.1f} p99 {stats['cpu']['p99']:.1f}", flush=True)
    sp = results["service_path"]
    verdict = {"target_p50_us": 50.0, "target_p99_us": 100.0,
               "met": bool(sp["p50"] <= 50.0 and sp["p99"] <= 100.0)}
    print(f"service path vs target p50 <= 50 / p99 <= 100 us: {'met' if verdict['met'] else 'NOT met'}")
    report = {"benchmark": "estimator", "robot": args.robot, "unit": "microseconds per robot cycle",
              "cycles": args.cycles, "idle_ms": args.idle_ms, "idle_spin": args.idle_spin,
              "period_s": args.period, "scheduler": sched, "host": host, "results": results, "target": verdict}
    write_report(args.out, report)
    print(f"bench estimator: wrote {args.out}")
    return 0


def accuracy(out: Path, quick: bool, robot: str = "lwr4", seeds: tuple[int, ...] | None = None) -> int:
    """``--accuracy``: record the cases, evaluate before/after, print the table, write the JSON."""
    import time

    from anycontact.evaluation.estimator_motion import accuracy_table, format_table

    host = describe()
    print(line(host))
    t0 = time.perf_counter()
    report = accuracy_table(load_robot_params(robot), quick=quick, seeds=seeds)
    print(format_table(report))
    report.update({"benchmark": "estimator_accuracy", "host": host, "quick": quick, "seeds": seeds,
                   "elapsed_s": time.perf_counter() - t0})
    write_report(out, report)
    print(f"bench estimator --accuracy: wrote {out} ({report['elapsed_s']:.0f} s)")
    return 0
