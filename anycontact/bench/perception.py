"""``anycontact bench perception``: kinect-sim render rate, frame-to-contact latency, accuracy, transport.

Figures (printed, and written as JSON to ``.bench/perception.json`` or ``--out``):

* ``render``: kinect-sim at 640x480 with the Kinect error model, per backend (``analytic``, the
  default closed-form ray cast, and ``gl``, MuJoCo's OpenGL renderer under EGL): render+publish
  time per frame as the camera service spends it (render, the DepthFrame message, its msgpack
  encoding; not the Zenoh put), in the thread's CPU time (``time.thread_time_ns``: what the frame
  costs the machine, less sensitive to other load than wall time) and wall time, p50/p99 [ms],
  frames/s the wall time allows and the share of one core at 30 frames/s.
* ``agreement``: analytic against GL frames of the same scenes with the same noise draws
  (:func:`anycontact.evaluation.depth_agreement.depth_agreement`).
* ``latency``: frame-to-contact time of the localiser on 640x480 frames (touching and empty
  scenes mixed), p50/p99/max [ms], wall and thread CPU time; ``service_path`` adds what the service does around it per
  frame (decode the DepthFrame message, encode the ContactLocation).
* ``accuracy``: over random unambiguous hand placements facing the camera: median / p90 contact
  point error [m], right-link rate, and false contacts with the hand 10-25 cm away.
* ``scenarios`` (default every shipped one, ``--scenarios a,b``; ``''`` skips; ``--scenarios-only``
  runs just this table): the emulator's scenarios against its ground truth, per scenario the median,
  p95 and max contact-point error, right-link rate, false contacts with the human >= 10 cm away
  (see :func:`anycontact.evaluation.localisation.evaluate_scenario`: localisable frames scored,
  occluded and ambiguous ones counted).
* ``transport`` (skipped with ``--no-zenoh``): two Zenoh sessions on loopback; delivery latency of
  depth frames (DROP, DATA_LOW) and of a robot-state-sized control message at 200 Hz
  (REAL_TIME, express) alone and while depth frames stream at 30 Hz.
"""

from __future__ import annotations

import os
import threading
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from anycontact.bench import add_robot, bench_parser, write_report
from anycontact.common import messages as m
from anycontact.common.perception.geometry import RobotSurface
from anycontact.common.perception.localizer import ContactLocalizer, PerceptionConfig
from anycontact.common.robot_params import load_robot_params
from anycontact.evaluation import localisation as ev
from anycontact.evaluation.depth_agreement import depth_agreement
from anycontact.hal.sim.human import available_scenarios
from anycontact.services.cameras.kinect_sim import KinectSim, KinectSimConfig
from anycontact.services.cameras.service import frame_message
from anycontact.services.perception.service import PerceptionCore

Q_HOME = np.radians([0, 30, 0, -60, 0, 60, 0])


def _pct(x: list[float]) -> dict[str, float]:
    a = np.asarray(x, float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max()), "n": len(a)}


def bench_render(params, n: int) -> dict:
    out = {}
    surface = RobotSurface(params)
    cases = ev.sample_cases(surface, np.random.default_rng(0), 10, Q_HOME, np.array(KinectSimConfig().position))
    for backend in ("analytic", "gl"):
        try:
            sim = KinectSim(KinectSimConfig(backend=backend, seed=1), params)
        except RuntimeError as exc:
            out[backend] = {"error": str(exc)}
            continue
        cpu, wall = [], []
        for k in range(n + 5):
            c = cases[k % len(cases)]
            t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            m.encode(frame_message(sim.render(c.q, c.placement.hand, c.placement.forearm)))
            c1, t1 = time.thread_time_ns(), time.perf_counter_ns()
            if k >= 5:  # the first frames warm caches (and GL's shader compilation)
                cpu.append((c1 - c0) / 1e6)
                wall.append((t1 - t0) / 1e6)
        out[backend] = {
            "width": sim.intrinsics.width,
            "height": sim.intrinsics.height,
            "fps": float(1e3 / np.mean(wall)),
            "cpu_ms": _pct(cpu),
            "ms": _pct(wall),
            "core_pct_at_30hz": float(np.mean(cpu) * 30.0 / 10.0),
        }
        sim.close()
    return out


