"""The estimator in motion (issue 20): lag-free q̇, the dynamic model-error bound of the detector,
the residual-filtered contact Jacobian and the conditioning-matched smoothing of F̂ — first each
piece against an independent computation, then the whole estimator on emulator runs generated
here (:mod:`anycontact.evaluation.estimator_motion`: random start poses' motions, push directions
and capsule points, each push accepted only by the virtual human's geometry check).

Emulator figures (``-s`` prints them); the before/after table is ``anycontact bench estimator --accuracy``.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pinocchio as pin
import pytest

from anycontact.common.estimation import kernels as kern
from anycontact.common.estimation.contact_force import ForceConfig
from anycontact.common.estimation.detection import ContactDetector, DetectionConfig, MassErrorRegressor
from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint, EstimatorConfig
from anycontact.common.estimation.velocity import QuadraticVelocity
from anycontact.common.lwr_model import LwrModel, build_pinocchio_model
from anycontact.common.robot_params import RobotParams
from anycontact.evaluation import estimator_motion as em

T = 0.005


# --------------------------------------------------------------------------- the pieces

def test_quadratic_velocity_is_exact_on_parabolas_also_after_a_lost_sample() -> None:
    rng = np.random.default_rng(3)
    a, b, c = rng.normal(size=(3, 7))
    v = QuadraticVelocity(T)
    t = 0.0
    for k, periods in enumerate([1, 1, 1, 1, 2, 1, 3, 1, 1]):
        t += periods * T
        qd = v.update(a + b * t + c * t * t, periods)
        if k >= 2:
            assert v.ready
            np.testing.assert_allclose(qd, b + 2.0 * c * t, rtol=0, atol=1e-9)
            np.testing.assert_allclose(v.qdd, 2.0 * c, rtol=0, atol=1e-6)
        else:
            assert not v.ready
    # a long gap restarts it: not ready for two samples, then exact again
    t += 20 * T
    v.update(a + b * t + c * t * t, 20)
    assert not v.ready and np.all(v.qdd == 0.0)
    for _ in range(2):
        t += T
        v.update(a + b * t + c * t * t)
    assert v.ready
    np.testing.assert_allclose(v.qd, b + 2.0 * c * t, atol=1e-9)


def test_quadratic_velocity_has_no_lag_where_the_low_pass_has_milliseconds() -> None:
    """A 2 Hz sine: the parabola's q̇ is within 1 % of the truth, the 40 Hz low-pass is late by > 5 ms."""
    from anycontact.common.estimation.velocity import VelocityFilter

    w = 2.0 * math.pi * 2.0
    quad, low = QuadraticVelocity(T, 1), VelocityFilter(T, 40.0, 1)
    err_q, err_l = [], []
    for k in range(400):
        t = k * T
        q = np.array([math.sin(w * t)])
        true = w * math.cos(w * t)
        err_q.append(quad.update(q)[0] - true)
        err_l.append(low.update(q)[0] - true)
    err_q, err_l = np.abs(err_q[50:]), np.abs(err_l[50:])
    assert err_q.max() < 0.01 * w
    # a lag δ leaves |q̇(t) - q̇(t - δ)| up to w² δ
    assert err_l.max() > w * w * 0.005


def test_mass_error_regressor_is_the_torque_of_each_links_mass(params: RobotParams, model: LwrModel) -> None:
    """Y[:, l] = ∂τ/∂m_l: RNEA with link l's mass scaled minus the nominal RNEA (Pinocchio, an
    independent path), at random q, q̇, q̈; gravity-only mode: the gravity difference alone."""
    rng = np.random.default_rng(11)
    nominal = build_pinocchio_model(params)
    data = nominal.createData()
    for _ in range(5):
        q = rng.uniform(params.q_min, params.q_max)
        qd, qdd = rng.uniform(-1.5, 1.5, 7), rng.uniform(-4.0, 4.0, 7)
        model.update(q, qd)
        reg = MassErrorRegressor(model)
        Y = reg.compute(qdd).copy()
        np.testing.assert_allclose(reg.Mqdd, model.M @ qdd, atol=1e-12)
        Yg = MassErrorRegressor(model, dynamic=False).compute(qdd)
        tau0 = pin.rnea(nominal, data, q, qd, qdd)
        g0 = pin.computeGeneralizedGravity(nominal, data, q)
        for link in range(7):
            scale = np.ones(7)
            scale[link] = 1.1
            m = build_pinocchio_model(params.with_mass_scale(scale))
            d = m.createData()
            np.testing.assert_allclose(Y[:, link], (pin.rnea(m, d, q, qd, qdd) - tau0) / 0.1, atol=1e-9)
            np.testing.assert_allclose(Yg[:, link], (pin.computeGeneralizedGravity(m, d, q) - g0) / 0.1, atol=1e-9)


