"""The address-table calls (anycontact.common.array_table): the estimator's cycle through its tables
computes exactly what the kernels compute with every array passed, and the tables never go stale."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from anycontact.common.array_table import AddressTable
from anycontact.common.estimation import kernels as kern
from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint
from anycontact.common.robot_params import load_robot_params


def test_the_table_refuses_arrays_it_cannot_read() -> None:
    with pytest.raises(ValueError, match="layout"):
        AddressTable([np.zeros(3, dtype=np.float32)], "f")
    with pytest.raises(ValueError, match="layout"):
        AddressTable([np.zeros((3, 4))[:, ::2]], "f")  # not contiguous
    with pytest.raises(ValueError, match="layout"):
        AddressTable([np.zeros(3)], "i")
    with pytest.raises(ValueError, match="2 arrays but 1"):
        AddressTable([np.zeros(3), np.zeros(3)], "f")
    t = AddressTable([np.zeros((2, 3)), np.zeros(4, dtype=np.int64), np.asfortranarray(np.zeros((3, 5)))], "fiF")
    assert t.table[0, 1:3].tolist() == [2, 3] and t.table[1, 1] == 4 and t.table[2, 1:3].tolist() == [3, 5]
    assert t.table[0, 0] == t.arrays[0].ctypes.data


def _direct_step(est: ContactEstimator, t: float, now_ns: int, q, qd, tau) -> None:
    """What ContactEstimator.step computed before the address tables: every array an argument."""
    prep = est.kernel_arrays(kern.PREPARE_ARRAYS)
    kern.estimator_prepare(float(t), q, qd, *prep)
    est.model.dynamics()
    links, plink, meta = est._point_arrays
    named = dict(zip(kern.CYCLE_ARRAYS, est.kernel_arrays(kern.CYCLE_ARRAYS), strict=True))
    named.update(pt_link=links, pt_p=plink, pt_meta=meta, basis=est.out.basis, sigma=est.out.sigma)
    names = list(inspect.signature(kern.estimator_cycle.py_func).parameters)[3:]
    kern.estimator_cycle(float(t), int(now_ns), tau, *[named[k] for k in names])


def _emulated_inputs(cycles: int):
    from anycontact.bench.estimator import record

    return record(cycles, 0.005)


def test_the_table_path_equals_the_direct_kernels_bit_for_bit() -> None:
    params = load_robot_params()
    a, b = ContactEstimator(params), ContactEstimator(params)
    rows = _emulated_inputs(240)
    detected = 0
    for k, (t, stamp, q, qd, tau, points, _payload) in enumerate(rows):
        if k == 150:  # a restart in the middle: the tables must still point at the live arrays
            a.reset()
            b.reset()
        if points is not None:
            a.set_contact_points(points)
            b.set_contact_points(points)
        a.step(t, stamp, q, qd, tau)
        _direct_step(b, t, stamp, q, qd, tau)
        for name in ("r", "threshold_on", "force", "point_world", "sigma", "basis"):
            np.testing.assert_array_equal(getattr(a.out, name), getattr(b.out, name), err_msg=f"{name} at {k}")
        np.testing.assert_array_equal(a._out_f, b._out_f)
        np.testing.assert_array_equal(a._out_i, b._out_i)
        detected += int(a._out_i[kern.OI_DETECTED])
    assert detected > 10, "the run must contain a detected contact"
    assert a.out.force_valid and np.linalg.norm(a.out.force[0]) > 1.0


def test_the_tables_stay_on_the_estimators_arrays() -> None:
    """Reset, a multi-contact report (resizes the basis) and back: no array behind a table is rebound."""
    params = load_robot_params()
    est = ContactEstimator(params)
    q = np.asarray(params.home_q, dtype=float)
    tau = est.model.gravity(q) + 1.0
    two = [ContactPoint(5, np.array([0.0, 0.05, 0.1]), 0), ContactPoint(7, np.array([0.0, 0.0, 0.05]), 0)]
    for k in range(30):
        if k == 5:
            est.set_contact_points(two)
        if k == 15:
            est.set_contact_points(two[:1])
        if k == 20:
            est.reset()
        est.step(k * 0.005, k * 5_000_000, q, q * 0.0, tau)
    assert est.out.n_contacts == 1
    assert est._prepare_table.stale(est.kernel_arrays(kern.PREPARE_ARRAYS)) == []
    assert est._cycle_table.stale(est.kernel_arrays(kern.CYCLE_ARRAYS)) == []


def test_the_control_stage_table_stays_on_its_arrays_through_mode_changes() -> None:
    """Hold -> force -> force (compatible) -> impedance at run time, each with a contact, and a guard reset: the contact
    law's address table still points at the arrays its owners hold, and the output stays finite."""
    from anycontact.common.control.law import ControlInput, make_law
    from anycontact.common.control.safety import SafetyConfig
    from anycontact.common.control.stage import ControlStage

    params = load_robot_params()
    stage = ControlStage(params, make_law("contact", {"mode": "hold"}, params, 0.005), 0.005, SafetyConfig())
    inp = ControlInput(n=params.n)
    inp.q[:] = params.home_q
    inp.in_torque_mode = True
    changes = ({}, {"mode": "force"}, {"force": {"compatible": True}}, {"mode": "impedance"}, {"reset_guard": True})
    for k, req in enumerate(changes):
        if req:
            stage.request(req, wait_s=0.0)
        for i in range(20):
            inp.t = (k * 20 + i) * 0.005
            inp.detected = 5 <= i < 10
            inp.link = 6 if inp.detected else 0
            inp.p_link[:] = (0.0, -0.08, 0.0)
            inp.F_hat[:] = (0.0, 3.0, 0.0) if inp.detected else 0.0
            tau = stage.step(inp)
            assert np.all(np.isfinite(tau))
    ctrl = stage._contact
    assert ctrl is not None and ctrl.config.mode == "impedance" and ctrl.config.force.compatible
    law, detected = ctrl.plan(inp)
    fresh = stage.cycle_arrays(ctrl.output_args(stage.model, inp, law, detected))
    assert stage._cycle_table.stale(fresh) == []


def test_the_compiled_velocity_filter_equals_its_numpy_form_bit_for_bit() -> None:
    """VelocityFilter.update (one compiled call) against the numpy operations it replaced, through
    lost measurements, a gap (restart) and a reset."""
    import math

    from anycontact.common.estimation.velocity import VelocityFilter

    T, fc, max_gap = 0.005, 40.0, 10
    alpha = T / (T + 1.0 / (2.0 * math.pi * fc))
    f = VelocityFilter(T, fc, max_gap=max_gap)
    qd, q_prev, raw, started = np.zeros(7), np.zeros(7), np.zeros(7), False
    rng = np.random.default_rng(3)
    q = np.zeros(7)
    for k in range(400):
        periods = 2 if k % 37 == 0 else (50 if k == 200 else 1)
        q = q + rng.normal(0.0, 1e-3, 7) * periods
        if k == 300:
            f.reset()
            started, qd[:] = False, 0.0
        got = f.update(q, periods)
        if not started or periods <= 0 or periods > max_gap:  # the numpy form, as it was
            q_prev[:] = q
            qd[:] = 0.0
            started = True
        else:
            np.subtract(q, q_prev, out=raw)
            raw *= 1.0 / (periods * T)
            raw -= qd
            raw *= alpha
            qd += raw
            q_prev[:] = q
        np.testing.assert_array_equal(got, qd, err_msg=f"cycle {k}")
    assert np.abs(qd).max() > 0.01
