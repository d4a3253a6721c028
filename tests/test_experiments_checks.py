"""The checks' handling of robot-fallback cycles and the stack's timing report, on synthetic data.

A cycle in which the robot service replaced the controller's command (its deadline fallback) is a
fabric fault, not the law: the static-force bound is judged on the other cycles (0.1 s after each
fallback left out), the raw maximum is reported beside it, and a window with less than half of
its cycles undisturbed fails. The timing report blames each missed cycle on the segment of the
pipeline that overran its median by the most.
"""

from __future__ import annotations

import numpy as np

from anycontact.common import messages as m
from anycontact.experiments.analysis import fit_second_order
from anycontact.experiments.checks import (
    BURST_CYCLES,
    BURST_SETTLE_S,
    FALLBACK_SETTLE_S,
    MIN_UNDISTURBED_SHARE,
    _burst_lengths,
    _static_force,
)
from anycontact.experiments.inprocess import Recording
from anycontact.experiments.timing import timing_report

DT = 0.005


def _rec(n: int = 400) -> Recording:
    rec = Recording.allocate(n, 7)
    rec.t[:] = np.arange(n) * DT
    rec.F_hat[:, 1] = 15.0 + 0.05 * np.sin(np.arange(n))  # regulated: 0.05 N ripple
    rec.F_true[:] = rec.F_hat
    return rec


def _kick(rec: Recording, k: int, size: float = 1.2) -> None:
    """A fallback at cycle k and its transient (decays within FALLBACK_SETTLE_S)."""
    rec.fallback[k] = True
    m_ = int(0.6 * FALLBACK_SETTLE_S / DT)
    rec.F_hat[k + 1 : k + 1 + m_, 1] -= size * np.exp(-np.arange(m_) * DT / 0.01)


def test_static_window_without_fallbacks_is_the_plain_maximum() -> None:
    rec = _rec()
    s = _static_force(rec, 1.9, 15.0)
    assert s["passed"] and s["fallback_cycles"] == 0 and s["undisturbed_share"] == 1.0
    assert s["max_abs_err_hat_N"] == s["max_abs_err_hat_all_N"] <= 0.05


def test_a_fallback_transient_is_left_out_and_reported() -> None:
    rec = _rec()
    _kick(rec, 250)
    s = _static_force(rec, 1.9, 15.0)
    assert s["fallback_cycles"] == 1 and s["excluded_after_fallback"] == round(FALLBACK_SETTLE_S / DT)
    assert s["max_abs_err_hat_all_N"] > 1.0  # the transient is in the raw figure
    assert s["passed"] and s["max_abs_err_hat_N"] <= 0.05


def test_a_law_error_outside_the_settle_time_still_fails() -> None:
    rec = _rec()
    _kick(rec, 250)
    rec.F_hat[250 + round(FALLBACK_SETTLE_S / DT) + 5, 1] = 15.8  # after the settle time: the law's
    s = _static_force(rec, 1.9, 15.0)
    assert not s["passed"] and s["max_abs_err_hat_N"] >= 0.79


def _burst_and_swing(rec: Recording, k: int, cycles: int, swing_at_s: float) -> None:
    """``cycles`` fallbacks from cycle k, then a 0.8 N swing of the force loop ``swing_at_s`` after the last."""
    rec.fallback[k : k + cycles] = True
    rec.F_hat[k + cycles - 1 + round(swing_at_s / DT), 1] = 15.8


def test_burst_lengths() -> None:
    fb = np.zeros(20, dtype=bool)
    fb[[2, 5, 6, 7, 10, 11]] = True
    assert _burst_lengths(fb).tolist() == [1, 3, 3, 3, 2, 2]
    assert _burst_lengths(np.zeros(5, dtype=bool)).size == 0