@pytest.mark.parametrize("discretisation", [kern.EXPONENTIAL, kern.BACKWARD_EULER])
def test_filtered_jacobian_is_the_residual_filter_of_the_point_jacobian(params: RobotParams,
                                                                       discretisation: int) -> None:
    """J_f of any point on any link = the residual's filter applied to that point's Jacobian along
    the motion (also for a point chosen after the motion started: the A + B p form), held in a gap."""
    model = LwrModel(params)
    n = 7
    K = np.array([50.0, 50.0, 40.0, 40.0, 60.0, 60.0, 30.0])
    jf = tuple(np.zeros(s) for s in ((n + 1, n, 3), (n + 1, n, 3, 3)) * 3)
    point, link = np.array([0.03, -0.05, 0.12]), 5
    J, J_ref, J_prev, J_kernel = np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n)), np.zeros((3, n))
    x, v = np.zeros(3), np.zeros(3)
    q0 = np.radians([10, 40, -20, -70, 30, 50, 10])
    for k in range(120):
        t = k * T
        q = q0 + 0.4 * np.sin(np.arange(1, 8) * 1.3 * t)
        model.update(q, np.zeros(n))
        mode = kern.JF_START if k == 0 else (kern.JF_HOLD if k == 60 else kern.JF_ADVANCE)
        kern.filter_link_jacobians(model.chain, K, T, discretisation, mode, *jf)
        model.point_kinematics(link, point, x, J, v, v.copy())
        if mode == kern.JF_START:
            J_ref[:] = J
        elif mode == kern.JF_ADVANCE:
            f = np.exp(-K * T) if discretisation == kern.EXPONENTIAL else 1.0 / (1.0 + K * T)
            J_ref[:] = f * J_ref + (1.0 - f) * 0.5 * (J + J_prev)
        J_prev[:] = J
        kern.filtered_point_jacobian(jf[4], jf[5], link, point, J_kernel)
        np.testing.assert_allclose(J_kernel, J_ref, atol=1e-12)
    assert np.abs(J_ref - J).max() > 1e-3  # the filter really lags the moving Jacobian


def test_smoothing_quiets_weak_directions_and_lets_a_real_change_through() -> None:
    """Directions with σ < σ_ref are low-passed (noise down), σ ≥ σ_ref untouched, the mean kept;
    a step larger than the gate passes within one cycle; outside the observable span nothing is
    output (and, without the hidden directions, nothing kept). The noise is white noise through
    the residual's filter (K_I = 50 1/s), c_r/σ_i per direction."""
    rng = np.random.default_rng(5)
    basis, sigma = np.eye(3), np.array([0.4, 0.12, 0.05])
    noise, F = 0.02, np.array([3.0, -2.0, 4.0])
    a = math.exp(-50.0 * T)
    state, res, raw, r = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
    out, raws = [], []
    for k in range(6000):
        r = a * r + (1.0 - a) * rng.normal(size=3) * math.sqrt((1.0 + a) / (1.0 - a))  # unit std
        raw[:] = F + r * noise / sigma  # the basis is the identity: coefficients = world components
        kern.smooth_force(raw, basis, sigma, 3, T, 0.02, 0.2, 0.15, noise, 3.0, k == 0, state, res)
        out.append(res.copy())
        raws.append(raw.copy())
    np.testing.assert_array_equal(res, state)  # every direction observable: the output is the state
    out, raws = np.array(out[200:]), np.array(raws[200:])
    ratio = out.std(axis=0) / raws.std(axis=0)
    assert abs(ratio[0] - 1.0) < 1e-9  # σ ≥ σ_ref: as it came
    # the gate stays shut for noise: 0.59 along σ = 5 cm (its earlier soft opening, exponent 4: 0.68)
    assert ratio[1] < 0.8 and ratio[2] < 0.63, ratio
    np.testing.assert_allclose(out.mean(axis=0), F, atol=0.05)
    # without the gate the same filter quiets more (the price of passing real changes at once)
    state2, res2 = np.zeros(3), np.zeros(3)
    quiet = []
    for k, x in enumerate(raws):
        kern.smooth_force(x, basis, sigma, 3, T, 0.02, 0.2, 0.15, noise, 0.0, k == 0, state2, res2)
        quiet.append(res2.copy())
    assert np.std(np.array(quiet)[200:, 2]) < out[:, 2].std() < 1.75 * np.std(np.array(quiet)[200:, 2])
    # a 20 N step along the weakest direction: through at once (gate 3 x 0.4 N)
    raw[:] = F + np.array([0.0, 0.0, 20.0])
    kern.smooth_force(raw, basis, sigma, 3, T, 0.02, 0.2, 0.15, noise, 3.0, False, state, res)
    assert abs(res[2] - raw[2]) < 1.0
    # rank 2: the third direction is not output; without hidden directions it is not kept either
    hidden = state.copy()
    kern.smooth_force(raw, basis, sigma, 2, T, 0.02, 0.2, 0.15, noise, 3.0, False, state, res)
    assert res[2] == 0.0 and state[2] == 0.0
    # with them (σ_3 = 5 cm above a 2 cm floor) the state goes on smoothing it, the output still has none
    kern.smooth_force(raw, basis, sigma, 2, T, 0.02, 0.2, 0.15, noise, 3.0, False, hidden, res, 0.02)
    assert res[2] == 0.0 and abs(hidden[2] - raw[2]) < 1.0
    np.testing.assert_allclose(res[:2], hidden[:2], rtol=0, atol=1e-12)


