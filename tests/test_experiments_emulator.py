"""The same experiment definitions on the elastic emulator, in process, with the estimator algorithm.

V-A (natural inertia), V-B (M_d = diag(20, 3, 10), with the feedback-delay compensation), V-C
(force control drift) and V-D (force control with task compatibility) must pass their checks on the
emulator with the estimated force (true contact point as the perception stand-in). A burst of
robot fallbacks injected into V-D's link-5 hold (what a burst of deadline misses does on the stack)
disturbs the contact and the force loop recovers from it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

import anycontact.hal.sim.emulator  # noqa: F401  (a broken emulator import must fail, not skip)
from anycontact.common.robot_params import load_robot_params
from anycontact.experiments.checks import FALLBACK_SETTLE_S, check_compatible
from anycontact.experiments.definitions import COMPATIBLE, EXPERIMENTS, contact_windows
from anycontact.experiments.emulated import run_emulated
from anycontact.experiments.runner import controller_config, run_experiment

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", ["natural-inertia", "modified-inertia", "force-drift", "force-compatible"])
def test_experiment_on_emulator(name: str, tmp_path) -> None:
    s = run_experiment(EXPERIMENTS[name], "emulator", tmp_path, progress=False, plot=False)
    assert s["passed"], json.dumps(s["checks"], indent=1)
    assert s["counters"]["emulator_bad_commands"] == 0 and s["counters"]["emulator_misses"] == 0


#: [s] V-D link 5: |F̂ − 15 N| back inside 0.5 N this long after a 6-cycle fallback burst (0.09 s
#: measured, lock-step emulator; the earlier push along J_c's weak direction: 0.21 s, with 0.43 N of
#: error before any fallback)
BURST_RECOVERY_S = 0.2


def test_a_fallback_burst_on_link5_is_the_robots_and_the_force_loop_recovers() -> None:
    params = load_robot_params("lwr4")
    exp = COMPATIBLE.for_robot(params)
    _, _, t_hold, _ = contact_windows(exp)[1]
    t_burst, cycles = t_hold - 0.9, 6  # 0.1 s into the link-5 window: the hold_after-th miss on is the hold
    rec = run_emulated(params, exp, controller_config(exp), fallbacks=[(t_burst, cycles)])
    marked = np.flatnonzero(rec.fallback)
    assert len(marked) == cycles and rec.counters["fallback_cycles"] == cycles
    np.testing.assert_allclose(rec.t[marked[0]], t_burst, atol=1e-6)
    # the robot's fallback, not the controller's torque: the contact really lost its control
    err = np.abs(np.linalg.norm(rec.F_hat, axis=1) - 15.0)
    t_end = rec.t[marked[-1]] + rec.t[1] - rec.t[0]
    after = (rec.t >= t_end) & (rec.t <= t_hold)
    assert err[after].max() > 1.0
    late = rec.t[after][err[after] > 0.5]
    assert late.size == 0 or late[-1] - t_end <= BURST_RECOVERY_S, late[-1] - t_end
    static = check_compatible(exp, rec, params)["static"][1]
    assert static["link"] == 5 and static["fallback_cycles"] == cycles
    assert static["excluded_after_fallback"] >= cycles + round(FALLBACK_SETTLE_S / (rec.t[1] - rec.t[0])) - 1
    assert static["max_abs_err_hat_all_N"] > 1.0
