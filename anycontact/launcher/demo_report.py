"""What the demo showed, computed from the run's own data: the table per push, the timing line and
the verdict with its rules. Pure computation (no I/O but :func:`load_run`, which reads the MCAP).

Inputs are the recorded streams of the run — the estimator's :class:`ContactEstimate` (one per robot
cycle, the state it answers inside), the emulator's :class:`GroundTruth` (the true contact force and
point) and the robot's :class:`CycleTiming` — and the scenario that ran (its contacts, with t0 = the
KRC time [s] the sim bridge started it at). Every time below is KRC time [s]; forces [N] and points
[m] in the world (robot base) frame.

Per push (one scenario contact, touching from ``ts`` to ``te`` = ts + ramp + hold + release):

- **settled hold**: the last :data:`SETTLED_WINDOW_S` of the hold (half the hold if shorter), where
  the impedance has settled (V-A's window);
- **F** / **F̂**: the true force and the estimate, means over the settled hold (F̂ over its cycles
  with a valid estimate, ``force_valid``); **|F̂ − F|** the median over those cycles of the
  per-cycle error norm;
- **point error**: |p̂ − p| median over the same cycles [mm]; **point age**: median age of the
  contact point the estimator had (capture → use, ``point_age``) over the in-contact cycles after
  detection [ms];
- **detection delay**: first cycle with ``detected`` at or after the touch, minus the touch [ms];
- **displacement against F/K** (impedance mode only): the contact point's displacement from the
  controller's reference x_d = x_c(q_ref) — q_ref the configuration at the last cycle the
  controller took up the contact (the rising edge of ``acts_on_contact``, as
  :mod:`anycontact.common.control.modes` captures it), the point evaluated at q_ref and at q with
  the same link-frame point — mean over the settled hold, against K_p⁻¹ F; static equilibrium of
  eq. (28): K_p (x_c − x_d) = F for any M_d, natural inertia included;
- **valid share**: of the cycles the human touches the link (ground truth) from the push's first
  detection on, the share with ``force_valid`` (the estimate may be acted on).

The rules (:func:`evaluate`), each reported with its figure and limit; the verdict fails when any
applicable one fails and names them.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from anycontact.common import messages as m

#: [s] the settled part of a hold: its last second (V-A's window, anycontact.experiments.checks)
SETTLED_WINDOW_S = 1.0
#: rule limits (issue 15, on this machine kind)
MAX_MISS_SHARE = 0.01
MIN_VALID_SHARE = 0.95
MAX_FORCE_ERROR_N = 0.5
#: a push counts as recorded when the recording holds this share of its cycles' estimates
MIN_RECORDED_SHARE = 0.9
#: [s] ground truth matched to an estimate must be at most this far from the estimate's cycle
GT_MATCH_S = 0.0075


@dataclass(frozen=True)
class Push:
    """One contact of the scenario that ran, KRC times [s]."""

    index: int
    link: int
    t_touch: float
    ramp_s: float
    hold_s: float
    release_s: float
    force: float = 0.0  # [N] the scenario's nominal peak (force profile), 0 for a spring hand
    profile: str = "force"

    @property
    def t_hold(self) -> float:
        return self.t_touch + self.ramp_s

    @property
    def t_hold_end(self) -> float:
        return self.t_touch + self.ramp_s + self.hold_s

    @property
    def t_end(self) -> float:
        return self.t_hold_end + self.release_s

    def settled_window(self) -> tuple[float, float]:
        w = min(SETTLED_WINDOW_S, 0.5 * self.hold_s)
        return self.t_hold_end - w, self.t_hold_end


def pushes_from_scenario(contacts: Iterable[dict[str, Any]], t0: float) -> list[Push]:
    """The scenario's contacts (the sim bridge's answer, times relative to t0) as :class:`Push`."""
    out = []
    for k, c in enumerate(sorted(contacts, key=lambda c: float(c["t_start"]))):
        out.append(Push(index=k + 1, link=int(c["link"]), t_touch=t0 + float(c["t_start"]),
                        ramp_s=float(c.get("ramp_s", 0.3)), hold_s=float(c.get("hold_s", 2.0)),
                        release_s=float(c.get("release_s", 0.3)), force=float(c.get("force", 0.0)),
                        profile=str(c.get("profile", "force"))))
    return out


@dataclass
class RunData:
    """The recorded streams as arrays, sorted by time (estimates by KRC time)."""

    est_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [s] state.krc_time
    est_seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    detected: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # force_valid
    acts: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # the controller takes it up
    link: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    F_hat: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    p_world: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    p_link: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    point_age: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [s]
    point_status: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    gt_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [s] GroundTruth.time
    gt_link: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # 0 = nobody touches
    gt_F: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    gt_p: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    tm_seq: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    tm_commanding: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    tm_met: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    tm_e2e_us: np.ndarray = field(default_factory=lambda: np.zeros(0))  # cmd_sent − meas_recv, NaN if none
    tm_deadline_us: float = 0.0

    @classmethod
    def from_messages(cls, estimates: Iterable[m.ContactEstimate], truths: Iterable[m.GroundTruth],
                      timings: Iterable[m.CycleTiming]) -> RunData:
        from anycontact.common.pipeline import acts_on_contact

        ests = sorted(estimates, key=lambda e: (e.state.krc_time, e.seq))
        gts = sorted(truths, key=lambda g: g.time)
        tms = sorted(timings, key=lambda t: t.seq)
        d = cls()
        d.est_t = np.array([e.state.krc_time for e in ests], float)
        d.est_seq = np.array([e.seq for e in ests], np.int64)
        d.detected = np.array([e.detected for e in ests], bool)
        d.valid = np.array([e.force_valid for e in ests], bool)
        d.acts = np.array([acts_on_contact(e.detected, e.force_valid, e.link) for e in ests], bool)
        d.link = np.array([e.link for e in ests], np.int64)
        d.F_hat = np.array([e.F_hat for e in ests], float).reshape(-1, 3)
        d.p_world = np.array([e.point_world for e in ests], float).reshape(-1, 3)
        d.p_link = np.array([e.point_link for e in ests], float).reshape(-1, 3)
        d.point_age = np.array([e.point_age for e in ests], float)
        d.point_status = np.array([e.point_status for e in ests], np.int64)
        d.q = np.array([e.state.q for e in ests], float).reshape(-1, 7)
        d.gt_t = np.array([g.time for g in gts], float)
        d.gt_link = np.array([g.contacts[0].link if g.contacts else 0 for g in gts], np.int64)
        d.gt_F = np.array([g.contacts[0].force_world if g.contacts else (0.0, 0.0, 0.0) for g in gts],
                          float).reshape(-1, 3)
        d.gt_p = np.array([g.contacts[0].point_world if g.contacts else (np.nan,) * 3 for g in gts],
                          float).reshape(-1, 3)
        d.tm_seq = np.array([t.seq for t in tms], np.int64)
        d.tm_commanding = np.array([t.commanding for t in tms], bool)
        d.tm_met = np.array([t.deadline_met for t in tms], bool)
        d.tm_e2e_us = np.array([(t.stamps.cmd_sent - t.stamps.meas_recv) / 1e3
                                if t.stamps.cmd_sent and t.stamps.meas_recv else np.nan for t in tms], float)
        d.tm_deadline_us = float(tms[0].deadline) / 1e3 if tms else 0.0
        return d

    def truth_at_estimates(self) -> np.ndarray:
        """Index into the ground truth per estimate (latest sample at or before its cycle), −1 when
        there is none within :data:`GT_MATCH_S`."""
        if not self.gt_t.size:
            return np.full(len(self.est_t), -1, np.int64)
        j = np.searchsorted(self.gt_t, self.est_t + 1e-6, side="right") - 1
        ok = (j >= 0) & (np.abs(self.est_t - self.gt_t[np.clip(j, 0, None)]) <= GT_MATCH_S)
        return np.where(ok, j, -1)


#: point_world(q [rad] (7,), link 1..7, point in the link frame [m] (3,)) -> world position [m] (3,)
PointKinematics = Callable[[np.ndarray, int, np.ndarray], np.ndarray]


def model_kinematics(params: Any) -> PointKinematics:
    """:data:`PointKinematics` from the project's Pinocchio model (the controller's own) of ``params``: a
    RobotParams or the name of a robot parameter file (the profile's ``robot_params``)."""
    from anycontact.common.lwr_model import LwrModel
    from anycontact.common.robot_params import load_robot_params

    model = LwrModel(load_robot_params(params) if isinstance(params, str) else params)

    def point(q: np.ndarray, link: int, p_link: np.ndarray) -> np.ndarray:
        H = model.link_poses(q)[int(link) - 1]
        return H[:3, :3] @ np.asarray(p_link, float) + H[:3, 3]

    return point


def _r(x: float | None, nd: int = 3) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), nd)