def test_hidden_directions_keep_a_constant_force_when_the_observable_span_turns() -> None:
    """Rank 2 while the arm turns the span (v_2, v_3 rotating about v_1 at 0.5 rad/s, σ = 40 / 10 /
    3 cm) under a constant world force with 18 N along the unobservable direction: the observable
    part V₂V₂ᵀF changes by 9 N/s although nothing pushes differently. Smoothing only the observable
    span, that change is lagged by v_2's time constant (0.06 s; mean error 0.28 N here, noise
    included); with the hidden direction smoothed too (its raw estimate is the per-direction
    coefficient, noisy as c_r/σ_3), the part that turns in arrives with the estimate the state
    already had (0.11 N). Noise: white through the residual's filter."""
    rng = np.random.default_rng(8)
    sigma, noise = np.array([0.4, 0.1, 0.03]), 0.02
    a = math.exp(-50.0 * T)
    F0 = np.array([1.0, -2.0, 18.0])  # in the starting basis
    errs = {}
    for floor in (0.0, 0.02):
        state, res, e = np.zeros(3), np.zeros(3), np.zeros(3)
        err = []
        for k in range(400):
            th = 0.5 * k * T
            c, s = math.cos(th), math.sin(th)
            basis = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])  # columns v_1, v_2, v_3
            e = a * e + (1.0 - a) * rng.normal(size=3) * math.sqrt((1.0 + a) / (1.0 - a))
            coef = basis.T @ F0 + e * noise / sigma
            kern.smooth_force(coef, basis, sigma, 2, T, 0.02, 0.2, 0.15, noise, 3.0, k == 0, state, res, floor)
            V = basis[:, :2]
            assert abs(basis[:, 2] @ res) < 1e-12  # nothing along the unobservable direction
            err.append(np.linalg.norm(res - V @ (V.T @ F0)))
        errs[floor] = np.mean(err[100:])
    print(f"\nmean |error| of the observable part: observable span only {errs[0.0]:.3f} N, "
          f"hidden too {errs[0.02]:.3f} N")
    assert errs[0.0] > 0.2
    assert errs[0.02] < 0.5 * errs[0.0]


def test_onset_bound_follows_the_model_error_since_the_baseline(params: RobotParams) -> None:
    """r = the exact torque error of a ±5 % mass pattern along a fast motion (the regressor's own
    columns): the onset test never fires although the error changes by several Nm, while the
    gravity-only detector without the bound does."""
    rng = np.random.default_rng(2)
    scale = 0.05 * rng.choice([-1.0, 1.0], 7)
    q0 = np.radians(em.POSES_DEG["home"])
    mot = em.cosine_motion(params, q0, 1.5, 2.0)
    fired = {}
    for name, cfg in (("bound", DetectionConfig()), ("legacy", em.LEGACY.detection)):
        model = LwrModel(params)
        det = ContactDetector(model, cfg)
        truth = MassErrorRegressor(model)
        peak = 0.0
        for k in range(int(2 * math.pi / mot.omega / T)):
            t = k * T
            qd = mot.amplitude * mot.omega * np.sin(mot.omega * t)
            qdd = mot.amplitude * mot.omega ** 2 * np.cos(mot.omega * t)
            model.update(mot(t), qd)
            r = truth.compute(qdd) @ scale
            peak = max(peak, float(np.abs(r).max()))
            det.update(r, T, qdd)
        fired[name] = det.onsets
    assert peak > 1.0
    assert fired["bound"] == 0
    assert fired["legacy"] > 0


