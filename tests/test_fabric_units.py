"""Unit checks of the fabric's pieces that need no process: guard, fallback, command slot,
velocity filter, latency statistics, profiles and the launcher's helpers."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from anycontact.common import messages as m
from anycontact.common.config import ConfigError
from anycontact.common.control.command_guard import CommandGuard
from anycontact.common.estimation.velocity import VelocityFilter
from anycontact.common.profile import load_profile, parse_profile
from anycontact.common.timing import (
    SPAN_EDGES_US,
    DeadlineCounter,
    LatencySeries,
    SpanClock,
    exact_stats,
    hop_latencies,
    span_stats,
)
from anycontact.launcher.supervisor import resolve_free_ports, start_order
from anycontact.services.robot.service import CommandSlot

T = 0.005


@pytest.fixture()
def guard(params) -> CommandGuard:
    return CommandGuard(params, T, "controller", damping=[8, 8, 5, 5, 2, 1, 1], hold_stiffness=300.0,
                        hold_after=3, hold_ramp_s=0.05)


def _cmd(seq: int, tau, mode: str = m.MODE_TORQUE, producer: str = "controller") -> m.TorqueCommand:
    return m.TorqueCommand(seq=seq, tau=list(tau), mode=mode, producer=producer)


def test_guard_accepts_valid_and_names_every_rejection(guard: CommandGuard, params) -> None:
    assert guard.reject_reason(_cmd(1, np.zeros(7))) == ""
    assert guard.reject_reason(_cmd(1, np.zeros(7), mode="position")) == "mode"
    assert guard.reject_reason(_cmd(1, np.zeros(7), producer="x")) == "producer"
    over = np.zeros(7)
    over[5] = params.tau_max[5] + 0.1
    assert guard.reject_reason(_cmd(1, over)) == "torque_limit"
    step = np.zeros(7)
    step[0] = params.tau_rate_max[0] * T * 1.5  # within tau_max but too fast a change
    assert guard.reject_reason(_cmd(1, step)) == "rate_limit"
    assert guard.reject_reason(_cmd(1, [math.nan] + [0.0] * 6)) == "non_finite"


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=7, max_size=7),
       st.lists(st.floats(-10, 10), min_size=7, max_size=7))
def test_clamp_always_finite_and_within_every_limit(tau_in, q_in) -> None:
    from anycontact.common.robot_params import load_robot_params

    p = load_robot_params("lwr4")
    g = CommandGuard(p, T, "controller", damping=5.0, hold_stiffness=1e9, hold_damping=9.0)
    g.last_tau[:] = np.clip(np.asarray(tau_in[::-1], float), -1, 1) if all(map(math.isfinite, tau_in)) else 0.0
    prev = g.last_tau.copy()
    tau = np.asarray(tau_in, float)
    pos = np.asarray(q_in, float)
    stiff = np.full(7, 1e9)
    damp = np.full(7, 9.0)
    g.clamp(tau, pos, stiff, damp)
    for a in (tau, pos, stiff, damp):
        assert np.all(np.isfinite(a))
    assert np.all(np.abs(tau) <= p.tau_max)
    assert np.all(np.abs(tau - prev) <= p.tau_rate_max * T + 1e-9)
    assert np.all(pos >= p.q_min) and np.all(pos <= p.q_max)
    assert np.all(stiff <= p.fri_stiffness_max) and np.all(damp <= p.fri_damping_max)
    np.testing.assert_array_equal(g.last_tau, tau)


def test_clamp_stops_at_tau_max_when_the_last_torque_is_at_the_limit(guard: CommandGuard, params) -> None:
    """From the limit, one rate step would carry the torque past ``tau_max``: the torque clamp must
    stop it exactly there. (The property test above starts within ±1 Nm of zero, where one rate
    step never reaches ``tau_max``, so it passes with the torque clamp removed; this one does not.)"""
    tau_max = np.asarray(params.tau_max, dtype=float)
    assert np.any(guard.rate_step > 0.0)
    for sign in (1.0, -1.0):
        guard.last_tau[:] = sign * tau_max
        tau = sign * 2.0 * tau_max
        pos, stiff, damp = np.asarray(params.home_q, dtype=float).copy(), np.zeros(7), np.zeros(7)
        guard.clamp(tau, pos, stiff, damp)
        np.testing.assert_array_equal(tau, sign * tau_max)
        np.testing.assert_array_equal(guard.last_tau, tau)


def test_fallback_damps_then_ramps_to_an_impedance_hold(guard: CommandGuard) -> None:
    q = np.linspace(-0.5, 0.5, 7)
    qd = np.full(7, 0.2)
    tau, pos, k, d = np.zeros(7), np.zeros(7), np.zeros(7), np.zeros(7)
    assert guard.fallback(1, q, qd, tau, pos, k, d) == 1
    np.testing.assert_allclose(tau, -guard.d * qd)
    assert np.all(k == 0) and np.all(d == 0)
    np.testing.assert_array_equal(pos, q)
    stiffness = []
    for i in range(3, 3 + guard.hold_ramp_cycles + 3):
        assert guard.fallback(i, q + 0.01 * i, qd, tau, pos, k, d) == 2
        np.testing.assert_array_equal(pos, q + 0.03)  # held where level 2 began
        stiffness.append(k[0])
    assert np.all(np.diff(stiffness) >= 0) and stiffness[0] < stiffness[-1] == pytest.approx(guard.hold_k[0])
    assert d[0] == pytest.approx(guard.hold_d)


def test_slot_hands_over_only_this_cycles_valid_command(guard: CommandGuard) -> None:
    slot = CommandSlot(guard)
    slot.arm(9)
    slot.take(time.monotonic_ns())  # cycle 9 passed without a command
    slot.arm(10)
    slot.offer(_cmd(10, np.full(7, 500.0)))  # invalid: never takes the slot
    slot.offer(_cmd(11, np.zeros(7)))  # a seq not published yet
    slot.offer(_cmd(9, np.zeros(7)))  # cycle 9's command, too late
    good = _cmd(10, np.full(7, 0.5))
    slot.offer(good)
    slot.offer(_cmd(10, np.full(7, 0.7)))  # duplicate: the first valid one wins
    cmd, recv, sent = slot.take(time.monotonic_ns() + 1_000_000)
    assert cmd is good and recv > 0 and sent == 0  # no direct send armed
    assert (slot.invalid, slot.future, slot.late, slot.duplicate) == (1, 1, 1, 1)


def test_slot_never_returns_a_command_after_its_deadline(guard: CommandGuard) -> None:
    slot = CommandSlot(guard)
    slot.arm(5)
    t0 = time.monotonic_ns()
    timer = threading.Timer(0.03, lambda: slot.offer(_cmd(5, np.zeros(7))))
    timer.start()
    cmd, _, _ = slot.take(t0 + 5_000_000)  # 5 ms deadline, the answer comes at 30 ms
    assert cmd is None
    assert time.monotonic_ns() - t0 < 25_000_000
    timer.join()
    assert slot.late == 1  # counted, dropped
    slot.arm(6)
    assert slot.take(time.monotonic_ns())[0] is None  # the late seq-5 command is not handed over


def test_slot_wakes_as_soon_as_the_command_arrives(guard: CommandGuard) -> None:
    slot = CommandSlot(guard)
    slot.arm(1)
    threading.Timer(0.01, lambda: slot.offer(_cmd(1, np.zeros(7)))).start()
    t0 = time.monotonic()
    cmd, _, _ = slot.take(time.monotonic_ns() + 2_000_000_000)
    assert cmd is not None and time.monotonic() - t0 < 1.0


class _Sender:
    """Records what the slot's direct path sends (the robot service's _send_from_callback)."""

    def __init__(self, result: int | Exception = 0) -> None:
        self.sent: list[tuple[m.TorqueCommand, str]] = []
        self.result = result

    def __call__(self, cmd: m.TorqueCommand) -> int:
        self.sent.append((cmd, threading.current_thread().name))
        if isinstance(self.result, Exception):
            raise self.result
        return self.result or time.monotonic_ns()


def test_direct_slot_sends_an_in_time_command_from_the_offering_thread(guard: CommandGuard) -> None:
    sender = _Sender()
    slot = CommandSlot(guard, send=sender)
    slot.arm(3, deadline_ns=time.monotonic_ns() + 2_000_000_000, direct=True)
    good = _cmd(3, np.full(7, 0.5))
    t = threading.Thread(target=slot.offer, args=(good,), name="zenoh-rx")
    t.start()
    t.join()
    slot.offer(_cmd(3, np.full(7, 0.7)))  # a duplicate is never sent
    cmd, recv, sent = slot.take(time.monotonic_ns() + 2_000_000_000)
    assert cmd is good and 0 < recv <= sent
    assert [(c.seq, name) for c, name in sender.sent] == [(3, "zenoh-rx")]
    assert slot.duplicate == 1


def test_direct_slot_never_sends_late_invalid_or_unarmed_commands(guard: CommandGuard) -> None:
    sender = _Sender()
    slot = CommandSlot(guard, send=sender)
    # armed for direct send, but the command comes after the deadline: stored, never sent, late
    deadline = time.monotonic_ns() - 1
    slot.arm(1, deadline_ns=deadline, direct=True)
    slot.offer(_cmd(1, np.zeros(7)))
    assert slot.take(deadline)[0] is None and slot.late == 1
    # after take closed the slot, the same seq is late, not sent
    slot.offer(_cmd(1, np.zeros(7)))
    # invalid commands are never sent
    slot.arm(2, deadline_ns=time.monotonic_ns() + 10**9, direct=True)
    slot.offer(_cmd(2, np.full(7, 500.0)))
    # a cycle armed without direct (monitor mode, stopping): the loop sends, not the callback
    slot.take(time.monotonic_ns())
    slot.arm(3, deadline_ns=time.monotonic_ns() + 10**9, direct=False)
    slot.offer(_cmd(3, np.zeros(7)))
    cmd, _, sent = slot.take(time.monotonic_ns() + 10**9)
    assert cmd is not None and sent == 0
    assert sender.sent == [] and slot.late == 2 and slot.invalid == 1


def test_direct_slot_send_refused_or_failing_leaves_the_cycle_to_the_loop(guard: CommandGuard) -> None:
    for result in (0, RuntimeError("socket gone")):
        slot = CommandSlot(guard, send=_Sender(result) if result else (lambda c: 0))
        slot.arm(4, deadline_ns=time.monotonic_ns() + 10**9, direct=True)
        slot.offer(_cmd(4, np.zeros(7)))  # never raises into the (Zenoh) caller
        cmd, _, sent = slot.take(time.monotonic_ns() + 10**9)
        assert cmd is not None and sent == 0
    assert slot.send_errors == 1


def test_velocity_filter_tracks_a_sine_with_the_documented_lag() -> None:
    fc = 40.0
    f = VelocityFilter(T, cutoff_hz=fc)
    w = 2 * np.pi * 1.0  # 1 Hz motion
    t = np.arange(0, 3, T)
    est = np.array([f.update(np.full(7, np.sin(w * tk)), 1)[0] for tk in t])
    lag = 1 / (2 * np.pi * fc) + T / 2
    true_lagged = w * np.cos(w * (t - lag))
    err = np.abs(est[100:] - true_lagged[100:])
    assert err.max() < 0.02 * w  # within 2 % of the amplitude once settled


def test_velocity_filter_bridges_lost_measurements_and_resets_after_a_gap() -> None:
    f = VelocityFilter(T, cutoff_hz=0.0)  # no low-pass: exact differences
    f.update(np.zeros(7))
    np.testing.assert_allclose(f.update(np.full(7, 0.01), periods=2), 1.0)  # 0.01 rad over 2 periods
    np.testing.assert_allclose(f.update(np.full(7, 5.0), periods=50), 0.0)  # gap: reset, no spike


def test_latency_series_percentiles_match_numpy() -> None:
    rng = np.random.default_rng(0)
    x = rng.lognormal(12, 0.5, size=20_000)
    s = LatencySeries(window=5000)
    for v in x:
        s.add(v)
    w = s.window_stats()
    assert w["p99"] == pytest.approx(np.percentile(x[-5000:], 99))
    tot = s.total_stats()
    for p in (50.0, 99.0, 99.9):
        exact = np.percentile(x, p)
        assert exact * 0.99 <= tot[f"p{p:g}"] <= exact * 1.05  # histogram: upper bin edge, 3.7 % bins
    assert tot["max"] == x.max() and exact_stats(x)["n"] == 20_000


def test_span_clock_window_between_two_status_samples_matches_numpy_within_a_bin() -> None:
    """A span's wall and CPU percentiles over the cycles between two status snapshots (the counts
    differenced) are those of exactly those cycles, to within the bin they fall in; what came
    before the first snapshot does not count."""
    rng = np.random.default_rng(1)
    clock = SpanClock("estimator")
    for v in rng.uniform(500e3, 900e3, size=3000):  # before the window: 0.5-0.9 ms, must not count
        clock.add(int(v), int(v))
    before = clock.counters()
    wall = rng.lognormal(np.log(40e3), 0.3, size=5000)  # ns
    cpu = wall * 0.5
    for w, c in zip(wall, cpu, strict=True):
        clock.add(int(w), int(c))
    after = clock.counters()
    assert all(len(k) <= 64 for k in after) and after["span.estimator.n"] == 8000
    st = span_stats(before, after)["estimator"]
    assert st["wall"]["n"] == st["cpu"]["n"] == 5000
    edges = (0, *SPAN_EDGES_US)
    for kind, x in (("wall", wall), ("cpu", cpu)):
        for p in (50.0, 99.0):
            exact = np.percentile(x, p) / 1e3  # µs
            i = int(np.searchsorted(SPAN_EDGES_US, exact))
            assert edges[i] <= st[kind][f"p{p:g}"] <= SPAN_EDGES_US[i], (kind, p, exact, st[kind])
    assert st["cpu"]["p50"] < st["wall"]["p50"]
    sampled = SpanClock("controller", cpu_every=4)
    for _ in range(10):
        if sampled.want_cpu():
            sampled.add(30_000, 20_000)
        else:
            sampled.add_wall(30_000)
    st = span_stats({}, sampled.counters())["controller"]
    assert st["wall"]["n"] == 10 and st["cpu"]["n"] == 2  # the CPU clock read in every 4th span only
    with pytest.raises(ValueError, match="non-empty, without"):
        SpanClock("robot.publish")  # a dot would split the counter name's fields


def test_hop_latencies_and_deadline_counter() -> None:
    stamps = m.Stamps(meas_recv=100, state_pub=150, est_recv=300, est_pub=500, ctrl_recv=600, cmd_pub=700,
                      cmd_recv=900, cmd_sent=950)
    h = hop_latencies(stamps)
    assert h["end_to_end"] == 850 and h["estimator"] == 200 and "state->controller" not in h
    dc = DeadlineCounter()
    for met in (True, False, False, True, False):
        dc.add(met)
    assert (dc.cycles, dc.misses, dc.longest_run) == (5, 3, 2)


def test_the_robot_stops_first_and_the_recorder_last() -> None:
    """The robot leaves command mode while the controller still answers; the recorder records every
    other service's stop, then drains its queue with nothing feeding it."""
    from anycontact.launcher.supervisor import Proc, stop_order

    for name in ("sim", "sim-inproc", "real", "secure", "multi-host", "sim-iiwa", "real-iiwa"):
        prof = load_profile(name)
        procs = {n: Proc(prof.services[n]) for n in start_order(prof.services)}
        order = stop_order(procs)
        assert sorted(order) == sorted(procs)
        assert order[0] == "robot" and order[-1] == "recorder", (name, order)
        assert prof.services["recorder"].stop_timeout_s >= 20.0  # room to drain a starved writer's queue
        rest = [n for n in order if n not in ("robot", "recorder")]
        assert rest == [n for n in reversed(procs) if n in rest]  # the others in reverse start order