def push_row(d: RunData, p: Push, gt_idx: np.ndarray, K_p: np.ndarray | None,
             kin: PointKinematics | None, period_s: float) -> dict[str, Any]:
    """The table's row for one push (module docstring), JSON-able; None where nothing was measured."""
    win = (d.est_t >= p.t_touch - 1e-9) & (d.est_t <= p.t_end + 1e-9)
    expected = max(1, round((p.t_end - p.t_touch) / period_s))
    has_gt = gt_idx >= 0
    touching = np.zeros(len(d.est_t), bool)
    touching[has_gt] = d.gt_link[gt_idx[has_gt]] == p.link
    gt_seen = bool((touching & win).any())
    row: dict[str, Any] = {"push": p.index, "link": p.link, "t_touch": round(p.t_touch, 3),
                           "window_s": [round(p.t_touch, 3), round(p.t_end, 3)],
                           "recorded_cycles": int(win.sum()), "expected_cycles": int(expected),
                           "recorded": bool(win.sum() >= MIN_RECORDED_SHARE * expected and gt_seen)}
    det = np.flatnonzero(win & d.detected)
    row["detected"] = bool(det.size)
    row["detection_delay_ms"] = _r(1e3 * (d.est_t[det[0]] - p.t_touch), 1) if det.size else None
    after = np.zeros(len(d.est_t), bool)
    if det.size:
        after[det[0]:] = True
    in_contact = win & after & touching
    row["in_contact_cycles_after_detection"] = int(in_contact.sum())
    row["valid_cycles"] = int((in_contact & d.valid).sum())
    row["valid_share"] = _r(row["valid_cycles"] / row["in_contact_cycles_after_detection"], 4) \
        if row["in_contact_cycles_after_detection"] else None
    has_point = (d.point_status == m.POINT_OK) | (d.point_status == m.POINT_STALE)
    ages = d.point_age[in_contact & has_point]
    row["point_age_ms"] = _r(1e3 * float(np.median(ages)), 1) if ages.size else None
    row["point_age_p95_ms"] = _r(1e3 * float(np.percentile(ages, 95)), 1) if ages.size else None
    a, b = p.settled_window()
    settled = (d.est_t >= a - 1e-9) & (d.est_t <= b + 1e-9) & touching
    row["settled_window_s"] = [round(a, 3), round(b, 3)]
    row["settled_cycles"] = int(settled.sum())
    sv = np.flatnonzero(settled & d.valid)
    row["settled_valid_cycles"] = int(sv.size)
    F_true = d.gt_F[gt_idx[settled]] if settled.any() else np.zeros((0, 3))
    row["F_true_N"] = np.round(F_true.mean(axis=0), 3).tolist() if F_true.size else None
    row["F_true_norm_N"] = _r(float(np.linalg.norm(F_true.mean(axis=0))), 3) if F_true.size else None
    for key in ("F_hat_N", "F_hat_norm_N", "force_error_median_N", "force_error_of_mean_N", "point_error_mm",
                "right_link_share"):
        row[key] = None
    if sv.size:
        Fh, Ft = d.F_hat[sv], d.gt_F[gt_idx[sv]]
        row["F_hat_N"] = np.round(Fh.mean(axis=0), 3).tolist()
        row["F_hat_norm_N"] = _r(float(np.linalg.norm(Fh.mean(axis=0))), 3)
        row["force_error_median_N"] = _r(float(np.median(np.linalg.norm(Fh - Ft, axis=1))), 3)
        row["force_error_of_mean_N"] = _r(float(np.linalg.norm(Fh.mean(axis=0) - Ft.mean(axis=0))), 3)
        pe = np.linalg.norm(d.p_world[sv] - d.gt_p[gt_idx[sv]], axis=1)
        row["point_error_mm"] = _r(1e3 * float(np.nanmedian(pe)), 2) if np.isfinite(pe).any() else None
        row["right_link_share"] = _r(float(np.mean(d.link[sv] == p.link)), 3)
    row.update(_displacement(d, p, settled, gt_idx, K_p, kin))
    return row