# --------------------------------------------------------------------------- on the emulator

@pytest.mark.slow
@pytest.mark.parametrize("pose", list(em.POSES_DEG))
def test_no_false_detection_in_free_motion_at_1_5_rad_s_with_5_percent_mass_error(params: RobotParams,
                                                                                    pose: str) -> None:
    """Every joint at 1.5 rad/s peak together, from the home pose, the table pose and 4° from the
    wrist singularity (each exactly and moved by up to ±8° per joint at random), physics link
    masses ±5 % off (random signs, two patterns): never detected, and the largest decision ratio
    keeps a margin (a detector with the robot's lagging q̇ or without the dynamic bound reaches 3-10)."""
    for seed, jitter in ((7, 0.0), (8, 8.0)):
        rec = em.free_motion_case(params, pose, 1.5, seed, omega_min=1.5 + (seed % 2), jitter_deg=jitter)
        tr = em.replay(rec, params)
        f = em.free_motion_figures(rec, tr)
        print(f"\n{rec.name} ω {rec.meta['omega']:.2f} masses {rec.meta['mass_scale']}: "
              f"peak ratio abs {f['peak_ratio_absolute']:.2f} onset {f['peak_ratio_onset']:.2f}")
        assert f["peak_qd"] >= 1.45, f  # the arm really moved that fast
        assert not tr.detected.any(), f
        assert max(f["peak_ratio_absolute"], f["peak_ratio_onset"]) < 0.97, f


@pytest.mark.slow
def test_3_newton_steps_on_links_4_to_7_are_detected_within_60_ms(params: RobotParams) -> None:
    """3 N steps (5 ms ramp) at random points and directions, the arm at rest and moving at 0.6
    rad/s, link masses ±5 % off, from random poses around the three: every step whose torque
    exceeds 1.5x the onset threshold somewhere is detected within 60 ms, and nothing is detected
    between the steps."""
    onset_base = np.asarray(EstimatorConfig().detection.onset_base)
    checked, links = 0, set()
    for pose, peak in (("home", 0.0), ("table", 0.6), ("wrist_singular", 0.0), ("home", 0.6)):
        rec = em.step_case(params, pose, peak, seed=5, mass_error=0.05, jitter_deg=8.0)
        tr = em.replay(rec, params)
        assert em.detected_outside_contacts(rec, tr) == 0
        for c, d in zip(rec.contacts, em.step_delays(rec, tr), strict=True):
            if em.detectable(rec, c, onset_base):
                checked += 1
                links.add(c["link"])
                assert d <= 0.060, (rec.name, c, d)
    assert checked >= 8 and len(links) >= 3


@pytest.mark.slow
def test_3_newton_steps_spread_over_several_joints_in_motion_are_detected_within_60_ms(params: RobotParams) -> None:
    """The generator's draws (seeds 6, 8, 9; 0.6 rad/s, link masses ±5 % off) whose 3 N steps on
    links 4-5 load two or three joints with 1.2-1.7x their onset threshold each, while the motion
    raises θ_onset on A2: the per-joint onset test (``onset_excess_norm`` off) needs more than 60 ms
    for at least one of them (65-75 ms measured), the pooled excess over the model-error bound
    catches every detectable step within 60 ms, and nothing is detected between the steps."""
    onset_base = np.asarray(EstimatorConfig().detection.onset_base)
    # the per-joint test as it was then (the re-anchor at a contact's end, added later, brings it to 40 ms here)
    per_joint = EstimatorConfig(detection=DetectionConfig(onset_excess_norm=False, release_reanchor=False))
    worst = {"pooled": 0.0, "per_joint": 0.0}
    for pose, seed in (("table", 6), ("wrist_singular", 8), ("home", 9)):
        rec = em.step_case(params, pose, 0.6, seed, mass_error=0.05)
        for name, cfg in (("pooled", None), ("per_joint", per_joint)):
            tr = em.replay(rec, params, cfg)
            assert em.detected_outside_contacts(rec, tr) == 0, (name, rec.name)
            for c, d in zip(rec.contacts, em.step_delays(rec, tr), strict=True):
                if em.detectable(rec, c, onset_base):
                    worst[name] = max(worst[name], d)
    print(f"\nlongest delay of a detectable step: pooled {1000 * worst['pooled']:.0f} ms, "
          f"per joint {1000 * worst['per_joint']:.0f} ms")
    assert worst["pooled"] <= 0.060
    assert worst["per_joint"] > 0.060