def bench_agreement(params, n_cases: int = 10) -> dict:
    """Analytic against GL frames (same seed: the same noise draws) over random arm poses and hands."""
    try:
        gl = KinectSim(KinectSimConfig(backend="gl", seed=3), params)
    except RuntimeError as exc:
        return {"error": str(exc)}
    an = KinectSim(KinectSimConfig(seed=3), params)
    rng = np.random.default_rng(4)
    surface = RobotSurface(params)
    q_step = an.cfg.disparity_subpixel * an.noise.fb * 1000.0
    rows = []
    with gl, an:
        for _ in range(n_cases):
            q = Q_HOME + rng.normal(0.0, 0.3, 7)
            c = ev.sample_cases(surface, rng, 1, q, np.array(an.cfg.position))[0]
            pa = an.render(c.q, c.placement.hand, c.placement.forearm).depth_mm
            pg = gl.render(c.q, c.placement.hand, c.placement.forearm).depth_mm
            rows.append(depth_agreement(pa, pg, q_step))
    keys = [k for k in rows[0] if k != "pixels_both_valid"]
    out = {k: float(np.median([r[k] for r in rows])) for k in keys}
    out["differing_max_mm"] = float(max(r["differing_max_mm"] for r in rows))
    out["frames"] = len(rows)
    return out


def bench_localiser(params, n_cases: int, repeats: int) -> tuple[dict, dict]:
    cam = KinectSimConfig(seed=2)
    sim = KinectSim(cam, params)
    loc = ContactLocalizer(params, sim.intrinsics, sim.T_world_cam, PerceptionConfig())
    loc.learn_background([sim.render(Q_HOME).depth_mm for _ in range(10)], [Q_HOME] * 10)
    surface = RobotSurface(params)
    rng = np.random.default_rng(3)
    touch = ev.sample_cases(surface, rng, n_cases, Q_HOME, np.array(cam.position), accept=ev.hand_in_view(sim))
    away = []
    for gap in (0.10, 0.15, 0.25):
        away += ev.sample_cases(
            surface, rng, n_cases // 6, Q_HOME, np.array(cam.position), gap_m=gap, min_visibility=0.0
        )
    frames = []
    for c in touch + away:
        frames.append((c, sim.render(c.q, c.placement.hand, c.placement.forearm)))
    score = ev.Score([], [], 0, 0, 0, [])
    for c, f in frames:
        res = loc.process(f.depth_mm, c.q)
        ev.score_frame(score, c.placement, res.contacts, res.elapsed_ns)
    accuracy = {
        "frames_touch": score.frames_touch,
        "median_error_m": score.median_error_m,
        "p90_error_m": float(np.percentile(score.errors_m, 90)),
        "right_link_rate": score.link_rate,
        "frames_away": score.frames_away,
        "false_contacts": score.false_contacts,
    }
    # latency: the localiser alone, and the service's whole per-frame path
    algo, algo_cpu, path = [], [], []
    core = PerceptionCore(params, "bench", background_frames=0)
    core.localizer = loc
    msgs = [(c, m.encode(frame_message(f))) for c, f in frames]
    dec = m.Decoder(m.DepthFrameView)  # as the service decodes: the image a view into the payload
    for r in range(repeats):
        c, f = frames[r % len(frames)]
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        loc.process(f.depth_mm, c.q)
        algo_cpu.append((time.thread_time_ns() - c0) / 1e6)
        algo.append((time.perf_counter_ns() - t0) / 1e6)
        c, payload = msgs[r % len(msgs)]
        t0 = time.perf_counter_ns()
        msg = dec.decode(payload)
        st = m.RobotState(seq=1, q=c.q.tolist())
        st.stamps.meas_recv = msg.stamp
        core.on_state(st)
        out = core.on_frame(msg)
        m.encode(out)
        path.append((time.perf_counter_ns() - t0) / 1e6)
    sim.close()
    return {"frame_to_contact_ms": _pct(algo), "frame_to_contact_cpu_ms": _pct(algo_cpu), "service_path_ms": _pct(path),
            "width": 640, "height": 480}, accuracy