def test_shipped_profiles_load_and_bad_ones_are_refused() -> None:
    for name in ("sim", "sim-inproc", "real", "sim-iiwa", "real-iiwa"):
        prof = load_profile(name)
        assert "robot" in prof.services and prof.services["robot"].stop_first
        start_order(prof.services)
    base = {"profile": {"name": "x", "robot": "r"}, "services": {"a": {"module": "m"}}}
    parse_profile(base)
    for bad in (
        {"profile": {"name": "x"}},  # no robot
        {"profile": {"name": "x", "robot": "a/b"}},  # invalid key segment
        {**base, "services": {"a": {"module": "m", "restart": "sometimes"}}},
        {**base, "services": {"a": {"module": "m", "after": ["ghost"]}}},
        {**base, "services": {"a": {"module": "m", "typo": 1}}},
        {**base, "profile": {"name": "x", "robot": "r", "period_s": 1.0}},
    ):
        with pytest.raises(ConfigError):
            parse_profile(bad)
    with pytest.raises(ValueError):
        start_order(parse_profile({**base, "services": {"a": {"module": "m", "after": ["b"]},
                                                        "b": {"module": "m", "after": ["a"]}}}).services)


def test_free_port_placeholders_resolve_consistently() -> None:
    cfg = {"a": {"port": "$free_udp_port:fri"}, "b": ["$free_udp_port:fri", "$free_udp_port:other"], "c": 3}
    out = resolve_free_ports(cfg)
    assert out["a"]["port"] == out["b"][0] != out["b"][1]
    assert isinstance(out["a"]["port"], int) and out["c"] == 3