@pytest.mark.slow
def test_pushes_while_the_arm_moves_at_0_3_and_0_6_rad_s(params: RobotParams) -> None:
    """8-25 N pushes on links 4-7 at random points and directions while every joint moves (0.3 and
    0.6 rad/s peak, from the three poses): per-sample |F̂ - F| on the observable directions, from
    0.2 s after the ramp to the end of the hold, meets the issue's target for every push (p95 ≤ 0.3
    N, mean ≤ 0.15 N). Without the residual-filtered Jacobian the error of a 20 N push along a
    weak direction is 1-2 N; with the first pass's 5 cm rank rule a direction at σ ≈ 6 cm carried
    0.5 N of bias at 0.6 rad/s (``anycontact bench estimator --accuracy`` has all 48 pushes)."""
    rows = []
    for pose, peak, seed in (("home", 0.6, 3), ("table", 0.6, 4), ("wrist_singular", 0.6, 5), ("table", 0.3, 6)):
        rec = em.push_case(params, pose, peak, seed)
        rows += em.push_errors(rec, em.replay(rec, params), settle_s=0.2)
    for e in rows:
        print(f"\nlink {e['link']} |F| {e['force']:.1f} N rank {e['rank']} σ_min {e['sigma_min']:.3f} m: "
              f"mean {e['mean']:.3f} p95 {e['p95']:.3f} max {e['max']:.3f} N")
        assert e["valid"] == 1.0, e
        assert e["p95"] <= 0.3 and e["mean"] <= 0.15, e
    assert sum(e["rank"] == 3 and e["sigma_min"] < 0.2 for e in rows) >= 2  # weakly conditioned ones among them


@pytest.mark.slow
def test_pushes_at_rank_below_3_while_the_observable_span_turns(params: RobotParams) -> None:
    """Moving pushes at rank 2 (two on link 4 near the elbow axis, two on link 6) at 0.6 rad/s from
    the home pose (generated, two seeds): the observable span turns with the arm and a
    large part of the force lies along the unobservable direction (19 N of a 20 N push), so V Vᵀ F
    changes although the push is constant. With the smoothing carrying the directions beyond the
    rank every push meets the target; with its state cut to the observable span (as before) the
    turned-in part lagged through the smoothing (0.19-0.27 N mean, p95 up to 0.48 N)."""
    cut = EstimatorConfig(force=ForceConfig(smoothing_hidden_sigma=0.0))
    now, before = [], []
    for seed in (8, 10):
        rec = em.push_case(params, "home", 0.6, seed)
        now += em.push_errors(rec, em.replay(rec, params), settle_s=0.2)
        before += em.push_errors(rec, em.replay(rec, params, cut), settle_s=0.2)
    low = [k for k, e in enumerate(now) if e["rank"] < 3]
    for k in low:
        e, b = now[k], before[k]
        print(f"\nlink {e['link']} |F| {e['force']:.1f} N rank {e['rank']} σ_min {e['sigma_min']:.3f} m: "
              f"mean {b['mean']:.3f} -> {e['mean']:.3f}, p95 {b['p95']:.3f} -> {e['p95']:.3f} N")
        assert e["valid"] == 1.0, e
        assert e["p95"] <= 0.3 and e["mean"] <= 0.15, e
    assert len(low) >= 3
    assert max(before[k]["mean"] for k in low) > max(now[k]["mean"] for k in low) + 0.1