def test_after_a_burst_the_force_loops_transient_is_left_out_for_longer() -> None:
    swing = 0.5 * (FALLBACK_SETTLE_S + BURST_SETTLE_S)  # later than a single miss's settle, inside a burst's
    rec = _rec()
    _burst_and_swing(rec, 240, BURST_CYCLES + 3, swing)
    s = _static_force(rec, 1.9, 15.0)
    assert s["passed"] and s["max_abs_err_hat_all_N"] >= 0.79
    assert s["excluded_after_fallback"] == BURST_CYCLES + 3 - 1 + round(BURST_SETTLE_S / DT)
    # the same swing after fewer than BURST_CYCLES fallbacks is the law's: it fails
    rec = _rec()
    _burst_and_swing(rec, 240, BURST_CYCLES - 1, swing)
    assert not _static_force(rec, 1.9, 15.0)["passed"]


def test_a_law_error_after_a_bursts_settle_time_still_fails() -> None:
    rec = _rec()
    _burst_and_swing(rec, 240, 2 * BURST_CYCLES, BURST_SETTLE_S + 5 * DT)
    s = _static_force(rec, 1.9, 15.0)
    assert not s["passed"] and s["max_abs_err_hat_N"] >= 0.79


def test_a_mostly_disturbed_window_fails() -> None:
    rec = _rec()
    for k in range(205, 385, 15):  # a burst: a fallback every 75 ms through the window
        _kick(rec, k, size=0.0)
    s = _static_force(rec, 1.9, 15.0)
    assert s["undisturbed_share"] < MIN_UNDISTURBED_SHARE and not s["passed"]


def test_fit_second_order_skips_a_kick() -> None:
    """A free response with a velocity kick in the middle: fitted across the kick it is biased,
    with the kick's samples left out it gives the true ω_n and ζ."""
    wn, zeta = 7.0, 0.5
    wd = wn * np.sqrt(1 - zeta**2)
    t = np.arange(400) * DT
    y = np.exp(-zeta * wn * t) * np.cos(wd * t)
    k = 60
    # from sample k on, the response restarted with an extra velocity (the kick) — same system
    tk = t[k:] - t[k]
    y[k:] += 0.3 * np.exp(-zeta * wn * tk) * np.sin(wd * tk) / wd * 20
    valid = np.ones(len(y), dtype=bool)
    valid[k : k + 2] = False
    w_fit, z_fit = fit_second_order(y, DT, valid=valid)
    assert abs(w_fit - wn) / wn < 1e-3 and abs(z_fit - zeta) / zeta < 1e-3
    w_bad, z_bad = fit_second_order(y, DT)
    assert abs(w_bad - wn) / wn > 1e-3 or abs(z_bad - zeta) / zeta > 1e-3


def _cycle(seq: int, t0: int, hops_us: list[int], met: bool):
    """CycleTiming + estimate + command for one cycle; hops: robot, r->e, est, e->c, ctrl, c->r."""
    ts = np.cumsum([0, *hops_us]) * 1000 + t0
    st = m.Stamps(meas_recv=int(ts[0]), state_pub=int(ts[1]), cmd_recv=int(ts[6]) if met else 0,
                  cmd_sent=int(ts[6]) + 50_000 if met else t0 + 4_950_000)
    tim = m.CycleTiming(seq=seq, stamps=st, deadline=4_900_000, deadline_met=met, commanding=True,
                        fallback=not met)
    est = m.ContactEstimate(seq=seq, stamps=m.Stamps(est_recv=int(ts[2]), est_pub=int(ts[3])))
    cmd = m.TorqueCommand(seq=seq, stamps=m.Stamps(ctrl_recv=int(ts[4]), cmd_pub=int(ts[5])), tau=[0.0] * 7)
    return tim, est, cmd


def test_timing_report_blames_the_overrunning_segment() -> None:
    normal = [200, 400, 500, 400, 500, 400]
    timing, ests, cmds = {}, {}, {}
    for s in range(100):
        h = list(normal)
        met = True
        if s == 40:
            h[2] = 4000  # the estimator descheduled
            met = False
        if s == 70:
            h[5] = 3500  # the hop back to the robot
            met = False
        tim, est, cmd = _cycle(s, s * 5_000_000, h, met)
        timing[s], ests[s], cmds[s] = tim, est, cmd
    r = timing_report(timing, ests, cmds)
    assert r["commanding_cycles"] == 100 and r["missed"] == 2
    assert r["missed_blame"] == {"est": 1, "ctrl->robot": 1}
    seg = r["segments_used_cycles"]
    assert seg["est"]["p50_us"] == 500 and seg["end_to_end"]["p50_us"] == 2450
    assert [c["seq"] for c in r["missed_cycles_us"]] == [40, 70]