def test_timing_watch_report_and_dashboard_render() -> None:
    from anycontact.common.timing_watch import TimingWatch
    from anycontact.monitor import render

    w = TimingWatch(window=100)
    for seq in range(1, 301):
        if seq == 150:
            continue  # one timing message lost
        base = seq * 5_000_000
        met = seq % 100 != 0
        s = m.Stamps(meas_recv=base, state_pub=base + 80_000, ctrl_recv=base + 300_000, cmd_pub=base + 350_000,
                     cmd_recv=base + 600_000, cmd_sent=base + 700_000) if met else m.Stamps(
                         meas_recv=base, state_pub=base + 80_000, cmd_sent=base + 3_000_000)
        w.add(m.CycleTiming(seq=seq, stamps=s, latency=s.cmd_sent - s.meas_recv, deadline=3_000_000, commanding=True,
                            deadline_met=met, fallback=not met, fallback_reason="" if met else "missing",
                            fri_state=2, fri_quality=3))
    rep = w.report()
    assert rep["cycles_seen"] == 299 and rep["timing_gaps"] == 1
    assert rep["deadline_misses"] == 3 and rep["fallback_reasons"] == {"missing": 3}
    assert rep["hops_total"]["controller"]["max"] == pytest.approx(50_000)
    assert rep["hops_total"]["end_to_end"]["max"] == pytest.approx(3_000_000)
    rep.update(robot="r", watched_s=1.0, services={"robot": {"alive": True, "state": "running", "pid": 1,
                                                              "counters": {"cycles": 299}}})
    text = render(rep)
    assert "deadline misses 3" in text and "state->controller" in text and "ALIVE" in text