@pytest.mark.slow
def test_per_sample_force_noise_of_static_pushes_also_near_a_joint_axis(params: RobotParams) -> None:
    """Static 8-25 N pushes, two thirds of them on links 4-5 close to a joint axis (s ≤ 0.2 along the capsule):
    per-sample p95 of |F̂ - F| on the observable directions ≤ max(0.3 N, 3 %) in the last 0.4 s of
    a 0.7 s hold, for every push. The rule near an axis: a direction with σ < 7 cm is not
    observable (F̂ has no component there, the estimate reports rank < 3 and its σ); 7-20 cm are
    smoothed so that their noise matches a 20 cm direction's. (With the first pass's 5 cm rule the
    worst of these pushes reached 0.38 N; a 3 cm rule without smoothing 1.4 N.)"""
    rows = []
    near_axis, anywhere = ((0.02, 0.2), (4, 5)), ((0.05, 0.95), (4, 5, 6, 7))
    for pose, seed, (s_range, links) in (("home", 10, near_axis), ("table", 6, near_axis),
                                         ("wrist_singular", 3, anywhere)):
        rec = em.push_case(params, pose, 0.0, seed, ramp_s=0.01, hold_s=0.7, s_range=s_range, links=links)
        tr = em.replay(rec, params)
        rows += em.push_errors(rec, tr, settle_s=0.3)
        assert np.all(tr.sigma[tr.rank == 3][:, 2] > EstimatorConfig().force.sigma_min)
    for e in rows:
        print(f"\nlink {e['link']} s {e['s']:.2f} |F| {e['force']:.1f} N rank {e['rank']} "
              f"σ_min {e['sigma_min']:.3f} m: p95 {e['p95']:.3f} N")
        assert e["valid"] == 1.0, e
        assert e["p95"] <= max(0.3, 0.03 * e["force"]), e
    # both rules at work: a direction dropped (rank < 3) and a rank-3 push with a smoothed direction (σ < σ_ref)
    assert any(e["rank"] < 3 for e in rows)
    assert any(e["rank"] == 3 and e["sigma_min"] < EstimatorConfig().force.smoothing_sigma for e in rows)


def test_the_estimate_exposes_its_conditioning(params: RobotParams) -> None:
    """The estimator's σ (and the service message's ``sigma``) are the singular values of the
    (residual-filtered) contact Jacobian, decreasing; zeros without a point."""
    from anycontact.common import messages as m
    from anycontact.services.estimator.service import estimate_message

    est = ContactEstimator(params)
    q = np.radians(em.POSES_DEG["home"])
    g = est.model.gravity(q)
    for k in range(5):
        out = est.step(k * T, k, q, np.zeros(7), g)
    assert np.all(out.sigma == 0.0)
    est.set_contact_points([ContactPoint(5, np.array([0.0, 0.07, 0.1]), 5)])
    out = est.step(5 * T, 5, q, np.zeros(7), g)
    J = est.model.point_jacobian(5, np.array([0.0, 0.07, 0.1]))
    np.testing.assert_allclose(out.sigma, np.linalg.svd(J, compute_uv=False), rtol=1e-9)
    st = m.RobotState(seq=1, q=q.tolist(), tau_J=g.tolist())
    msg = m.Decoder(m.ContactEstimate).decode(m.encode(estimate_message(st, out, m.Stamps(), np.zeros((3, 3)))))
    assert msg is not None
    np.testing.assert_allclose(msg.sigma, out.sigma)
    assert msg.rank == out.rank
    # a recording from before the field: the same message without ``sigma`` still decodes (zeros)
    old = msgspec.msgpack.encode({k: v for k, v in msgspec.to_builtins(msg).items() if k != "sigma"})
    dec = m.Decoder(m.ContactEstimate).decode(old)
    assert dec is not None and list(dec.sigma) == [0.0, 0.0, 0.0] and dec.rank == msg.rank


@pytest.mark.slow
@pytest.mark.parametrize("name", ["natural-inertia", "modified-inertia", "force-drift", "force-compatible"])
def test_no_false_detection_in_the_four_experiments_motions(params: RobotParams, name: str) -> None:
    """The paper's four experiments on the emulator (the real estimator on the measured torques,
    the contact law moving the arm): no cycle is detected while the virtual human touches nothing,
    except within 0.1 s (5/K_I, the residual's decay) of its last contact; and every contact is
    detected (most of its cycles: the onset delay and the release's tail are the rest)."""
    from anycontact.experiments.definitions import EXPERIMENTS
    from anycontact.experiments.emulated import run_emulated
    from anycontact.experiments.runner import controller_config

    exp = EXPERIMENTS[name]
    rec = run_emulated(params, exp, controller_config(exp))
    touching = rec.true_link > 0
    near = touching.copy()
    for k in np.nonzero(touching)[0]:
        near[k: k + round(0.1 / T)] = True
    qd = np.abs(np.diff(rec.q, axis=0)) / T
    print(f"\n{name}: {touching.sum()} touching cycles, {rec.detected.sum()} detected, peak |q̇| "
          f"{qd.max():.2f} rad/s (without contact {qd[~near[1:]].max():.2f})")
    assert touching.sum() > 500  # the experiment really had its contacts
    assert not np.any(rec.detected & ~near)
    assert np.count_nonzero(rec.detected & touching) >= 0.9 * touching.sum()