def bench_scenarios(params, names: list[str], frame_period_s: float) -> dict:
    scores = ev.evaluate_scenarios(params, names, frame_period_s)
    return {name: ev.scenario_row(s) for name, s in scores.items()}


def bench_transport(seconds: float) -> dict:
    from anycontact.common.zenoh_session import QOS_BULK, QOS_CONTROL, ZenohSession, ZenohSettings
    from anycontact.launcher.supervisor import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a_set = ZenohSettings(mode="peer", listen=[ep], connect=[])
    b_set = ZenohSettings(mode="peer", listen=[], connect=[ep])
    out: dict = {}
    with ZenohSession(a_set, handle_signals=False) as a, ZenohSession(b_set, handle_signals=False) as b:
        lat: dict[str, list[float]] = {"depth": [], "control": []}
        lock = threading.Lock()

        def receiver(kind: str):
            def cb(sample) -> None:
                t = time.monotonic_ns()
                payload = sample.payload.to_bytes()
                sent = int.from_bytes(payload[:8], "little")
                with lock:
                    lat[kind].append((t - sent) / 1e6)

            return cb

        subs = [
            b.subscriber("bench/perc/depth", receiver("depth")),
            b.subscriber("bench/perc/ctrl", receiver("control")),
        ]
        time.sleep(0.5)
        p_depth = a.publisher("bench/perc/depth", QOS_BULK)
        p_ctrl = a.publisher("bench/perc/ctrl", QOS_CONTROL)
        depth_payload = bytearray(640 * 480 * 2 + 200)
        ctrl_payload = bytearray(1400)  # about a RobotState message

        def run(with_depth: bool) -> None:
            t_end = time.monotonic() + seconds
            next_c, next_d = time.monotonic(), time.monotonic()
            while time.monotonic() < t_end:
                now = time.monotonic()
                if now >= next_c:
                    ctrl_payload[:8] = time.monotonic_ns().to_bytes(8, "little")
                    p_ctrl.put(bytes(ctrl_payload))
                    next_c += 0.005
                if with_depth and now >= next_d:
                    depth_payload[:8] = time.monotonic_ns().to_bytes(8, "little")
                    p_depth.put(bytes(depth_payload))
                    next_d += 1 / 30
                time.sleep(max(0.0, min(next_c, next_d if with_depth else next_c) - time.monotonic()))
            time.sleep(0.3)

        run(False)
        with lock:
            out["control_alone_ms"] = _pct(lat["control"])
            lat["control"].clear()
        run(True)
        with lock:
            out["control_with_depth_ms"] = _pct(lat["control"])
            out["depth_ms"] = _pct(lat["depth"]) if lat["depth"] else {}
            out["depth_frames_received"] = len(lat["depth"])
        for s in subs:
            s.undeclare()
    return out


def main(argv: list[str]) -> int:
    ap = bench_parser("perception", __doc__.splitlines()[0])
    ap.add_argument("--render-frames", type=int, default=100, help="frames rendered per camera model")
    ap.add_argument("--cases", type=int, default=120, help="hand placements for accuracy and latency")
    ap.add_argument("--repeats", type=int, default=600, help="timed frame-to-contact runs")
    ap.add_argument("--transport-s", type=float, default=4.0, help="seconds of depth frames over Zenoh")
    ap.add_argument("--no-zenoh", action="store_true", help="skip the Zenoh transport measurement")
    ap.add_argument("--scenarios", default="all", help="comma-separated names, 'all' (every shipped one) or ''")
    ap.add_argument("--scenario-frame-period", type=float, default=0.1, help="[s] between rendered frames")
    ap.add_argument("--scenarios-only", action="store_true", help="only the per-scenario accuracy table")
    add_robot(ap)
    args = ap.parse_args(argv)
    params = load_robot_params(args.robot)
    result: dict = {"benchmark": "perception", "robot": args.robot, "cpu_count": os.cpu_count()}
    if not args.scenarios_only:
        result["render"] = bench_render(params, args.render_frames)
        result["agreement"] = bench_agreement(params)
        result["latency"], result["accuracy"] = bench_localiser(params, args.cases, args.repeats)
    names = available_scenarios(params.name) if args.scenarios == "all" else [n for n in args.scenarios.split(",") if n]
    if names:
        result["scenarios"] = bench_scenarios(params, names, args.scenario_frame_period)
    if not args.no_zenoh and not args.scenarios_only:
        result["transport"] = bench_transport(args.transport_s)
    _print_figures(result)
    out = write_report(args.out, result)
    print(f"wrote {out}")
    return 0