def _displacement(d: RunData, p: Push, settled: np.ndarray, gt_idx: np.ndarray, K_p: np.ndarray | None,
                  kin: PointKinematics | None) -> dict[str, Any]:
    out: dict[str, Any] = {"displacement_mm": None, "F_over_K_mm": None, "displacement_rel_error": None}
    if K_p is None or kin is None:
        return out
    i_push = np.flatnonzero((d.est_t >= p.t_touch - 1e-9) & (d.est_t <= p.t_end + 1e-9))
    if not i_push.size:
        return out
    acts = d.acts[i_push]
    rising = i_push[np.flatnonzero(acts & ~np.r_[False, acts[:-1]])]  # the controller's captures
    disp = []
    for i in np.flatnonzero(settled & d.acts):
        k = np.searchsorted(rising, i, side="right") - 1
        if k < 0:
            continue
        ref = rising[k]
        x = kin(d.q[i], int(d.link[i]), d.p_link[i])
        x_d = kin(d.q[ref], int(d.link[i]), d.p_link[i])
        disp.append(x - x_d)
    if not disp:
        return out
    dx = np.mean(disp, axis=0)
    F = d.gt_F[gt_idx[settled]].mean(axis=0)
    want = np.linalg.solve(K_p, F)
    out["displacement_mm"] = np.round(1e3 * dx, 2).tolist()
    out["F_over_K_mm"] = np.round(1e3 * want, 2).tolist()
    out["displacement_norm_mm"] = _r(1e3 * float(np.linalg.norm(dx)), 2)
    out["F_over_K_norm_mm"] = _r(1e3 * float(np.linalg.norm(want)), 2)
    nw = float(np.linalg.norm(want))
    out["displacement_rel_error"] = _r(float(np.linalg.norm(dx - want)) / nw, 4) if nw > 0 else None
    return out