def test_rank_hysteresis_keeps_a_direction_near_the_threshold() -> None:
    """σ_3 between σ_min and σ_min (1 + h): observable when it was last cycle, not when it was not;
    below σ_min never, above the regain level always (the kernel of the single-contact solve)."""
    cfg = EstimatorConfig().force
    lo, hi = cfg.sigma_min, cfg.sigma_min * (1.0 + cfg.sigma_hysteresis)
    rng = np.random.default_rng(4)
    U, _ = np.linalg.qr(rng.normal(size=(7, 3)))
    V, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    r = rng.normal(size=7)
    out = [np.zeros(3), np.zeros((3, 3)), np.zeros(3), np.zeros(7), np.zeros(2), np.zeros(3)]
    for s3, keep, rank in ((0.5 * (lo + hi), 3, 3), (0.5 * (lo + hi), 2, 2), (0.98 * lo, 3, 2), (1.02 * hi, 2, 3)):
        J = (U @ np.diag([0.5, 0.3, s3]) @ V.T).T  # 3 x 7 with singular values 0.5, 0.3, s3
        got = kern.single_contact_force(J, r, lo, False, cfg.damping, *out, hi, keep)
        assert got == rank, (s3, keep, got)
        np.testing.assert_allclose(out[2], [0.5, 0.3, s3], rtol=1e-9)
        # every direction's own estimate, also the unobservable one's: the full least squares in the basis
        np.testing.assert_allclose(out[5], out[1].T @ np.linalg.solve(J @ J.T, J @ r), rtol=1e-9, atol=1e-9)
        # F̂ has no component along an unobservable direction
        assert abs(out[1][:, 2] @ out[0]) < 1e-9 or rank == 3


@pytest.mark.slow
def test_acceleration_torque_gain_removes_the_inertial_share_the_torque_samples_miss(params: RobotParams) -> None:
    """Free motion at 1.5 rad/s, exact model, no contact: r should be 0. With β = 0 it follows
    ≈ 2.5 % of the filtered M_ii q̈_i on A1/A2; the default β takes more than a third of that away
    (rms 0.08 -> 0.035 Nm measured with the first, row form), and a wrong sign makes it worse."""
    rec = em.free_motion_case(params, "table", 1.5, 1, mass_error=0.0)

    def rms(cfg: EstimatorConfig) -> float:
        return float(np.sqrt(np.mean(em.replay(rec, params, cfg).r[20:, :2] ** 2)))

    beta = np.asarray(EstimatorConfig().acceleration_torque_gain)
    without, default = rms(EstimatorConfig(acceleration_torque_gain=(0.0,))), rms(EstimatorConfig())
    wrong = rms(EstimatorConfig(acceleration_torque_gain=tuple(-beta)))
    print(f"\nrms r A1/A2: β = 0 {without:.4f}, default {default:.4f}, -β {wrong:.4f} Nm")
    assert default < 0.65 * without < wrong


@pytest.mark.slow
def test_the_inertial_share_follows_each_joints_own_acceleration(params: RobotParams) -> None:
    """A2 alone moving (1 rad/s peak, exact model, sensor noise on): the missing share of the
    inertial torque appears on A2 only, as β₂ M₂₂ q̈₂. The default (diagonal) form removes it from
    A2; the row form β_i (M q̈)_i puts β₄ M₄₂ q̈₂ (M₄₂ ≈ −0.7 kg m²) onto A4, where the sampled τ_J
    misses nothing (measured with one joint moving at a time: A4's error is 1 % of that coupling)."""
    q0 = np.radians(em.POSES_DEG["home"])
    amplitude = np.zeros(7)
    amplitude[1] = -1.0 / 1.5
    mot = em.CosineMotion(q0, amplitude, 1.5)
    rec = em.record(params, "a2_alone", 0.3 + 2.0 * np.pi / 1.5 + 0.2, q0=q0, motion=lambda t: mot(t - 0.3), seed=3)

    def rms(cfg: EstimatorConfig) -> np.ndarray:
        return np.sqrt(np.mean(em.replay(rec, params, cfg).r[80:] ** 2, axis=0))

    diagonal, without = rms(EstimatorConfig()), rms(EstimatorConfig(acceleration_torque_gain=(0.0,)))
    row = rms(EstimatorConfig(acceleration_torque="row"))
    print(f"\nrms r A2 / A4 [Nm]: β = 0 {without[1]:.4f} / {without[3]:.4f}, diagonal {diagonal[1]:.4f} / "
          f"{diagonal[3]:.4f}, row {row[1]:.4f} / {row[3]:.4f}")
    assert diagonal[1] < 0.8 * without[1]
    assert abs(diagonal[3] - without[3]) < 0.1 * without[3]  # A4: the diagonal form adds nothing there
    assert row[3] > 1.1 * diagonal[3]  # the row form does


