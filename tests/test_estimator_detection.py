"""Contact detection and isolation (common/estimation/detection.py)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_estimator_sim import Push, RigidLwrSim, hold_controller, tracking_controller

from anycontact.common.estimation.detection import ContactDetector, DetectionConfig, gravity_sensitivity
from anycontact.common.estimation.residual import MomentumResidual, ResidualConfig
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams

DT = 0.005
Q_HOME = np.radians([0, 30, 0, -60, 0, 60, 0])


def _mismatched(params: RobotParams, scale: np.ndarray) -> RobotParams:
    """The 'true' robot: link masses and inertias scaled by ``scale`` (7,), same centres of mass."""
    return replace(params.with_mass_scale(scale), inertia=params.inertia * scale[:, None, None])


def test_gravity_sensitivity_bounds_the_mass_error_tightly(params: RobotParams, model: LwrModel) -> None:
    """|g_true - g_model| ≤ 5 % ĝ for every ±5 % mass pattern, with equality for the worst pattern."""
    rng = np.random.default_rng(7)
    g_hat = np.zeros(7)
    for _ in range(30):
        q = rng.uniform(params.q_min, params.q_max)
        model.update(q, np.zeros(7))
        gravity_sensitivity(model, g_hat)
        worst = np.zeros(7)
        for _ in range(8):
            scale = 1.0 + 0.05 * rng.choice([-1.0, 1.0], 7)
            err = np.abs(LwrModel(params.with_mass_scale(scale)).gravity(q) - model.g)
            assert np.all(err <= 0.05 * g_hat + 1e-9)
            worst = np.maximum(worst, err)
        # the pattern sign(∂z_l/∂q_i) per joint attains the bound on that joint
        i = int(np.argmax(g_hat))
        jac = np.array([model.point_jacobian(k, params.com[k - 1])[2, i] for k in range(1, 8)])  # independent path
        np.testing.assert_allclose(
            g_hat, [sum(params.mass[k - 1] * params.gravity * abs(model.point_jacobian(k, params.com[k - 1])[2, j])
                        for k in range(1, 8)) for j in range(7)], rtol=1e-12, atol=1e-12)
        err = LwrModel(params.with_mass_scale(1.0 + 0.05 * np.sign(jac))).gravity(q) - model.g
        assert abs(err[i]) == pytest.approx(0.05 * g_hat[i], rel=1e-9)


def _detector(model: LwrModel, **kw) -> ContactDetector:
    model.update(Q_HOME, np.zeros(7))
    kw.setdefault("baseline_time_s", 0.0)  # the absolute test alone unless asked
    return ContactDetector(model, DetectionConfig(**kw))


def test_hysteresis_on_and_off_counts(model: LwrModel) -> None:
    """Onset test: on after on_cycles above base; held above release·base; off after off_cycles below.

    Absolute test: same counts, released below θ_abs itself.
    """
    det = _detector(model, base=(9.0,) * 7, onset_base=(1.0,) * 7, mass_uncertainty=0.0, on_cycles=3,
                    off_cycles=4, release_ratio=0.5, baseline_time_s=1e6, warmup_s=0.0)  # b ≈ 0: onset test sees r
    r = np.zeros(7)
    seq = []
    for value in [1.5, 1.5, 0.9, 1.5, 1.5, 1.5, 0.9, 0.6, 0.4, 0.4, 0.4, 0.6, 0.4, 0.4, 0.4, 0.4, 0.4]:
        r[3] = value
        seq.append(det.update(r, DT))
    assert seq == [False, False, False, False, False, True, True, True, True, True, True, True, True, True, True,
                   False, False]
    assert det.onsets == 1
    absolute = _detector(model, base=(1.0,) * 7, mass_uncertainty=0.0, on_cycles=2, off_cycles=3)
    seq = []
    for value in [1.5, 1.5, 0.9, 1.2, 0.9, 0.9, 0.9, 0.9]:
        r[3] = value
        seq.append(absolute.update(r, DT))
    assert seq == [False, True, True, True, True, True, False, False]


def test_norm_mode_sees_spread_residuals(model: LwrModel) -> None:
    """Three joints at 80 % of θ_on: the per-joint test stays quiet, the normalised 2-norm fires."""
    r = np.zeros(7)
    per_joint = _detector(model, mode="max", mass_uncertainty=0.0)
    norm = _detector(model, mode="l2", mass_uncertainty=0.0)
    r[[1, 3, 5]] = 0.8 * np.asarray(per_joint.config.base)[[1, 3, 5]]  # absolute test only (no baseline)
    assert not per_joint.update(r, DT)
    assert norm.update(r, DT)


def test_onset_test_pools_the_excess_over_each_joints_bound(model: LwrModel) -> None:
    """At rest (no model-error part) a contact torque at 80 % of θ_onset on three joints: the
    per-joint onset test stays quiet, the pooled excess (√3 · 0.8 ≈ 1.39) fires; on one joint alone
    both cross at the same level (95 % quiet, 105 % detected)."""
    def onset_detector(excess: bool) -> ContactDetector:
        det = _detector(model, onset_excess_norm=excess, baseline_time_s=1e6, warmup_s=1.5 * DT)
        assert not det.update(np.zeros(7), DT)  # the warm-up cycle: b = 0, Ȳ = Y, so c = r after it
        return det

    ob = np.asarray(DetectionConfig().onset_base)
    spread = np.zeros(7)
    spread[[0, 1, 3]] = 0.8 * ob[[0, 1, 3]]
    assert not onset_detector(False).update(spread, DT)
    pooled = onset_detector(True)
    assert pooled.update(spread, DT)
    assert pooled.ratio_onset == pytest.approx(0.8 * math.sqrt(3.0), rel=1e-9)
    for level, expected in ((0.95, False), (1.05, True)):
        single = np.zeros(7)
        single[3] = level * ob[3]
        assert onset_detector(False).update(single, DT) is expected
        assert onset_detector(True).update(single, DT) is expected


def test_onset_test_ignores_slow_drift_and_sees_steps(model: LwrModel) -> None:
    """A 0.2 Nm/s drift on A2 (model error while moving) stays below; a 1 Nm step on top is caught.

    1 Nm on A2 is below the absolute threshold at this pose (0.8 + 5 % ĝ ≈ 2.3 Nm): only the onset
    test can see it. After the contact the baseline is frozen, so the contact stays detected.
    """
    det = _detector(model, baseline_time_s=1.0)
    r = np.zeros(7)
    for k in range(400):  # 2 s of drift: r_A2 reaches 0.4 Nm
        r[1] = 0.2 * k * DT
        assert not det.update(r, DT)
    assert det.ratio_onset < 0.5 and det.ratio_absolute < 1.0
    r[1] += 1.0
    assert det.update(r, DT)
    frozen = det.baseline.copy()
    for _ in range(200):
        assert det.update(r, DT)
    np.testing.assert_array_equal(det.baseline, frozen)
    assert det.isolated_link == 2
    r[1] -= 1.0  # contact gone: released after off_cycles
    states = [det.update(r, DT) for _ in range(det.config.off_cycles)]
    assert states[-1] is False and all(states[:-1])


def test_threshold_grows_with_gravity_load(params: RobotParams, model: LwrModel) -> None:
    """θ_on = base + 5 % ĝ(q): the outstretched arm has a larger shoulder threshold than the upright one."""
    det = ContactDetector(model, DetectionConfig())
    model.update(np.zeros(7), np.zeros(7))
    det.update(np.zeros(7), DT)
    upright = det.threshold_on.copy()
    model.update(np.radians([0, 90, 0, 0, 0, 0, 0]), np.zeros(7))
    det.update(np.zeros(7), DT)
    assert np.all(upright - det.base < 0.2)  # upright: almost no gravity load
    assert det.threshold_on[1] > det.base[1] + 0.05 * 40.0  # > 40 Nm of gravity load on A2


FREE_MOTIONS = [
    # (start pose [deg], peak joint speed [rad/s], ω [rad/s], mass pattern seed)
    ([0, 30, 0, -60, 0, 60, 0], 0.5, 2.0, 1),
    ([10, 70, -20, -30, 30, 40, -20], 0.5, 1.0, 2),
    ([-30, 50, 40, -90, -40, 70, 60], 0.5, 3.0, 3),
    ([0, 85, 0, 5, 0, -30, 0], 0.5, 1.5, 4),
]


@pytest.mark.parametrize(("pose", "speed", "omega", "seed"), FREE_MOTIONS)
def test_no_false_detection_in_free_motion_with_mass_mismatch(
    params: RobotParams, pose: list[float], speed: float, omega: float, seed: int
) -> None:
    """Free motion at 0.5 rad/s peak on every joint, true masses and inertias ±5 % off: never detected.

    The controller and the estimator use the nominal model; the simulated robot the mismatched one.
    """
    rng = np.random.default_rng(seed)
    scale = 1.0 + 0.05 * rng.choice([-1.0, 1.0], 7)
    q0 = np.radians(pose)
    sim = RigidLwrSim(_mismatched(params, scale), q=q0.copy(), qd=np.full(7, speed))
    model = LwrModel(params)
    law = tracking_controller(LwrModel(params), q0, np.full(7, speed / omega), np.full(7, omega))
    res = MomentumResidual(model, ResidualConfig())
    det = ContactDetector(model, DetectionConfig())
    sim.set_torque(law(sim.q, sim.qd, 0.0))
    peak, peak_abs, fastest = 0.0, 0.0, 0.0
    for _ in range(int(3.0 / DT)):
        model.update(sim.q, sim.qd)
        r = res.update(sim.t, sim.qd, sim.tau_J)
        assert not det.update(r, DT), f"false detection at t={sim.t:.3f}: r={r.round(2)}"
        peak = max(peak, det.ratio)
        peak_abs = max(peak_abs, det.ratio_absolute)
        fastest = max(fastest, float(np.abs(sim.qd).max()))
        sim.step(law(sim.q, sim.qd, sim.t), DT)
    print(f"peak detection ratio {peak:.3f} (absolute test {peak_abs:.3f}), max |qd| {fastest:.2f}")
    assert det.onsets == 0
    assert fastest > 0.45  # the motion really reaches the specified speed


@pytest.mark.parametrize("link", [1, 2, 3, 4, 5, 6, 7])
def test_isolation_finds_the_pushed_link(params: RobotParams, link: int) -> None:
    """A push tangential to joint ``link``'s axis on link ``link`` (twice θ_on there): isolated link = ``link``."""
    model = LwrModel(params)
    model.update(Q_HOME, np.zeros(7))
    cap = next(c for c in params.capsules if c.link == link)
    p_link = 0.5 * (cap.a + cap.b) + np.array([cap.radius, 0.0, 0.0])
    # world direction that turns joint `link`: axis × (point - joint origin), normalised
    pose = model.data.oMi[link]
    axis = pose.rotation @ params.axis[link - 1]
    lever = model.point_world(link, p_link) - pose.translation
    direction = np.cross(axis, lever)  # |direction| = lever arm about the axis [m]
    det = ContactDetector(model, DetectionConfig())
    det.update(np.zeros(7), DT)
    magnitude = 2.0 * det.threshold_on[link - 1] / np.linalg.norm(direction)
    force = magnitude * direction / np.linalg.norm(direction)
    sim = RigidLwrSim(params, q=Q_HOME.copy(), pushes=[Push(link, p_link, force, t_on=0.05)])
    law = hold_controller(LwrModel(params), Q_HOME)
    res = MomentumResidual(model, ResidualConfig())
    sim.set_torque(law(sim.q, sim.qd, 0.0))
    links = []
    for _ in range(120):
        model.update(sim.q, sim.qd)
        det.update(res.update(sim.t, sim.qd, sim.tau_J), DT)
        links.append(det.isolated_link)
        sim.step(law(sim.q, sim.qd, sim.t), DT)
    assert det.detected
    assert max(links) == link  # never beyond the pushed link
    assert links[-1] == link
