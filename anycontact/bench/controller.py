"""``anycontact bench controller``: compute time of one controller cycle, p50/p99 per mode.

What is timed (``time.perf_counter_ns`` around each cycle, this process, no I/O): the whole work
of the controller per robot state — :meth:`ControlStage.step`: ``LwrModel.update`` (M, C, g,
kinematics), contact kinematics (J_c, J̇_c q̇, Λ), the law, the mode logic and the safety layer —
built exactly as the controller service builds it (law ``contact`` with its default table, the
stage with the apparent rotor inertia). The inputs are the states of a closed-loop run on the rigid
reference plant (a push on link 6 from t = 0.5 s, so pre-contact hold, contact and release cycles
are all included), replayed in each mode.

Rows ``service <mode>``: everything the controller *service* does per cycle in that mode — decode
the estimator's ``ContactEstimate`` (bytes, as they arrive over Zenoh), the pipeline's contact rule
into a ``ControlInput``, the control stage, encode the ``TorqueCommand`` — i.e. its share of the
robot's deadline. Targets (issue 12, on the project's 2-core host): p50 ≤ 50 µs, p99 ≤ 100 µs.
The report carries the host's speed and the Pinocchio dynamics floor (``anycontact.bench._host``).
``--rt-priority`` (default 70, the profile's priority of the controller) runs the bench SCHED_FIFO
as the service runs, when permitted, so the figure is compute time rather than the host's
scheduling of other work.

Writes ``.bench/controller.json`` (or ``--out``).
"""

from __future__ import annotations

import time

import numpy as np

from anycontact.bench import add_period, add_robot, add_rt_priority, bench_parser, write_report
from anycontact.common.control.gains import ControllerConfig, ForceGains, ImpedanceGains
from anycontact.common.control.law import ControlInput
from anycontact.common.control.safety import SafetyConfig
from anycontact.common.control.stage import ControlStage
from anycontact.common.robot_params import load_robot_params
from anycontact.experiments.hand import SpringHand
from anycontact.experiments.inprocess import contact_law, run_rigid

CONFIGS = {
    "hold": ControllerConfig(mode="hold"),
    "impedance_natural": ControllerConfig(mode="impedance"),
    "impedance_modified": ControllerConfig(mode="impedance", impedance=ImpedanceGains(M_d=np.diag([20.0, 3.0, 10.0]))),
    "force_fixed": ControllerConfig(mode="force"),
    "force_compatible": ControllerConfig(mode="force", force=ForceGains(compatible=True)),
}


def _stage(params, cfg: ControllerConfig, period_s: float) -> ControlStage:
    return ControlStage(params, contact_law(cfg, params, period_s), period_s, SafetyConfig())


def _time_mode(params, cfg: ControllerConfig, rec, repeats: int, period_s: float, idle_s: float = 0.0) -> np.ndarray:
    stage = _stage(params, cfg, period_s)
    inp = ControlInput(n=params.n)
    n = len(rec.t)
    out = np.empty(n * repeats, dtype=np.int64)
    k = 0
    for _ in range(repeats):
        for i in range(n):
            if idle_s:
                time.sleep(idle_s)
            t0 = time.perf_counter_ns()
            inp.t = float(rec.t[i])
            inp.q[:] = rec.q[i]
            inp.qd[:] = rec.qd[i]
            inp.detected = bool(rec.detected[i])
            inp.link = int(rec.true_link[i]) if inp.detected else 0
            inp.p_link[:] = (0.0, -0.08, 0.0)
            inp.F_hat[:] = rec.F_true[i]
            stage.step(inp)
            out[k] = time.perf_counter_ns() - t0
            k += 1
    return out


