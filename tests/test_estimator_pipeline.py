"""The whole per-cycle estimator (common/estimation/estimator.py) on the rigid Pinocchio simulation.

The issue's accuracy table, against the simulation's ground truth: static pushes 5-30 N on links
4-7 in six directions at a surface point: steady-state |F̂ - F| ≤ max(0.5 N, 5 % |F|), residual
within 2 % of J_cᵀF, detection delay ≤ 3/K_I, the right link isolated; contacts on links 1-3:
only observable components, within the same bound. Plus the contact-point policy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from test_estimator_sim import Push, RigidLwrSim, hold_controller

from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint, EstimatorConfig, PointStatus
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams

DT = 0.005
Q_PUSH = np.radians([10, 45, 10, -80, 20, 60, 10])
DIRECTIONS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)


def surface_point(params: RobotParams, model: LwrModel, link: int, force_dir: np.ndarray) -> np.ndarray:
    """The point of ``link``'s capsule that a push along ``force_dir`` (world) presses on, link frame."""
    cap = next(c for c in params.capsules if c.link == link)
    R = model.data.oMi[link].rotation
    inward = -(R.T @ force_dir)  # from the centre towards the pushed surface, link frame
    axis = cap.b - cap.a
    if np.linalg.norm(axis) > 1e-9:
        axis = axis / np.linalg.norm(axis)
        side = inward - axis * (axis @ inward)
        if np.linalg.norm(side) > 0.3:
            return 0.5 * (cap.a + cap.b) + cap.radius * side / np.linalg.norm(side)
        end = cap.b if axis @ inward > 0 else cap.a
        return end + cap.radius * inward
    return cap.a + cap.radius * inward


@dataclass
class PushResult:
    link: int
    direction: int
    magnitude: float
    force_error: float  # [N] |F̂ - F| on the observable components
    bound: float  # [N] max(0.5, 5 % |F_observable|)
    residual_error: float  # relative ‖r - J_cᵀF‖ / ‖J_cᵀF‖
    delay: float  # [s] push onset -> detected
    isolated: int
    expected_isolated: int
    rank: int
    sigma: tuple[float, float, float]  # [m] the estimate's singular values


def run_push(params: RobotParams, link: int, force: np.ndarray, seconds: float = 0.9) -> PushResult:
    model = LwrModel(params)
    model.update(Q_PUSH, np.zeros(7))
    p_link = surface_point(params, model, link, force / np.linalg.norm(force))
    t_on = 0.1
    sim = RigidLwrSim(params, q=Q_PUSH.copy(), pushes=[Push(link, p_link, force, t_on=t_on)])
    law = hold_controller(LwrModel(params), Q_PUSH)
    # F̂ computed also before detection, so the accuracy is measured even for forces below threshold
    est = ContactEstimator(params, EstimatorConfig(force_only_when_detected=False), model=model)
    sim.set_torque(law(sim.q, sim.qd, 0.0))
    t_detect = np.inf
    now_ns = 0
    for _ in range(int(seconds / DT)):
        now_ns += int(DT * 1e9)
        est.set_contact_points([ContactPoint(link, p_link, now_ns)])  # the ground-truth point, fresh
        out = est.step(sim.t, now_ns, sim.q, sim.qd, sim.tau_J)
        if out.detected and t_detect == np.inf:
            t_detect = sim.t
        sim.step(law(sim.q, sim.qd, sim.t), DT)
    assert out.point_status == PointStatus.OK and out.force_valid
    J = model.point_jacobian(link, p_link)
    tau_ext = J.T @ force
    V = out.observable
    f_obs = V @ (V.T @ force)
    above = np.nonzero(np.abs(tau_ext) > 1.5 * est.detector.base)[0]
    return PushResult(
        link=link, direction=-1, magnitude=float(np.linalg.norm(force)),
        force_error=float(np.linalg.norm(out.force[0] - f_obs)),
        bound=max(0.5, 0.05 * float(np.linalg.norm(f_obs))),
        residual_error=float(np.linalg.norm(out.r - tau_ext) / max(np.linalg.norm(tau_ext), 1e-9)),
        delay=t_detect - t_on, isolated=out.isolated_link,
        expected_isolated=int(above.max()) + 1 if above.size else 0, rank=out.rank,
        sigma=tuple(float(x) for x in out.sigma[:3]),
    )


@pytest.mark.parametrize("link", [4, 5, 6, 7])
def test_static_push_table_links_4_to_7(params: RobotParams, link: int) -> None:
    k_i = EstimatorConfig().residual.gains(7)
    sigma_min = EstimatorConfig().force.sigma_min
    rows = []
    for d, direction in enumerate(DIRECTIONS):
        for magnitude in (5.0, 30.0):
            res = run_push(params, link, magnitude * direction)
            res.direction = d
            rows.append(res)
            print(f"link {link} dir {d} |F| {magnitude:4.1f} N: err {res.force_error:.3f} N (bound {res.bound:.2f})"
                  f" r-err {100 * res.residual_error:.3f} % delay {1000 * res.delay:.0f} ms rank {res.rank}"
                  f" isolated {res.isolated} (>= {res.expected_isolated})")
            # rank 3 unless the weakest direction is under the rank rule's threshold (σ_min, 7 cm)
            assert res.rank == 3 or (res.rank == 2 and res.sigma[2] <= sigma_min < res.sigma[1]), res
            assert res.force_error <= res.bound
            assert res.residual_error <= 0.02
            assert res.delay <= 3.0 / k_i.max()
            assert res.expected_isolated <= res.isolated <= link
    assert sum(r.rank < 3 for r in rows) <= 2  # at this pose: at most one of the six surface points (link 4, -z)


