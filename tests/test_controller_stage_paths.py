"""The control stage's single-call path for the contact law (model terms, controller output and
safety layer fused into one compiled call) computes exactly what its step-by-step path computes:
model update, law, safety filter as separate calls. Bit-for-bit, in every mode, through a contact,
its release, a guard trip and a guard reset."""

from __future__ import annotations

import inspect

import golden
import numpy as np
import pytest

from anycontact.common.control import kernels as kern
from anycontact.common.control.law import ControlInput, make_law
from anycontact.common.control.modes import OUTPUT_ARGS
from anycontact.common.control.safety import FILTER_ARGS, SafetyConfig
from anycontact.common.control.stage import _CYCLE_FILTER, _CYCLE_OUT, ControlStage
from anycontact.common.robot_params import load_robot_params


def _stages(mode: str) -> tuple[ControlStage, ControlStage]:
    params = load_robot_params("lwr4")
    fused = ControlStage(params, make_law("contact", golden.MODES[mode], params, golden.PERIOD), golden.PERIOD,
                         SafetyConfig())
    plain = ControlStage(params, make_law("contact", golden.MODES[mode], params, golden.PERIOD), golden.PERIOD,
                         SafetyConfig())
    plain._contact = None  # the generic path: LwrModel.update, Law.compute, SafetyLayer.filter
    assert fused._contact is not None
    return fused, plain


@pytest.mark.parametrize("mode", list(golden.MODES))
def test_the_single_call_path_equals_the_step_by_step_path(mode: str) -> None:
    with np.load(golden.DATA) as z:
        inp = {k[len("ctrl_in_"):]: z[k] for k in z.files if k.startswith("ctrl_in_")}
    fused, plain = _stages(mode)
    cf, cp = ControlInput(n=7), ControlInput(n=7)
    n = len(inp["t"])
    trip_at, reset_at = n // 2, n // 2 + 20
    tripped_seen = False
    for k in range(n):
        for c in (cf, cp):
            c.t = float(inp["t"][k])
            c.q[:] = inp["q"][k]
            c.qd[:] = inp["qd"][k]
            if trip_at <= k < trip_at + 3:
                c.qd[6] = 50.0  # far above the joint speed limit: the guard trips
            c.in_torque_mode = True
            c.detected = bool(inp["detected"][k])
            c.link = int(inp["link"][k]) if c.detected else 0
            c.p_link[:] = (0.0, -0.08, 0.0)
            c.F_hat[:] = inp["F"][k]
        if k == reset_at:
            for s in (fused, plain):
                s._pending_reset = True  # as request({"reset_guard": True}) queues it
        a, b = fused.step(cf), plain.step(cp)
        np.testing.assert_array_equal(a, b, err_msg=f"cycle {k}")
        lf, lp = fused.law.ctrl, plain.law.ctrl
        for name in ("x_d", "F_d", "ref_R", "ref_t", "q_hold"):
            np.testing.assert_array_equal(getattr(lf, name), getattr(lp, name), err_msg=f"{name} cycle {k}")
        np.testing.assert_array_equal(lf.ck.x, lp.ck.x)
        assert (lf.phase, lf.law_active, lf.ck.rank) == (lp.phase, lp.law_active, lp.ck.rank)
        assert (fused.safety.tripped, fused.safety.reason) == (plain.safety.tripped, plain.safety.reason)
        tripped_seen |= fused.safety.tripped
    assert tripped_seen and not fused.safety.tripped, "the trace must trip the guard and reset it"
    assert fused.safety.counters == plain.safety.counters
    assert lf.counters == lp.counters and lf.counters["recaptures" if mode.startswith("imp") else "cycles"] > 0


def _parameters(kernel) -> list[str]:
    """A compiled kernel's parameter names, in order."""
    return list(inspect.signature(kernel.py_func).parameters)


def test_the_named_argument_layouts_match_the_kernels_they_feed() -> None:
    """The stage picks single items of the controller's and the safety layer's argument tuples by name
    (OUTPUT_ARGS, FILTER_ARGS): each name list must be the kernel's own parameter list, so that a
    kernel parameter added, removed or reordered fails here instead of feeding a wrong array."""
    assert list(OUTPUT_ARGS) == _parameters(kern.controller_output)
    assert list(FILTER_ARGS) == _parameters(kern.safety_filter)[10:]
    picked = [*_CYCLE_OUT(OUTPUT_ARGS), "tripped", *_CYCLE_FILTER(FILTER_ARGS)]  # the getters applied to the names
    assert picked == _parameters(kern.control_cycle_at)[2:]
    assert set(kern.CYCLE_ARRAYS).isdisjoint(picked)  # a table array is never also an argument
