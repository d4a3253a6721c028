"""The checks of section V, computed from a :class:`~anycontact.experiments.inprocess.Recording`.

Each function returns a JSON-able dict: the measured figures, the expected ones, the tolerance and
``passed``. Windows are derived from the experiment's contact timing (``contact_windows``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams
from anycontact.experiments.analysis import eq13, fit_second_order, rel_err
from anycontact.experiments.definitions import Experiment, contact_windows
from anycontact.services.robot.config import RobotConfig


def _idx(rec, t0: float, t1: float) -> np.ndarray:
    return np.flatnonzero((rec.t >= t0) & (rec.t <= t1))


def _mat(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    return a * np.eye(3) if a.ndim == 0 else (np.diag(a) if a.ndim == 1 else a)


#: V-A: after a robot-fallback cycle the impedance is not in its steady state for this long [s]:
#: the kick decays with ζω_n = K_d / (2 Λ), 4 / (ζω_n) = 0.3 s for a 3 kg contact inertia (a burst
#: of 10 fallbacks shifted link 4's mean displacement by 8 % for the next 0.3 s, measured)
IMPEDANCE_SETTLE_S = 0.3
#: V-A: the steady state is the mean over the last V_A_WINDOW_S of each 3 s hold [s]
V_A_WINDOW_S = 1.0


def check_natural(exp: Experiment, rec, params: RobotParams) -> dict[str, Any]:
    """V-A: steady-state displacement under a constant push = F / K_p within 5 % (mean over the last
    V_A_WINDOW_S of the hold, cycles near a robot fallback left out)."""
    K_p = _mat(exp.request["impedance"]["K_p"])
    items = []
    for c, (t0, _, t_hold, _) in zip(exp.contacts, contact_windows(exp), strict=True):
        i_all = _idx(rec, t_hold - V_A_WINDOW_S, t_hold)
        # the law's steady state: not within IMPEDANCE_SETTLE_S of a robot-fallback cycle (stack)
        # and nothing after a KRC command-mode loss during this contact (the reference is a new one)
        dist = _disturbed(rec, i_all, IMPEDANCE_SETTLE_S, since=t0)
        i = i_all[~dist]
        share = float(len(i) / max(len(i_all), 1))
        lost = _command_lost_cycles(rec, _idx(rec, t0, t_hold))
        if not i.size:
            items.append({"link": c["link"], "t_start": t0, "undisturbed_share": 0.0,
                          "fallback_cycles": int(rec.fallback[i_all].sum()), "krc_command_lost_cycles": lost,
                          "passed": False})
            continue
        disp = np.nanmean(rec.x_c[i] - rec.x_d[i], axis=0)
        F = rec.F_true[i].mean(axis=0)
        Fh = rec.F_hat[i].mean(axis=0)
        want = np.linalg.solve(K_p, F)
        err = float(np.linalg.norm(disp - want) / np.linalg.norm(want))
        items.append({"link": c["link"], "t_start": t0, "force_true_N": F.round(4).tolist(),
                      "force_hat_N": Fh.round(4).tolist(), "displacement_m": disp.round(6).tolist(),
                      "expected_F_over_Kp_m": want.round(6).tolist(), "rel_error": round(err, 5),
                      "fallback_cycles": int(rec.fallback[i_all].sum()), "krc_command_lost_cycles": lost,
                      "undisturbed_share": round(share, 3),
                      "passed": bool(err <= 0.05 and share >= MIN_UNDISTURBED_SHARE)})
    return {"check": "steady-state displacement = F/K_p within 5 %", "tolerance": 0.05, "pushes": items,
            "passed": all(x["passed"] for x in items)}


#: V-B: samples left out of the free-response fit after a robot-fallback cycle [s]: the kick itself
#: and the robot's 40 Hz velocity filter settling (4 time constants)
FIT_SKIP_AFTER_FALLBACK_S = 0.02


def check_modified(exp: Experiment, rec, params: RobotParams) -> dict[str, Any]:
    """V-B: per-axis natural frequency and damping ratio of the free response within 10 % of eq. (13)."""
    imp = exp.request["impedance"]
    M_d, K_p, K_d = _mat(imp["M_d"]), _mat(imp["K_p"]), _mat(imp["K_d"])
    wins = contact_windows(exp)
    items = []
    dt = float(np.median(np.diff(rec.t)))
    for k, (c, (t_c, _, _, t_rel)) in enumerate(zip(exp.contacts, wins, strict=True)):
        axis = int(np.argmax(np.abs(c["direction"])))
        t_next = wins[k + 1][0] if k + 1 < len(wins) else rec.t[-1]
        i = _idx(rec, t_rel + 0.05, min(t_rel + 2.5, t_next - 0.05))
        # a robot-fallback cycle (stack only) is a 5 ms torque gap, a forcing input the second-order
        # model does not have: the fit leaves out the samples from it until FIT_SKIP_AFTER_FALLBACK_S
        # later (the response before and after is the same free system's)
        # (and everything after a KRC command-mode loss since the push began: a restarted controller)
        skip = _disturbed(rec, i, FIT_SKIP_AFTER_FALLBACK_S, since=t_c)
        wn0, z0 = eq13(K_p[axis, axis], K_d[axis, axis], M_d[axis, axis])
        item: dict[str, Any] = {"axis": "xyz"[axis], "M_d": M_d[axis, axis], "omega_n_eq13": round(wn0, 4),
                                "zeta_eq13": round(z0, 4), "fallback_cycles": int(rec.fallback[i].sum()),
                                "samples_skipped": int(skip.sum()),
                                "krc_command_lost_cycles": _command_lost_cycles(rec, _idx(rec, t_c, rec.t[i[-1]])
                                                                                if i.size else i)}
        after_loss = _after_command_loss(rec, i, t_c)
        if i.size and after_loss.mean() > 1.0 - MIN_UNDISTURBED_SHARE:  # not this push's free response
            item.update({"passed": False, "undisturbed_share": round(float(1.0 - after_loss.mean()), 3)})
            items.append(item)
            continue
        y = rec.err[i, axis]
        wn, zeta = fit_second_order(y, dt, valid=~skip)
        e_w, e_z = rel_err(wn, wn0), rel_err(zeta, z0)
        item.update({"omega_n": round(wn, 4), "zeta": round(zeta, 4), "rel_error_omega": round(e_w, 4),
                     "rel_error_zeta": round(e_z, 4), "passed": bool(e_w <= 0.10 and e_z <= 0.10)})
        items.append(item)
    return {"check": "per-axis omega_n and zeta within 10 % of eq. (13)", "tolerance": 0.10, "axes": items,
            "passed": all(x["passed"] for x in items)}


#: after a cycle in which the robot service replaced the controller's command with its deadline
#: fallback (zero added torque + joint damping for 5 ms; only on the stack backend), the contact is
#: not the controller's static contact for this long [s]: the 5 ms torque gap kicks the arm, the
#: hand's damper turns the kick into a real force transient (~0.6 N) and the residual (K_I = 50 1/s,
#: time constant 20 ms) shows it for a few time constants (measured: 1.16 N one cycle after the miss,
#: back inside 0.5 N 20 ms later, then a slower second swing of the force loop with the soft
#: hand, up to 0.45-0.5 N at 70-90 ms; measured on force-drift, 8 single misses). 0.1 s = 5
#: estimator time constants.
FALLBACK_SETTLE_S = 0.1
#: a run of at least this many consecutive robot-fallback cycles is a *burst*: from the robot service's
#: ``hold_after``-th miss on (services/robot/config.py, default 3) its level-2 fallback holds the arm in
#: joint impedance at the KRC, so for that time the contact is the robot's hold, not the law's
BURST_CYCLES = RobotConfig().hold_after
#: after a burst the static-force windows leave out this long [s] instead of FALLBACK_SETTLE_S: the
#: force law re-acquires a contact it did not control for the burst, and what follows is its own
#: closed-loop transient — the same a real LWR would show after its controller was absent that long.
#: Measured with the robot service's fallback injected on the emulator (lock-step, deterministic,
#: ``run_emulated(fallbacks=...)``): |F̂ − 15| back inside 0.5 N 0.09 / 0.145 / 0.275 s (links 5 / 6 / 3
#: of V-D) after a 6-cycle burst's end; without a burst the same windows are at 0.09-0.24 N. A burst
#: of 11 cycles took link 3 0.68 s: longer bursts still fail (and MIN_UNDISTURBED_SHARE still holds)
BURST_SETTLE_S = 0.3
#: the static bound is judged on the undisturbed cycles only if they are at least this share of the
#: window (0.5 s of the 1 s window); more disturbance than that fails the check: the loop did not
#: run as designed long enough to say anything about the law
MIN_UNDISTURBED_SHARE = 0.5


def _burst_lengths(fallback: np.ndarray) -> np.ndarray:
    """Per fallback cycle (in the order of ``np.flatnonzero(fallback)``): the length of the run of
    consecutive fallback cycles it belongs to."""
    j = np.flatnonzero(fallback)
    if not j.size:
        return np.zeros(0, dtype=int)
    starts = np.flatnonzero(np.diff(j, prepend=j[0] - 2) != 1)  # first index of every run
    lengths = np.diff(np.append(starts, j.size))
    return np.repeat(lengths, lengths)


def _disturbed(rec, i: np.ndarray, settle_s: float = FALLBACK_SETTLE_S, since: float | None = None,
               burst_settle_s: float | None = None) -> np.ndarray:
    """Mask over the cycles ``i``: a robot-fallback cycle or less than ``settle_s`` after one
    (``burst_settle_s`` instead after a burst of at least BURST_CYCLES consecutive ones, when given);
    with ``since`` (the contact's start [s]) also every cycle after a KRC command-mode loss (stack
    only) at or after ``since`` (:func:`_after_command_loss`)."""
    out = np.zeros(len(i), dtype=bool) if since is None else _after_command_loss(rec, i, since)
    fb_t = rec.t[np.flatnonzero(rec.fallback)]
    if not fb_t.size:
        return out
    settle = np.full(fb_t.size, settle_s)
    if burst_settle_s is not None:
        settle[_burst_lengths(rec.fallback) >= BURST_CYCLES] = max(settle_s, burst_settle_s)
    t = rec.t[i]
    k = np.searchsorted(fb_t, t + 1e-9, side="right") - 1  # latest fallback at or before each cycle
    kk = np.maximum(k, 0)
    return out | ((k >= 0) & (t - fb_t[kk] < settle[kk]))


def _after_command_loss(rec, i: np.ndarray, since: float) -> np.ndarray:
    """Mask over the cycles ``i``: the KRC left torque command mode at or after ``since`` [s] and at
    or before the cycle. When command mode comes back the controller restarts (a new hold, a new
    contact reference x_d captured mid-push, the force law from its free phase): what follows is not
    the contact the experiment set up, however long after the loss (measured on the stack in real
    time: a 1 s controlled stop in the middle of V-A's link-5 hold re-captured x_d 22 mm down,
    6.9 % instead of 2-3 %)."""
    lost = getattr(rec, "command_lost", None)
    if lost is None or not lost.any():
        return np.zeros(len(i), dtype=bool)
    j = np.flatnonzero(lost & (rec.t >= since - 1e-9))
    if not j.size:
        return np.zeros(len(i), dtype=bool)
    return rec.t[i] >= rec.t[j[0]] - 1e-9


def _command_lost_cycles(rec, i: np.ndarray) -> int:
    lost = getattr(rec, "command_lost", None)
    return int(lost[i].sum()) if lost is not None and i.size else 0


def _static_force(rec, t_hold: float, target: float, span: float = 1.0, tol: float = 0.5,
                  since: float | None = None) -> dict[str, Any]:
    """|F| against ``target`` over the last ``span`` s of a hold: the paper's static contact.

    The bound ``tol`` is judged on the cycles the controller's law commanded, excluding the
    FALLBACK_SETTLE_S after each robot-fallback cycle (BURST_SETTLE_S after a burst of BURST_CYCLES
    or more in a row; a fabric deadline miss, counted and reported
    here and in summary.json ``timing``) and every cycle after a KRC command-mode loss since the
    contact's start ``since``; the maximum over all cycles is reported as well
    (``max_abs_err_hat_all_N``). Without fallbacks (rigid, emulator) both are the same."""
    i = _idx(rec, t_hold - span, t_hold)
    fh = np.linalg.norm(rec.F_hat[i], axis=1)
    ft = np.linalg.norm(rec.F_true[i], axis=1)
    dist = _disturbed(rec, i, since=since, burst_settle_s=BURST_SETTLE_S)
    keep = ~dist
    share = float(keep.mean()) if i.size else 0.0
    err_h = np.abs(fh - target)
    out = {"window_s": [round(t_hold - span, 3), round(t_hold, 3)],
           "max_abs_err_hat_N": round(float(err_h[keep].max()), 4) if keep.any() else None,
           "max_abs_err_true_N": round(float(np.abs(ft[keep] - target).max()), 4) if keep.any() else None,
           "mean_hat_N": round(float(fh.mean()), 4), "mean_true_N": round(float(ft.mean()), 4),
           "fallback_cycles": int(rec.fallback[i].sum()), "excluded_after_fallback": int(dist.sum()),
           "krc_command_lost_cycles": _command_lost_cycles(rec, _idx(rec, since, t_hold) if since is not None else i),
           "undisturbed_share": round(share, 3),
           "max_abs_err_hat_all_N": round(float(err_h.max()), 4),
           "max_abs_err_true_all_N": round(float(np.abs(ft - target).max()), 4)}
    out["passed"] = bool(keep.any() and share >= MIN_UNDISTURBED_SHARE and out["max_abs_err_hat_N"] <= tol)
    return out


def _inside_box(exp: Experiment, rec, params: RobotParams) -> dict[str, Any]:
    model = LwrModel(params)
    lo, hi = np.asarray(exp.safety.box_min), np.asarray(exp.safety.box_max)
    worst = np.inf
    for k in range(len(rec.t)):
        model.update(rec.q[k], rec.qd[k])
        pts = [model.data.oMi[j].translation for j in exp.safety.guard_links]
        if np.all(np.isfinite(rec.x_true[k])):
            pts.append(rec.x_true[k])
        for p in pts:
            worst = min(worst, float(np.min(p - lo)), float(np.min(hi - p)))
    return {"min_margin_to_box_m": round(worst, 4), "inside": bool(worst >= 0.0)}


def check_drift(exp: Experiment, rec, params: RobotParams) -> dict[str, Any]:
    """V-C: regulation when pushed along Y; drift along Y when pushed along X; the guard stops it in the box."""
    (t1, _, h1, _), (t2, _, _, e2) = contact_windows(exp)
    static = _static_force(rec, h1, 15.0, since=t1)
    trip = int(np.argmax(rec.tripped)) if rec.tripped.any() else None
    t_trip = float(rec.t[trip]) if trip is not None else None
    i = _idx(rec, t2, t_trip if t_trip is not None else e2)
    vy = np.abs(rec.xd_c[i, 1])
    drift = {"max_abs_vy_mps": round(float(np.nanmax(vy)) if np.any(np.isfinite(vy)) else 0.0, 4),
             "max_abs_Fy_true_N": round(float(np.abs(rec.F_true[i, 1]).max()), 6),
             "max_abs_vx_mps": round(float(np.nanmax(np.abs(rec.xd_c[i, 0]))) if i.size else 0.0, 4)}
    drift["passed"] = bool(drift["max_abs_vy_mps"] > 0.1 and drift["max_abs_Fy_true_N"] == 0.0)
    box = _inside_box(exp, rec, params)
    guard = {"tripped": trip is not None, "t_trip_s": t_trip, "reason": rec.trip_reason, **box}
    guard["passed"] = bool(trip is not None and t_trip >= t2 and box["inside"])
    return {"check": "regulated along Y; drift along Y under an X push; guard stops it inside the box",
            "static_push_y": static, "drift": drift, "guard": guard,
            "passed": static["passed"] and drift["passed"] and guard["passed"]}


def check_compatible(exp: Experiment, rec, params: RobotParams) -> dict[str, Any]:
    """V-D: |F̂ − 15| ≤ 0.5 N static on every link; the robot follows a receding hand; re-contacts handled."""
    wins = contact_windows(exp)
    statics = []
    for c, (t_c, _, h, _) in zip(exp.contacts, wins, strict=True):
        s = {"link": c["link"], **_static_force(rec, h, 15.0, since=t_c)}
        statics.append(s)
    # the receding contact: the one with the longest release
    k = int(np.argmax([w[3] - w[2] for w in wins]))
    _, _, h, e = wins[k]
    d = np.asarray(exp.contacts[k]["direction"], float)
    d /= np.linalg.norm(d)
    i = _idx(rec, h, e - 0.3)
    fn = np.linalg.norm(rec.F_true[i], axis=1)
    x = rec.x_true[i]
    followed = float(-(x[-1] - x[0]) @ d)
    recede = {"link": exp.contacts[k]["link"], "window_s": [round(h, 3), round(e - 0.3, 3)],
              "min_force_true_N": round(float(fn.min()), 4), "followed_m": round(followed, 4),
              "hand_recedes_m": float(exp.contacts[k]["depth"])}
    recede["passed"] = bool(recede["min_force_true_N"] > 12.0 and followed > 0.5 * recede["hand_recedes_m"])
    links = sorted({int(c["link"]) for c in exp.contacts})
    handled = {"links": links, "tripped": bool(rec.tripped.any()), "trip_reason": rec.trip_reason,
               "releases": int(rec.counters.get("releases", -1))}
    handled["passed"] = bool(not handled["tripped"] and handled["releases"] >= len(exp.contacts) - 1)
    return {"check": "|F_hat - 15| <= 0.5 N static; follows a receding hand; abandon/resume on other links",
            "static": statics, "recede": recede, "resume": handled,
            "passed": all(s["passed"] for s in statics) and recede["passed"] and handled["passed"]}


CHECKS = {"natural-inertia": check_natural, "modified-inertia": check_modified,
          "force-drift": check_drift, "force-compatible": check_compatible}