def timing_summary(d: RunData, t_from: float, t_to: float) -> dict[str, Any]:
    """The timing line over the run's window [t_from, t_to] (KRC time, mapped to cycles through the
    estimates' seq): commanding cycles, misses (a command expected and not used), end-to-end
    (measurement in → command sent) p50/p99/p99.9 over the cycles whose command was used [µs]."""
    in_win = (d.est_t >= t_from) & (d.est_t <= t_to)
    if in_win.any() and d.tm_seq.size:
        lo, hi = int(d.est_seq[in_win].min()), int(d.est_seq[in_win].max())
        sel = (d.tm_seq >= lo) & (d.tm_seq <= hi)
    else:
        sel = np.zeros(len(d.tm_seq), bool)
    cmd = sel & d.tm_commanding
    out: dict[str, Any] = {"cycles": int(sel.sum()), "commanding_cycles": int(cmd.sum()),
                           "misses": int((cmd & ~d.tm_met).sum()), "deadline_us": round(d.tm_deadline_us, 1)}
    out["miss_share"] = _r(out["misses"] / out["commanding_cycles"], 5) if out["commanding_cycles"] else None
    e2e = d.tm_e2e_us[cmd & d.tm_met]
    e2e = e2e[np.isfinite(e2e)]
    for p in (50.0, 99.0, 99.9):
        out[f"e2e_p{p:g}_us"] = _r(float(np.percentile(e2e, p)), 1) if e2e.size else None
    return out


@dataclass
class Rule:
    """One pass rule: ``passed`` None = not applicable in this run (says why in ``figure``)."""

    name: str
    text: str
    figure: str
    passed: bool | None

    def as_dict(self) -> dict[str, Any]:
        return {"rule": self.name, "text": self.text, "figure": self.figure, "passed": self.passed}