def test_cpu_latency_request_follows_the_service_spec() -> None:
    from anycontact.common.profile import ServiceSpec

    assert ServiceSpec("robot", "m", rt_priority=80).cpu_latency_request_us == 0  # real-time: ask
    assert ServiceSpec("monitor", "m").cpu_latency_request_us is None  # best effort: do not
    assert ServiceSpec("robot", "m", rt_priority=80, cpu_latency_us=-1).cpu_latency_request_us is None
    assert ServiceSpec("camera", "m", cpu_latency_us=20).cpu_latency_request_us == 20
    prof = parse_profile({"profile": {"name": "x", "robot": "r"},
                          "services": {"robot": {"module": "m", "rt_priority": 80, "cpu_latency_us": 5}}})
    assert prof.services["robot"].cpu_latency_request_us == 5
    assert load_profile("sim").services["robot"].cpu_latency_request_us == 0


def test_cpu_latency_request_is_held_or_refused_clearly() -> None:
    import os

    from anycontact.common import rt

    assert rt.request_cpu_latency(None) == "cpu wake-up latency: no request"
    assert rt.request_cpu_latency(-1) == "cpu wake-up latency: no request"
    line = rt.request_cpu_latency(50)
    if os.access(rt.PM_QOS_DEVICE, os.W_OK):
        assert line.startswith("cpu wake-up latency: <= 50 us requested") and rt._PM_QOS_FD is not None
        fd = rt._PM_QOS_FD
        os.fstat(fd)  # held open: the kernel keeps the request while the file is open
        rt.request_cpu_latency(60)  # a new request replaces the old one, whose file is closed
        assert rt._PM_QOS_FD is not None and fd != rt._PM_QOS_FD
        with pytest.raises(OSError):
            os.fstat(fd)
        os.close(rt._PM_QOS_FD)
        rt._PM_QOS_FD = None
    else:
        assert "refused" in line