@pytest.mark.slow
def test_an_undetectable_step_in_motion_is_not_absorbed_into_the_baseline(params: RobotParams) -> None:
    """The hold-out draw (seed 19, home ±8°, 0.6 rad/s, link masses ±5 % off) whose last 3 N step
    (link 4: 0.57 Nm on A2 against θ_onset,A2 ≈ 0.9 Nm) is below the ±5 % bound: without the edge
    hold (``edge_time_s = 0``) the baseline follows part of the step's rise and its end looks like a
    −0.4 Nm step on A2 (27 cycles detected with no push on); with it A2's baseline stops following
    r from the edge to the release, and nothing is detected outside the pushes, while the
    detectable steps are still seen within 60 ms."""
    rec = em.step_case(params, "home", 0.6, 19, mass_error=0.05, jitter_deg=8.0)
    no_hold = em.replay(rec, params, EstimatorConfig(detection=DetectionConfig(edge_time_s=0.0)))
    assert em.detected_outside_contacts(rec, no_hold) >= 10
    _assert_clean_and_in_time(rec, em.replay(rec, params))


@pytest.mark.slow
def test_a_contacts_end_re_anchors_the_frozen_baseline(params: RobotParams) -> None:
    """The fresh draw of seed 24 (home ±8°, 0.6 rad/s, link masses ±5 % off): the baseline frozen
    through a detected step keeps, after its end, the mass error's drift since the onset in c (within
    the bound, so the latch clears), and the next steps land on that offset. Keeping the frozen
    baseline (``release_reanchor`` off, the detector before this change) misses the last step and
    detects ~50 cycles with no push on; re-anchoring b, Ȳ, M̄q̈ on r, Y, M q̈ at the contact's end
    (joints holding no edge) detects every detectable step within 60 ms and nothing in between."""
    rec = em.step_case(params, "home", 0.6, 24, mass_error=0.05, jitter_deg=8.0)
    frozen = em.replay(rec, params, EstimatorConfig(detection=DetectionConfig(release_reanchor=False)))
    assert em.detected_outside_contacts(rec, frozen) >= 20
    _assert_clean_and_in_time(rec, em.replay(rec, params))


@pytest.mark.slow
def test_the_latch_releases_at_the_onset_level_when_the_baseline_held_an_offset(params: RobotParams) -> None:
    """The fresh draw of seed 28 (table ±8°, 0.6 rad/s, link masses ±5 % off): an undetectable
    link-4 step (0.32 Nm on A4) is followed by A4's baseline, and its release leaves c_A4 ≈ −0.3 Nm
    that the next (detected) step starts from. After that step's release c_A4 still holds the offset,
    above θ_off, and with the baseline frozen while detected the latch never clears (``release_to_
    onset_level`` off: ~50 cycles with no push, to the run's end). Clearing it once r is back at its
    level before the onset detects nothing outside the pushes and every detectable step within 60 ms."""
    rec = em.step_case(params, "table", 0.6, 28, mass_error=0.05, jitter_deg=8.0)
    held = em.replay(rec, params, EstimatorConfig(detection=DetectionConfig(release_to_onset_level=False)))
    assert em.detected_outside_contacts(rec, held) >= 30
    _assert_clean_and_in_time(rec, em.replay(rec, params))


def _assert_clean_and_in_time(rec: em.Recording, tr: em.Trace) -> None:
    """Nothing detected outside the pushes, and each of the (at least 3) detectable steps within 60 ms."""
    onset_base = np.asarray(EstimatorConfig().detection.onset_base)
    assert em.detected_outside_contacts(rec, tr) == 0
    checked = 0
    for c, d in zip(rec.contacts, em.step_delays(rec, tr), strict=True):
        if em.detectable(rec, c, onset_base):
            checked += 1
            assert d <= 0.060, (c, d)
    assert checked >= 3
