"""The estimator against the emulator's ground truth: elastic joints, the KRC torque loop, sensor
noise and quantisation, q̇ from the robot service's own velocity filter.

The issue's table: static pushes of 5-30 N on links 4-7 in six world directions with the
ground-truth contact point — steady-state |F̂ - F| ≤ max(0.5 N, 5 % |F|), residual within 2 % of
J_cᵀF, detection delay ≤ 3/K_I, the right link isolated; free motion at 0.5 rad/s per joint with
a ±5 % link-mass mismatch: no false detection; contacts on links 1-3: only the observable
components, within the same bound. Run with ``-s`` to see the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint, EstimatorConfig
from anycontact.common.estimation.velocity import VelocityFilter
from anycontact.common.robot_params import RobotParams
from anycontact.evaluation.estimator_motion import enter_position_command_mode, step_along
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.human import Scenario

PERIOD = 0.005
Q0 = tuple(np.radians([10, 45, 10, -80, 20, 60, 10]))
DIRECTIONS = ([1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1])
MAGNITUDES = (5.0, 10.0, 20.0, 30.0)  # cycled over the pushes, as in scenarios/static_pushes_links_4_7
RAMP, HOLD, RELEASE, GAP = 0.01, 0.7, 0.05, 0.34  # [s] a near-step push, then a pause
PERCEPTION_EVERY = 6  # contact points arrive every 6 cycles (30 ms, a Kinect frame)
QD_CUTOFF_HZ = 40.0  # the sim profile's robot-service setting


def _scenario(pushes: list[tuple[int, list[int], float]], t0: float = 0.5) -> Scenario:
    step = RAMP + HOLD + RELEASE + GAP
    contacts = [
        {"link": link, "t_start": t0 + i * step, "direction": d, "profile": "force", "force": f,
         "ramp_s": RAMP, "hold_s": HOLD, "release_s": RELEASE, "approach_s": 0.1}
        for i, (link, d, f) in enumerate(pushes)
    ]
    return Scenario.from_dict({"name": "estimator_table", "contact": contacts})


@dataclass
class Trace:
    t: np.ndarray
    r: np.ndarray
    tau_ext: np.ndarray
    detected: np.ndarray
    isolated: np.ndarray
    force: np.ndarray
    rank: np.ndarray
    basis: np.ndarray
    gt_force: np.ndarray
    gt_link: np.ndarray
    gt_point: np.ndarray  # world [m]
    link_used: np.ndarray  # the contact link the estimator used (0 = none)
    point_used: np.ndarray  # world [m]
    onset_base: np.ndarray
    qd_true: np.ndarray  # [rad/s] the emulator's true link velocity


def ground_truth_points(k: int, meas, gt, now_ns: int) -> list[ContactPoint] | None:
    """The ground-truth contact points, delivered at the perception rate (None = no report this cycle)."""
    if k % PERCEPTION_EVERY:
        return None
    return [ContactPoint(c.link, c.point_link, now_ns) for c in gt.contacts]


def _run(params: RobotParams, cfg: EmulatorConfig, seconds: float, scenario: Scenario | None = None,
         motion=None, est_cfg: EstimatorConfig | None = None, points=ground_truth_points) -> Trace:
    """Drive the emulator (monitor mode: the KRC holds q0; or ``motion`` in position command mode).

    ``points(k, measurement, ground_truth, now_ns)`` supplies the contact location reports.
    """
    emu = LwrEmulator(cfg, params)
    if scenario is not None:
        emu.set_scenario(scenario)
    # with a motion: enter command mode with strategy 10, mirroring positions
    cmd, req = enter_position_command_mode(emu) if motion is not None else (None, None)
    est = ContactEstimator(params, est_cfg or EstimatorConfig())
    vf = VelocityFilter(PERIOD, QD_CUTOFF_HZ)
    n = round(seconds / PERIOD)
    rec = {k: [] for k in ("t", "r", "tau_ext", "detected", "isolated", "force", "rank", "basis", "gt_force",
                           "gt_link", "gt_point", "link_used", "point_used", "qd_true")}
    t_start = emu.measurement.timestamp
    q = np.zeros(7)
    for k in range(n):
        m = step_along(emu, cmd, req, motion, t_start, PERIOD)
        now_ns = round(m.timestamp * 1e9)
        gt = emu.ground_truth()
        report = points(k, m, gt, now_ns)
        if report is not None:
            est.set_contact_points(report)
        q[:] = m.msr_jnt_pos
        out = est.step(m.timestamp, now_ns, q, vf.update(q), m.msr_jnt_trq)
        rec["t"].append(m.timestamp - t_start)
        rec["r"].append(out.r.copy())
        rec["tau_ext"].append(gt.tau_ext)
        rec["detected"].append(out.detected)
        rec["isolated"].append(out.isolated_link)
        rec["force"].append(out.force[0].copy() if out.force_valid else np.full(3, np.nan))
        rec["rank"].append(out.rank)
        rec["basis"].append(out.basis[:3, :3].copy())
        rec["gt_force"].append(gt.contacts[0].force_world if gt.contacts else np.zeros(3))
        rec["gt_link"].append(gt.contacts[0].link if gt.contacts else 0)
        rec["gt_point"].append(gt.contacts[0].point_world if gt.contacts else np.zeros(3))
        rec["link_used"].append(int(out.link[0]) if out.n_contacts else 0)
        rec["point_used"].append(out.point_world[0].copy() if out.n_contacts else np.full(3, np.nan))
        rec["qd_true"].append(np.asarray(gt.qd, dtype=float).copy())
    arr = {k: np.asarray(v) for k, v in rec.items()}
    return Trace(**arr, onset_base=est.detector.onset_base.copy())


@dataclass
class Row:
    link: int
    direction: list[int]
    magnitude: float
    force_error: float
    bound: float
    residual_error: float
    delay: float
    isolated: int
    expected_isolated: int
    rank: int
    released: bool
    right_link: float  # fraction of the window's cycles whose point was on the pushed link
    point_error: float  # [m] median distance of the point used to the true point in the window


def _evaluate(tr: Trace, scenario: Scenario) -> list[Row]:
    rows = []
    for c in scenario.contacts:
        t_hold_end = c.t_start + c.ramp_s + c.hold_s
        win = (tr.t > t_hold_end - 0.3) & (tr.t <= t_hold_end)
        f_true = c.force * c.direction
        np.testing.assert_allclose(tr.gt_force[win].mean(axis=0), f_true, atol=1e-9)  # the push is on
        last = np.nonzero(win)[0][-1]
        rank = int(tr.rank[last])
        V = tr.basis[last][:, :rank]
        f_obs = V @ (V.T @ f_true)
        f_hat = tr.force[win].mean(axis=0)
        tau = tr.tau_ext[win].mean(axis=0)
        during = (tr.t >= c.t_start) & (tr.t <= t_hold_end)
        hits = np.nonzero(tr.detected & during)[0]
        delay = float(tr.t[hits[0]] - c.t_start) if hits.size else np.inf
        above = np.nonzero(np.abs(tau) > 1.5 * tr.onset_base)[0]
        before_next = (tr.t > c.t_end + 0.2) & (tr.t < c.t_end + GAP - 0.05)
        rows.append(Row(
            link=c.link, direction=[int(x) for x in c.direction], magnitude=c.force,
            force_error=float(np.linalg.norm(f_hat - f_obs)), bound=max(0.5, 0.05 * float(np.linalg.norm(f_obs))),
            residual_error=float(np.linalg.norm(tr.r[win].mean(axis=0) - tau) / np.linalg.norm(tau))
            if np.linalg.norm(tau) > 1e-6 else float("nan"),  # a push through every axis turns nothing
            delay=delay, isolated=int(tr.isolated[last]), expected_isolated=int(above.max()) + 1 if above.size else 0,
            rank=rank, released=bool(before_next.any() and not tr.detected[before_next].any()),
            right_link=float(np.mean(tr.link_used[win] == c.link)),
            point_error=float(np.nanmedian(np.linalg.norm(tr.point_used[win] - tr.gt_point[win], axis=1)))
            if np.isfinite(tr.point_used[win]).any() else float("nan"),
        ))
    return rows


def _print(rows: list[Row]) -> None:
    print("\nlink  dir         |F| N   |F̂-F| N  bound  r err %  delay ms  rank  isolated (>=)  released"
          "  right link  point err mm")
    for w in rows:
        print(f"{w.link:4d}  {w.direction!s:11s} {w.magnitude:5.1f}  {w.force_error:7.3f}  {w.bound:5.2f}"
              f"  {100 * w.residual_error:7.2f}  {1000 * w.delay:8.0f}  {w.rank:4d}"
              f"  {w.isolated:3d} ({w.expected_isolated})"
              f"        {w.released!s:5s}  {w.right_link:10.2f}  {1000 * w.point_error:12.1f}")


def _table(params: RobotParams, pushes: list[tuple[int, list[int], float]],
           est_cfg: EstimatorConfig | None = None, points=ground_truth_points) -> tuple[Trace, Scenario, list[Row]]:
    sc = _scenario(pushes)
    tr = _run(params, EmulatorConfig(q0=Q0, seed=11), sc.contacts[-1].t_end + 0.3, scenario=sc, est_cfg=est_cfg,
              points=points)
    rows = _evaluate(tr, sc)
    _print(rows)
    assert not tr.detected[tr.t < sc.contacts[0].t_start].any()  # no false alarm at rest
    return tr, sc, rows


@pytest.mark.slow
@pytest.mark.parametrize("links", [(4, 5), (6, 7)])
def test_static_pushes_links_4_to_7_against_emulator_ground_truth(params: RobotParams, links: tuple[int, int]) -> None:
    pushes = [(link, d, MAGNITUDES[(i + 2 * links[0]) % 4]) for i, (link, d) in
              enumerate((link, d) for link in links for d in DIRECTIONS)]
    _, _, rows = _table(params, pushes)
    k_i = EstimatorConfig().residual.gains(7).max()
    for w in rows:
        # rank 3, except link 4 pushed along -z: that point's σ_3 is under the 7 cm rank rule (rank 2)
        assert w.rank == 3 or (w.rank == 2 and w.link == 4 and w.direction == [0, 0, -1]), w
        assert w.force_error <= w.bound, w
        assert w.residual_error <= 0.02, w
        assert w.delay <= 3.0 / k_i, w
        assert w.expected_isolated <= w.isolated <= w.link, w
        assert w.released, w


@pytest.mark.slow
def test_pushes_on_links_1_to_3_report_only_observable_components(params: RobotParams) -> None:
    """Rank < 3; the observable part of F within the bound. F̂ is computed here also below the
    detection threshold (a push nearly through the A1 axis turns nothing), and detection is
    required wherever the contact torque is clearly above the onset threshold."""
    pushes = [(link, d, 20.0) for link in (1, 2, 3) for d in (DIRECTIONS[0], DIRECTIONS[3], DIRECTIONS[4])]
    _, _, rows = _table(params, pushes, EstimatorConfig(force_only_when_detected=False))
    k_i = EstimatorConfig().residual.gains(7).max()
    for w in rows:
        assert w.rank < 3, w
        assert w.force_error <= w.bound, w
        assert w.isolated <= w.link, w
        if w.expected_isolated:
            assert w.delay <= 3.0 / k_i, w


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_free_motion_with_mass_mismatch_no_false_detection(params: RobotParams, seed: int) -> None:
    """Position-controlled motion, 0.5 rad/s peak on every joint, link masses ±5 % off: never detected."""
    rng = np.random.default_rng(seed)
    scale = tuple(1.0 + 0.05 * rng.choice([-1.0, 1.0], 7))
    omega = np.full(7, 1.5)
    amp = 0.5 / omega
    q0 = np.asarray(Q0)

    def motion(t: float) -> np.ndarray:  # velocity amp·ω·sin(ωt): starts at rest, peaks at 0.5 rad/s
        return q0 + amp * (1.0 - np.cos(omega * t))

    tr = _run(params, EmulatorConfig(q0=Q0, seed=seed, mass_scale=scale), 4.0, motion=motion)
    assert not tr.detected.any(), f"false detection at t = {tr.t[np.argmax(tr.detected)]:.3f} s"
    peak = np.abs(tr.r).max(axis=0)
    qd_peak = np.abs(tr.qd_true).max(axis=0)
    print(f"\nmass scale {np.round(scale, 2)}: peak |r| per joint {np.round(peak, 2)} Nm, "
          f"peak |qd| {np.round(qd_peak, 2)} rad/s")
    # the arm really moved that fast (the position loop follows the profile): every joint within 10 %
    assert np.all(qd_peak >= 0.45), qd_peak