def evaluate(rows: list[dict[str, Any]], timing: dict[str, Any], services: dict[str, dict[str, Any]],
             *, barrier: dict[str, Any] | None = None, estimates: bool = True,
             recording: bool = True) -> list[Rule]:
    """The demo's rules over its figures (see :func:`push_row`, :func:`timing_summary`).

    ``services``: per started service ``{"alive_at_end": bool, "restarts": int, "state": str}``;
    ``barrier``: ``{"ok": bool, "waiting": str, "scenario": str}`` of the readiness barrier (None: the
    profile has no scenario to hold); ``estimates``: the profile runs an estimator (else the push
    rules do not apply); ``recording``: a recording was read.
    """
    rules: list[Rule] = []
    bad = [f"{n} ({s.get('state')}, restarts {s.get('restarts', 0)})" for n, s in services.items()
           if not s.get("alive_at_end") or s.get("restarts", 0)]
    rules.append(Rule("services", "every service alive at the end, none restarted",
                      f"{len(services) - len(bad)} of {len(services)} ok" + (f"; not: {', '.join(bad)}" if bad else ""),
                      bool(services) and not bad))
    if barrier is not None:
        rules.append(Rule("barrier", "every service ready before the scenario started",
                          barrier.get("figure", ""), bool(barrier.get("ok"))))
    n, k = timing.get("commanding_cycles", 0), timing.get("misses", 0)
    rules.append(Rule("misses", f"deadline misses <= {100 * MAX_MISS_SHARE:g} % of the commanding cycles",
                      f"{k} of {n} ({100 * k / n:.2f} %)" if n else "no commanding cycle",
                      bool(n) and k <= MAX_MISS_SHARE * n))
    if not rows or not estimates:
        why = "no scenario" if not rows else "no estimator in this profile"
        for name in ("pushes", "F_hat valid", "|F_hat - F|"):
            rules.append(Rule(name, "", f"not applicable: {why}", None))
        return rules
    if not recording:
        for name in ("pushes", "F_hat valid", "|F_hat - F|"):
            rules.append(Rule(name, "", "no recording of this run", False))
        return rules
    missing = [f"#{r['push']} link {r['link']} ({'not detected' if r['recorded'] else 'not recorded'})"
               for r in rows if not (r["recorded"] and r["detected"])]
    fig = f"{len(rows) - len(missing)} of {len(rows)}" + (f"; failed: {', '.join(missing)}" if missing else "")
    rules.append(Rule("pushes", "every push of the scenario recorded and detected", fig, not missing))
    n_in = sum(r["in_contact_cycles_after_detection"] for r in rows)
    n_ok = sum(r["valid_cycles"] for r in rows)
    share = n_ok / n_in if n_in else 0.0
    rules.append(Rule("F_hat valid", f"F_hat valid on >= {100 * MIN_VALID_SHARE:g} % of the in-contact cycles "
                      "after detection", f"{100 * share:.1f} % of {n_in}", bool(n_in) and share >= MIN_VALID_SHARE))
    errs = [(r["push"], r["link"], r["force_error_median_N"]) for r in rows]
    over = [f"#{p} link {lk}: {'no valid estimate' if e is None else f'{e:.2f} N'}" for p, lk, e in errs
            if e is None or e > MAX_FORCE_ERROR_N]
    worst = max((e for _, _, e in errs if e is not None), default=None)
    rules.append(Rule("|F_hat - F|", f"median |F_hat - F| <= {MAX_FORCE_ERROR_N:g} N over each push's settled hold",
                      (f"worst {worst:.2f} N" if worst is not None else "no valid estimate")
                      + (f"; over: {', '.join(over)}" if over else ""), not over))
    return rules


def verdict(rules: list[Rule]) -> tuple[bool, list[str]]:
    """(passed, names of the failed rules): passed when no applicable rule failed."""
    failed = [r.name for r in rules if r.passed is False]
    return not failed, failed


# ------------------------------------------------------------------------------------ text
def _f(x: Any, fmt: str, none: str = "-") -> str:
    return none if x is None else format(x, fmt)