def _time_service_path(params, cfg: ControllerConfig, rec, repeats: int, period_s: float,
                       idle_s: float = 0.0) -> np.ndarray:
    from anycontact.common import messages as m
    from anycontact.common.pipeline import input_from_estimate_message

    stage = _stage(params, cfg, period_s)
    inp = ControlInput(n=params.n)
    payloads = []
    for i in range(len(rec.t)):
        det = bool(rec.detected[i])
        st = m.StateEcho(seq=i, krc_time=float(rec.t[i]), q=rec.q[i].tolist(), qd=rec.qd[i].tolist(),
                         in_torque_mode=True)
        est = m.ContactEstimate(seq=i, state=st, detected=det, link=int(rec.true_link[i]) if det else 0,
                                point_link=[0.0, -0.08, 0.0], F_hat=rec.F_true[i].tolist(), point_stale=not det,
                                force_valid=det)
        payloads.append(m.encode(est))
    dec = m.Decoder(m.ContactEstimateView)  # what the service decodes
    out = np.empty(len(payloads) * repeats, dtype=np.int64)
    k = 0
    for _ in range(repeats):
        for raw in payloads:
            if idle_s:
                time.sleep(idle_s)
            t0 = time.perf_counter_ns()
            e = dec.decode(raw)
            input_from_estimate_message(e, inp)
            tau = stage.step(inp)
            m.encode(m.TorqueCommand(seq=e.seq, stamps=e.stamps, tau=tau.tolist(), mode=m.MODE_TORQUE,
                                     producer="controller", law="contact"))
            out[k] = time.perf_counter_ns() - t0
            k += 1
    return out


def main(argv: list[str]) -> int:
    ap = bench_parser("controller", __doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="length of the replayed run [s] (default 3)")
    ap.add_argument("--repeats", type=int, default=2, help="passes over the run per mode (default 2)")
    add_rt_priority(ap, 70)
    add_period(ap)
    add_robot(ap)
    from anycontact.bench._host import IDLE_HELP, describe, line

    ap.add_argument("--idle-ms", type=float, default=0.0, help=IDLE_HELP)
    a = ap.parse_args(argv)
    from anycontact.common import rt
    from anycontact.common.pipeline import warm_up

    host = describe()
    print(line(host))
    sched = rt.set_fifo(a.rt_priority) if a.rt_priority else "scheduler: unchanged"
    print(sched)
    params = load_robot_params(a.robot)
    warm_up(params, a.period)
    push = ((0.0, 0.0), (0.3, 0.02), (1e3, 0.02))
    hand = SpringHand(0.5, a.seconds - 0.5, 6, (0.0, -0.08, 0.0), (0.0, 1.0, 0.0), push)
    rec = run_rigid(params, params.home_q, ControllerConfig(mode="force"), [hand], a.seconds, period_s=a.period)
    results = {}
    print(f"controller cycle compute time ({len(rec.t) * a.repeats} cycles per mode)")
    print(f"{'mode':<28} {'p50 [us]':>9} {'p99 [us]':>9} {'max [us]':>9}")
    rt.quiet_gc()  # as the service after its setup
    timers = {f"stage {name}": (lambda cfg=cfg: _time_mode(params, cfg, rec, a.repeats, a.period, a.idle_ms / 1e3))
              for name, cfg in CONFIGS.items()}
    timers.update({f"service {name}": (lambda cfg=cfg: _time_service_path(params, cfg, rec, a.repeats, a.period,
                                                                  a.idle_ms / 1e3))
                   for name, cfg in CONFIGS.items()})
    for name, timer in timers.items():
        us = timer()[20:] / 1e3
        r = {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99)),
             "max_us": float(us.max()), "mean_us": float(us.mean()), "cycles": int(us.size)}
        results[name] = r
        print(f"{name:<28} {r['p50_us']:9.1f} {r['p99_us']:9.1f} {r['max_us']:9.1f}")
    services = [r for k, r in results.items() if k.startswith("service")]
    met = all(r["p50_us"] <= 50.0 and r["p99_us"] <= 100.0 for r in services)
    print(f"every service path vs target p50 <= 50 / p99 <= 100 us: {'met' if met else 'NOT met'}")
    doc = {"benchmark": "controller", "robot": a.robot, "unit": "microseconds per robot cycle", "period_s": a.period,
           "idle_ms": a.idle_ms, "scheduler": sched, "host": host, "modes": results,
           "target": {"target_p50_us": 50.0, "target_p99_us": 100.0, "met": met}}
    out = write_report(a.out, doc)
    print(f"wrote {out}")
    return 0