def _natural_rec(exp) -> Recording:
    """V-A as the law would do it: during every hold x_c − x_d = F/K_p exactly."""
    from anycontact.experiments.definitions import contact_windows

    n = round(exp.duration_s / DT)
    rec = Recording.allocate(n, 7)
    rec.t[:] = np.arange(n) * DT
    rec.x_d[:] = 0.0
    rec.x_c[:] = 0.0
    K_p = float(exp.request["impedance"]["K_p"])
    for c, (t0, _, _, t_end) in zip(exp.contacts, contact_windows(exp), strict=True):
        i = (rec.t >= t0) & (rec.t <= t_end)
        F = float(c["force"]) * np.asarray(c["direction"], float)
        rec.F_true[i] = rec.F_hat[i] = F
        rec.x_c[i] = F / K_p
    return rec


def test_a_krc_command_mode_loss_is_named_not_a_silent_error() -> None:
    """Measured on the stack (real time): the KRC dropped to monitor mode for 1 s in the middle of
    V-A's last hold; back in command mode the controller re-captured x_d where the arm was, and the
    check printed a 6.9 % error with 0 fallback cycles. The check must say what happened: every
    cycle after the loss in that contact is disturbed (the window fails on its share, with the lost
    cycles counted), while the contacts before it are judged as usual."""
    from anycontact.common.robot_params import load_robot_params
    from anycontact.experiments.checks import check_natural
    from anycontact.experiments.definitions import EXPERIMENTS

    exp = EXPERIMENTS["natural-inertia"]
    params = load_robot_params("lwr4")
    rec = _natural_rec(exp)
    assert check_natural(exp, rec, params)["passed"]
    lost = (rec.t >= 12.3) & (rec.t < 13.3)
    rec.command_lost[lost] = True
    after = rec.t >= 13.3
    rec.x_d[after] += 0.07 * rec.x_c[after]  # the re-captured reference: 7 % of the push's displacement
    r = check_natural(exp, rec, params)
    last = r["pushes"][-1]
    assert not r["passed"] and not last["passed"]
    assert last["krc_command_lost_cycles"] == lost.sum() and last["undisturbed_share"] == 0.0
    assert all(p["passed"] and p["krc_command_lost_cycles"] == 0 for p in r["pushes"][:-1])


def test_static_force_after_a_command_mode_loss_is_not_judged() -> None:
    rec = _rec()
    rec.command_lost[100:140] = True
    s = _static_force(rec, 1.9, 15.0, since=0.0)
    assert not s["passed"] and s["krc_command_lost_cycles"] == 40 and s["undisturbed_share"] == 0.0
    s = _static_force(rec, 1.9, 15.0, since=0.8)  # a loss before this contact began: judged as usual
    assert s["passed"] and s["krc_command_lost_cycles"] == 0


def test_an_earlier_run_in_the_same_out_directory_is_kept_not_overwritten(tmp_path):
    """Re-running an experiment into the same --out: the earlier run directory (its recording)
    moves aside under its own time, the new run gets an empty run/ (the recorder never overwrites)."""
    from anycontact.experiments.stack import keep_earlier_run

    run = tmp_path / "run"
    assert keep_earlier_run(run) == run and not run.exists()  # first run: nothing to keep
    for n in (1, 2):
        run.mkdir()
        (run / "recording.mcap").write_bytes(b"run %d" % n)
        assert keep_earlier_run(run) == run and not run.exists()
    kept = sorted(p for p in tmp_path.iterdir() if p.name.startswith("run-"))
    assert [(p / "recording.mcap").read_bytes() for p in kept] == [b"run 1", b"run 2"]