def format_table(rows: list[dict[str, Any]], impedance: bool) -> str:
    """The per-push table as text (one line per push)."""
    head = (f"{'push':>4} {'link':>4} {'|F| [N]':>8} {'|F^| [N]':>8} {'|F^-F|':>7} {'pt err':>7} {'pt age':>7} "
            f"{'det':>6} {'valid':>6}")
    head += f" {'disp':>6} {'F/K':>6} {'err':>6}" if impedance else ""
    unit = f"{'':>4} {'':>4} {'true':>8} {'settled':>8} {'[N]':>7} {'[mm]':>7} {'[ms]':>7} {'[ms]':>6} {'[%]':>6}"
    unit += f" {'[mm]':>6} {'[mm]':>6} {'[%]':>6}" if impedance else ""
    lines = [head, unit]
    for r in rows:
        line = (f"{r['push']:>4} {r['link']:>4} {_f(r['F_true_norm_N'], '8.2f'):>8} {_f(r['F_hat_norm_N'], '8.2f'):>8} "
                f"{_f(r['force_error_median_N'], '7.2f'):>7} {_f(r['point_error_mm'], '7.1f'):>7} "
                f"{_f(r['point_age_ms'], '7.0f'):>7} {_f(r['detection_delay_ms'], '6.0f'):>6} "
                f"{_f(None if r['valid_share'] is None else 100 * r['valid_share'], '6.1f'):>6}")
        if impedance:
            rel = r.get("displacement_rel_error")
            line += (f" {_f(r.get('displacement_norm_mm'), '6.1f'):>6} {_f(r.get('F_over_K_norm_mm'), '6.1f'):>6} "
                     f"{_f(None if rel is None else 100 * rel, '6.1f'):>6}")
        if not r["recorded"]:
            line += "  NOT RECORDED"
        elif not r["detected"]:
            line += "  NOT DETECTED"
        lines.append(line)
    return "\n".join(lines)


def format_timing(t: dict[str, Any]) -> str:
    e = "/".join(_f(t.get(f"e2e_p{p}_us"), ".0f") for p in ("50", "99", "99.9"))
    share = t.get("miss_share")
    return (f"timing: {t['commanding_cycles']} commanding cycles, {t['misses']} deadline misses "
            f"({_f(None if share is None else 100 * share, '.2f')} %), end-to-end p50/p99/p99.9 {e} us "
            f"(deadline {t['deadline_us']:.0f} us after the measurement)")


def format_rules(rules: list[Rule]) -> str:
    lines = ["rules:"]
    for r in rules:
        mark = {True: "pass", False: "FAIL", None: "n/a "}[r.passed]
        lines.append(f"  [{mark}] {r.name:<12} {r.text}{': ' if r.text else ''}{r.figure}")
    ok, failed = verdict(rules)
    lines.append("verdict: PASSED" if ok else f"verdict: FAILED ({', '.join(failed)})")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ reading
def load_run(path: str | Path, topics: Any) -> tuple[RunData, dict[str, Any]]:
    """The run's streams from its MCAP recording (estimate, ground truth, timing) and what the file
    says about itself (``complete``, ``truncated_reason``)."""
    import msgspec

    from anycontact.common.recording.mcap_log import LogContents, read_log

    want = {topics.estimate: m.ContactEstimate, topics.ground_truth: m.GroundTruth, topics.timing: m.CycleTiming}
    decs = {k: msgspec.json.Decoder(t) for k, t in want.items()}
    got: dict[str, list] = {k: [] for k in want}
    contents = LogContents()
    bad = 0
    for r in read_log(path, contents):
        dec = decs.get(r.topic)
        if dec is None:
            continue
        try:
            got[r.topic].append(dec.decode(r.data))
        except (msgspec.DecodeError, msgspec.ValidationError):
            bad += 1
    data = RunData.from_messages(got[topics.estimate], got[topics.ground_truth], got[topics.timing])
    info = {"complete": contents.complete, "truncated_reason": contents.truncated_reason, "undecodable": bad,
            "estimates": len(got[topics.estimate]), "ground_truth": len(got[topics.ground_truth]),
            "timing": len(got[topics.timing])}
    return data, info