def _print_figures(result: dict) -> None:
    if "scenarios" in result:
        print("scenarios (localisable contact frames scored; occluded/ambiguous counted):")
        print(ev.format_scenario_table(result["scenarios"]))
    if "render" not in result:
        return
    r, lat, acc = result["render"], result["latency"], result["accuracy"]
    for be, v in r.items():
        if "fps" in v:
            print(
                f"kinect-sim {be:8s} {v['width']}x{v['height']} render+publish: CPU p50 {v['cpu_ms']['p50']:.2f} ms "
                f"p99 {v['cpu_ms']['p99']:.2f} ms ({v['core_pct_at_30hz']:.0f} % of a core at 30 Hz); wall p50 "
                f"{v['ms']['p50']:.2f} ms p99 {v['ms']['p99']:.2f} ms ({v['fps']:.0f} frames/s)"
            )
        else:
            print(f"kinect-sim {be}: {v['error']}")
    ag = result.get("agreement", {})
    if "share_identical" in ag:
        print(
            f"analytic vs gl ({ag['frames']} frames, same noise draws), pixels valid in both: "
            f"{100 * ag['share_identical']:.2f} % identical, {100 * ag['share_within_2mm']:.2f} % within 2 mm, "
            f"{100 * ag['share_within_1_disparity_step']:.2f} % within one disparity step (the rest: silhouettes; "
            f"differing pixels median {ag['differing_median_mm']:.0f} mm); valid in one only "
            f"{100 * ag['share_valid_in_one_only']:.2f} %"
        )
    f2c, sp, cpu = lat["frame_to_contact_ms"], lat["service_path_ms"], lat["frame_to_contact_cpu_ms"]
    print(
        f"frame-to-contact 640x480: p50 {f2c['p50']:.2f} ms  p99 {f2c['p99']:.2f} ms  max {f2c['max']:.2f} ms "
        f"(n={f2c['n']}); CPU p50 {cpu['p50']:.2f} ms p99 {cpu['p99']:.2f} ms"
    )
    print(f"service path (decode+localise+encode): p50 {sp['p50']:.2f} ms  p99 {sp['p99']:.2f} ms")
    print(
        f"accuracy: median error {acc['median_error_m'] * 100:.2f} cm, p90 {acc['p90_error_m'] * 100:.2f} cm, "
        f"right link {acc['right_link_rate'] * 100:.1f} % of {acc['frames_touch']} touching frames; "
        f"false contacts {acc['false_contacts']} of {acc['frames_away']} frames with the hand >= 10 cm away"
    )
    if "transport" in result:
        t = result["transport"]
        ca, cd = t["control_alone_ms"], t["control_with_depth_ms"]
        print(
            f"zenoh control msg alone: p50 {ca['p50']:.3f} ms p99 {ca['p99']:.3f} ms; "
            f"with 30 Hz depth: p50 {cd['p50']:.3f} ms p99 {cd['p99']:.3f} ms"
        )
        if t.get("depth_ms"):
            print(
                f"zenoh depth frame (614 kB): p50 {t['depth_ms']['p50']:.2f} ms p99 {t['depth_ms']['p99']:.2f} ms "
                f"({t['depth_frames_received']} received)"
            )
