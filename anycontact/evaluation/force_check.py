"""The estimator's force accuracy table repeated end to end with perception's contact point.

One emulator run (monitor mode: the KRC holds ``Q0``) through a series of static pushes; two
:class:`~anycontact.common.estimation.estimator.ContactEstimator` instances read the same measurements:

* ``truth``: fed the emulator's ground-truth contact point every 6 cycles (the estimator's own
  table, tests/test_estimator_emulator.py);
* ``perception``: fed what :class:`~anycontact.common.perception.localizer.ContactLocalizer` finds in the
  kinect-sim depth frame of the emulator's true state (robot, hand, forearm), rendered every 6
  cycles (30 Hz); the point reaches the estimator ``latency_cycles`` after the capture and carries
  the capture stamp (the deployed data path, without the processes).

Per push the table gives |F̂ − F_obs| (F_obs: the true force projected on the directions the
estimator reports observable; rank 3 for every push chosen here, so F_obs = F) averaged over the
last 0.3 s of the hold, for both point sources side by side, with perception's point error and
right-link rate over the same window.

Choosing the pushes (:func:`select_pushes`): candidates are links 4-7 x six world directions at
``Q0``; a push is kept when (1) the estimator can observe its force: the contact Jacobian J_c (3x7)
has rank 3 with its smallest singular value at least ``sigma_margin`` times the estimator's
``sigma_min``, (2) the camera can see it: the hand covers at least ``min_hand_pixels`` of the
image (ray-cast through the kinect-sim scene, ground truth) and the contact normal faces the camera,
and (3) the touched link is defined: the hand and forearm stay ``min_clearance_m`` clear of every
other link. A push the camera cannot see or cannot attribute to one link has no perception point
to test; one the estimator cannot observe has no force to compare.

Units: N, m, s; world = robot base frame.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams

Q0 = tuple(np.radians([10, 45, 10, -80, 20, 60, 10]))  # the estimator table's pose
#: candidate push directions (world; normalised by the scenario loader): the estimator table's six,
#: and four diagonals with a +x part (the hand comes from the camera's side, -x)
DIRECTIONS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1),
              (1, 1, 0), (1, -1, 0), (1, 0, 1), (1, 0, -1))
AXIAL_FRACTIONS = (0.5, 0.3, 0.7)  # where along the capsule the hand may touch (first that works)
MAGNITUDES = (10.0, 20.0, 30.0)
PERIOD = 0.005
FRAME_EVERY = 6  # cycles between depth frames (30 Hz)
RAMP, HOLD, RELEASE, GAP = 0.01, 0.7, 0.05, 0.34  # [s] as the estimator's table
WINDOW_S = 0.3  # [s] the end of the hold that is scored
QD_CUTOFF_HZ = 40.0


@dataclass
class Candidate:
    """One candidate push and the figures that decided whether it was kept."""

    link: int
    direction: tuple[int, int, int]
    s: float  # axial fraction of the touched capsule (hal/sim/human.py ContactSpec.s)
    sigma_min_m: float  # smallest singular value of J_c at the contact point [m]
    hand_pixels: int  # kinect-sim pixels that see the hand
    facing: float  # cos(contact normal, direction to the camera)
    clearance_m: float  # hand/forearm to the nearest other link [m]
    kept: bool = False
    reason: str = ""


def _candidate(params: RobotParams, model: LwrModel, sim, vis, link: int, d: tuple[int, int, int], s: float,
               est_sigma_min: float, sigma_margin: float, min_hand_pixels: int, min_clearance_m: float,
               min_facing: float) -> Candidate:
    from anycontact.evaluation.localisation import quat_z_to
    from anycontact.hal.sim.human import (
        ContactSpec,
        check_contact,
        forearm_segment,
        hand_centre,
        link_poses_at,
        surface_geometry,
    )
    from anycontact.services.cameras.kinect_sim import pose7

    spec = ContactSpec.from_dict({"link": link, "t_start": 1.0, "direction": list(d), "s": s})
    poses = link_poses_at(params, np.asarray(Q0))
    check = check_contact(params, spec, poses)
    R, o = poses[link]
    p_link, n_link = surface_geometry(params, spec, R)
    pw, nw = R @ p_link + o, R @ n_link
    J = model.point_jacobian(link, p_link)  # model.update(Q0) done by select_pushes
    sigma = np.linalg.svd(J, compute_uv=False)
    hand = hand_centre(pw, nw)
    dv = spec.direction
    sim.set_state(np.asarray(Q0), pose7(hand), pose7(forearm_segment(hand, dv)[0], quat_z_to(-dv)))
    to_cam = np.asarray(sim.T_world_cam[:3, 3]) - pw
    c = Candidate(
        link=link, direction=tuple(int(x) for x in d), s=s, sigma_min_m=float(sigma.min()),
        hand_pixels=vis.hand_pixels(), facing=float(nw @ to_cam / np.linalg.norm(to_cam)),
        clearance_m=float(min(check.hand_other, check.forearm_other)),
    )
    problems = check.problems()
    if problems:
        c.reason = "scenario geometry: " + "; ".join(problems)
    elif c.sigma_min_m < sigma_margin * est_sigma_min:
        c.reason = f"estimator: sigma_min {c.sigma_min_m:.3f} m < {sigma_margin:g} x {est_sigma_min:g}"
    elif c.hand_pixels < min_hand_pixels:
        c.reason = f"camera: hand covers {c.hand_pixels} px < {min_hand_pixels}"
    elif c.facing < min_facing:
        c.reason = f"camera: contact faces away (cos {c.facing:.2f})"
    elif c.clearance_m < min_clearance_m:
        c.reason = f"ambiguous: human {1000 * c.clearance_m:.0f} mm from another link"
    else:
        c.kept = True
    return c


#: a kept push's σ_min of J_c is at least this times the estimator's sigma_min (1.4 x 7 cm ≈ 10 cm,
#: the absolute margin this check had with the earlier 5 cm rule)
SIGMA_MARGIN = 1.4


def select_pushes(params: RobotParams, sim, *, links=(4, 5, 6, 7), sigma_margin: float = SIGMA_MARGIN,
                  min_hand_pixels: int = 300, min_clearance_m: float = 0.02,
                  min_facing: float = 0.2) -> list[Candidate]:
    """Every candidate (link x direction) with its figures; ``kept`` marks the chosen pushes."""
    from anycontact.common.estimation.estimator import EstimatorConfig
    from anycontact.evaluation.localisation import HandVisibility

    model = LwrModel(params)
    model.update(np.asarray(Q0), np.zeros(7))
    vis = HandVisibility(sim)
    est_sigma_min = EstimatorConfig().force.sigma_min
    out = []
    for link in links:
        for d in DIRECTIONS:
            tried = [_candidate(params, model, sim, vis, link, d, s, est_sigma_min, sigma_margin, min_hand_pixels,
                                min_clearance_m, min_facing) for s in AXIAL_FRACTIONS]
            out.append(next((c for c in tried if c.kept), tried[0]))
    return out


@dataclass
class PushRow:
    """One push of the table: both point sources side by side (forces in N, points in m)."""

    link: int
    direction: tuple[float, float, float]  # unit vector
    force_n: float
    truth_force_error_n: float
    truth_rank: int
    perception_force_error_n: float
    perception_rank: int
    perception_point_error_m: float  # median over the window (perception's point vs the true one)
    perception_right_link: float  # fraction of the window's cycles with perception's point on the pushed link
    perception_point_age_s: float  # median age of the point the estimator used in the window
    detection_delay_s: float  # from the residual (the same for both: the point does not enter detection)
    released: bool  # no detection in the gap after the push


@dataclass
class ForceTable:
    rows: list[PushRow] = field(default_factory=list)
    candidates: list[Candidate] = field(default_factory=list)
    frames: int = 0
    frames_with_contact: int = 0
    localise_ms: list[float] = field(default_factory=list)

    def to_json(self) -> dict:
        err_t = [r.truth_force_error_n for r in self.rows]
        err_p = [r.perception_force_error_n for r in self.rows]
        return {
            "q0_deg": list(np.degrees(Q0)),
            "rows": [asdict(r) for r in self.rows],
            "candidates": [asdict(c) for c in self.candidates],
            "summary": {
                "pushes": len(self.rows),
                "truth_force_error_max_n": float(np.max(err_t)) if err_t else float("nan"),
                "perception_force_error_max_n": float(np.nanmax(err_p)) if err_p else float("nan"),
                "perception_force_error_median_n": float(np.nanmedian(err_p)) if err_p else float("nan"),
                "frames": self.frames,
                "frames_with_contact": self.frames_with_contact,
                "localise_ms_p50": float(np.median(self.localise_ms)) if self.localise_ms else float("nan"),
            },
        }


def format_direction(d) -> str:
    return "(" + ",".join("0" if abs(x) < 1e-9 else f"{x:+.2f}".replace(".00", "") for x in d) + ")"


def format_table(table: ForceTable) -> str:
    lines = ["link  dir               |F| N   truth |F̂-F| N  rank   perception |F̂-F| N  rank  point err mm"
             "  right link  age ms  delay ms  released"]
    for r in table.rows:
        lines.append(
            f"{r.link:4d}  {format_direction(r.direction):17s} {r.force_n:5.1f}"
            f"  {r.truth_force_error_n:14.3f}  {r.truth_rank:4d}"
            f"  {r.perception_force_error_n:19.3f}  {r.perception_rank:4d}"
            f"  {1000 * r.perception_point_error_m:12.1f}  {r.perception_right_link:10.2f}"
            f"  {1000 * r.perception_point_age_s:6.0f}  {1000 * r.detection_delay_s:8.0f}  {r.released!s}"
        )
    return "\n".join(lines)


def run_force_table(params: RobotParams, pushes: list[tuple[int, tuple[int, int, int], float, float]], sim,
                    *, latency_cycles: int = 2, seed: int = 11) -> ForceTable:
    """Run the emulator through ``pushes`` (link, direction, axial fraction s, |F| [N]); fill the table."""
    from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint
    from anycontact.common.estimation.velocity import VelocityFilter
    from anycontact.common.perception.localizer import ContactLocalizer, PerceptionConfig
    from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
    from anycontact.hal.sim.human import Scenario
    from anycontact.services.cameras.kinect_sim import pose7

    t0 = 0.5
    step = RAMP + HOLD + RELEASE + GAP
    sc = Scenario.from_dict({"name": "perception_force_table", "contact": [
        {"link": link, "t_start": t0 + i * step, "direction": list(d), "s": s, "profile": "force", "force": f,
         "ramp_s": RAMP, "hold_s": HOLD, "release_s": RELEASE, "approach_s": 0.1}
        for i, (link, d, s, f) in enumerate(pushes)]})
    emu = LwrEmulator(EmulatorConfig(q0=Q0, seed=seed), params)
    emu.set_scenario(sc)
    est_truth, est_perc = ContactEstimator(params), ContactEstimator(params)
    vf = VelocityFilter(PERIOD, QD_CUTOFF_HZ)
    loc = ContactLocalizer(params, sim.intrinsics, sim.T_world_cam, PerceptionConfig())
    table = ForceTable()
    n = round((sc.contacts[-1].t_end + 0.3) / PERIOD)
    t_start = emu.measurement.timestamp
    pending: list[tuple[int, list]] = []
    keys = ("t", "f_truth", "f_perc", "rank_truth", "rank_perc", "basis_truth", "basis_perc", "detected",
            "perc_link", "perc_err", "perc_age", "gt_link")
    rec: dict[str, list] = {k: [] for k in keys}
    q = np.zeros(7)
    for k in range(n):
        m = emu.step(None, None)
        now_ns = round(m.timestamp * 1e9)
        gt = emu.ground_truth()
        q[:] = m.msr_jnt_pos
        if k == 0:  # nobody in view yet (the first push starts at 0.5 s): learn the background
            loc.learn_background([sim.render(q).depth_mm for _ in range(5)], [q.copy()] * 5)
        if k % FRAME_EVERY == 0:
            est_truth.set_contact_points([ContactPoint(c.link, c.point_link, now_ns) for c in gt.contacts])
            frame = sim.render(gt.q, pose7(gt.hand_pos, gt.hand_quat), pose7(gt.forearm_pos, gt.forearm_quat))
            res = loc.process(frame.depth_mm, q)
            table.localise_ms.append(res.elapsed_ns / 1e6)
            if gt.contacts:
                table.frames += 1
                table.frames_with_contact += int(bool(res.contacts))
            pending.append((k + latency_cycles, [ContactPoint(c.link, c.point_link.copy(), now_ns)
                                                 for c in res.contacts]))
        if pending and pending[0][0] == k:
            est_perc.set_contact_points(pending.pop(0)[1])
        qd = vf.update(q)
        o_t = est_truth.step(m.timestamp, now_ns, q, qd, m.msr_jnt_trq)
        rec["f_truth"].append(o_t.force[0].copy() if o_t.force_valid else np.full(3, np.nan))
        rec["rank_truth"].append(o_t.rank)
        rec["basis_truth"].append(o_t.basis[:3, :3].copy())
        rec["detected"].append(o_t.detected)
        o_p = est_perc.step(m.timestamp, now_ns, q, qd, m.msr_jnt_trq)
        rec["f_perc"].append(o_p.force[0].copy() if o_p.force_valid else np.full(3, np.nan))
        rec["rank_perc"].append(o_p.rank)
        rec["basis_perc"].append(o_p.basis[:3, :3].copy())
        rec["perc_link"].append(int(o_p.link[0]) if o_p.n_contacts else 0)
        rec["perc_age"].append(o_p.point_age_s if o_p.n_contacts else np.nan)
        pw = o_p.point_world[0] if o_p.n_contacts else np.full(3, np.nan)
        rec["perc_err"].append(float(np.linalg.norm(pw - gt.contacts[0].point_world)) if gt.contacts else np.nan)
        rec["gt_link"].append(gt.contacts[0].link if gt.contacts else 0)
        rec["t"].append(m.timestamp - t_start)
    a = {k: np.asarray(v) for k, v in rec.items()}
    for c in sc.contacts:
        t_hold_end = c.t_start + c.ramp_s + c.hold_s
        win = (a["t"] > t_hold_end - WINDOW_S) & (a["t"] <= t_hold_end)
        last = np.nonzero(win)[0][-1]
        f_true = c.force * c.direction

        def err(f: np.ndarray, rank: np.ndarray, basis: np.ndarray, f_true=f_true, last=last, win=win) -> float:
            V = basis[last][:, : int(rank[last])]
            f_obs = V @ (V.T @ f_true)
            with np.errstate(invalid="ignore"):
                return float(np.linalg.norm(np.nanmean(f[win], axis=0) - f_obs)) if np.isfinite(f[win]).any() \
                    else float("nan")

        during = (a["t"] >= c.t_start) & (a["t"] <= t_hold_end)
        hits = np.nonzero(a["detected"] & during)[0]
        after = (a["t"] > c.t_end + 0.2) & (a["t"] < c.t_end + GAP - 0.05)
        pe = a["perc_err"][win]
        table.rows.append(PushRow(
            link=c.link, direction=direction_of(c.direction), force_n=c.force,
            truth_force_error_n=err(a["f_truth"], a["rank_truth"], a["basis_truth"]),
            truth_rank=int(a["rank_truth"][last]),
            perception_force_error_n=err(a["f_perc"], a["rank_perc"], a["basis_perc"]),
            perception_rank=int(a["rank_perc"][last]),
            perception_point_error_m=float(np.nanmedian(pe)) if np.isfinite(pe).any() else float("nan"),
            perception_right_link=float(np.mean(a["perc_link"][win] == c.link)),
            perception_point_age_s=float(np.nanmedian(a["perc_age"][win])) if np.isfinite(a["perc_age"][win]).any()
            else float("nan"),
            detection_delay_s=float(a["t"][hits[0]] - c.t_start) if hits.size else float("inf"),
            released=bool(after.any() and not a["detected"][after].any()),
        ))
    return table


def direction_of(d: np.ndarray) -> tuple[float, float, float]:
    return tuple(round(float(x), 3) for x in d)


def pushes_of(candidates: list[Candidate], max_pushes: int | None = None) -> list[tuple[int, tuple, float, float]]:
    """The kept candidates as pushes, magnitudes cycling over ``MAGNITUDES``; at most ``max_pushes``,
    spread over the links (round robin) when limited."""
    kept = [c for c in candidates if c.kept]
    by_link: dict[int, list[Candidate]] = {}
    for c in kept:
        by_link.setdefault(c.link, []).append(c)
    order: list[Candidate] = []
    while any(by_link.values()):
        for link in sorted(by_link):
            if by_link[link]:
                order.append(by_link[link].pop(0))
    if max_pushes is not None:
        order = order[:max_pushes]
    order.sort(key=lambda c: (c.link, DIRECTIONS.index(c.direction)))
    return [(c.link, c.direction, c.s, MAGNITUDES[i % len(MAGNITUDES)]) for i, c in enumerate(order)]