@pytest.mark.parametrize("link", [1, 2, 3])
def test_static_push_links_1_to_3_observable_only(params: RobotParams, link: int) -> None:
    for d in (0, 3, 4):  # +x, -y, +z
        res = run_push(params, link, 25.0 * DIRECTIONS[d], seconds=0.7)
        print(f"link {link} dir {d}: rank {res.rank} err {res.force_error:.3f} N (bound {res.bound:.2f})")
        assert res.rank < 3
        assert res.force_error <= res.bound
        assert res.expected_isolated <= res.isolated <= link
        if res.expected_isolated:
            assert res.delay <= 3.0 / EstimatorConfig().residual.gains(7).max()


K_PUSH = 30  # the push starts at cycle 30 (0.15 s, after the detector's warm-up)


def _estimator_at_rest(params: RobotParams, config: EstimatorConfig | None = None):
    """Robot held still; from cycle K_PUSH a 20 N push along +y on link 6 (static balance τ = g - J_cᵀF)."""
    model = LwrModel(params)
    model.update(Q_PUSH, np.zeros(7))
    est = ContactEstimator(params, config or EstimatorConfig(), model=model)
    p_link = surface_point(params, model, 6, np.array([0.0, 1.0, 0.0]))
    tau_ext = model.point_jacobian(6, p_link).T @ np.array([0.0, 20.0, 0.0])

    def cycle(k: int, points=None):
        if points is not None:
            est.set_contact_points(points)
        tau = model.g - tau_ext if k >= K_PUSH else model.g.copy()
        return est.step(k * DT, int(k * DT * 1e9), Q_PUSH, np.zeros(7), tau)

    return est, cycle, p_link


def _ns(k: int) -> int:
    return int(k * DT * 1e9)


def test_stale_missing_and_invalid_points_are_flagged_never_used(params: RobotParams) -> None:
    _, cycle, p_link = _estimator_at_rest(params, EstimatorConfig(max_point_age_s=0.1))
    out = cycle(0, [])
    assert out.point_status == PointStatus.MISSING and not out.force_valid
    for k in range(1, 80):
        out = cycle(k, [ContactPoint(6, p_link, _ns(k))])
    assert out.detected and out.point_status == PointStatus.OK and out.force_valid
    np.testing.assert_allclose(out.force[0], [0.0, 20.0, 0.0], atol=0.3)
    last = 79
    for k in range(80, 110):  # perception goes silent: the last point ages
        out = cycle(k)
        age = (k - last) * DT
        assert out.point_age_s == pytest.approx(age)
        if age > 0.1 + 1e-9:
            assert out.point_status == PointStatus.STALE
            assert not out.force_valid and np.all(out.force == 0.0)
        else:
            assert out.point_status == PointStatus.OK and out.force_valid
    assert out.detected  # the residual still sees the contact
    out = cycle(110, [ContactPoint(9, p_link, _ns(110))])
    assert out.point_status == PointStatus.INVALID and not out.force_valid
    out = cycle(111, [ContactPoint(6, np.array([np.nan, 0.0, 0.0]), _ns(111))])
    assert out.point_status == PointStatus.INVALID and not out.force_valid
    out = cycle(112, [ContactPoint(6, p_link, _ns(112))])
    assert out.point_status == PointStatus.OK and out.force_valid


def test_force_only_when_detected(params: RobotParams) -> None:
    _, cycle, p_link = _estimator_at_rest(params)
    for k in range(K_PUSH):
        out = cycle(k, [ContactPoint(6, p_link, _ns(k))])
        assert not out.detected and not out.force_valid and np.all(out.force == 0.0)
    _, cycle2, _ = _estimator_at_rest(params, EstimatorConfig(force_only_when_detected=False))
    out = cycle2(0, [ContactPoint(6, p_link, 0)])
    assert out.force_valid  # computed (F̂ ≈ 0: no contact yet) and reported as such
    assert np.linalg.norm(out.force[0]) < 1e-6


def test_wrong_link_from_perception_is_flagged(params: RobotParams) -> None:
    """Push on link 6, perception says link 3: the residual (A4 active) contradicts it."""
    _, cycle, p_link = _estimator_at_rest(params)
    cap3 = next(c for c in params.capsules if c.link == 3)
    wrong = 0.5 * (cap3.a + cap3.b) + np.array([0.07, 0.0, 0.0])
    for k in range(K_PUSH + 40):
        out = cycle(k, [ContactPoint(3, wrong, _ns(k))])
    assert out.detected and out.isolated_link >= 4
    assert not out.link_consistent
    assert not out.fit_consistent
    for k in range(K_PUSH + 40, K_PUSH + 45):
        out = cycle(k, [ContactPoint(6, p_link, _ns(k))])
    assert out.link_consistent and out.fit_consistent


def test_config_from_profile_tables() -> None:
    from anycontact.common.estimation.estimator import config_from_dict

    cfg = config_from_dict({"max_point_age_s": 0.2, "residual": {"gain": 80.0, "discretisation": "backward_euler"},
                            "detection": {"base": [1.0] * 7, "mode": "l2"}, "force": {"sigma_min": 0.05}})
    assert cfg.max_point_age_s == 0.2 and cfg.residual.gain == 80.0
    assert cfg.residual.discretisation == "backward_euler"
    assert cfg.detection.base == (1.0,) * 7 and cfg.detection.mode == "l2" and cfg.force.sigma_min == 0.05
    assert config_from_dict({}) == EstimatorConfig()
    for bad in ({"max_point_age": 0.2}, {"residual": {"K_I": 50}}, {"detection": {"mode": "sum"}},
                {"force": {"method": "pinv"}}):
        with pytest.raises(ValueError):
            config_from_dict(bad)
