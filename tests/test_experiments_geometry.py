"""The force experiments push where the arm is well conditioned (anycontact/experiments/geometry.py).

V-D's link-5 push once ran along the contact Jacobian's weakest direction (lever arm 0.13 m, force-loop
inertia 54 kg): 0.45 of the 0.5 N bound in lock step, ringing for seconds after robot fallbacks, and
following the receding hand drove σ_3 under the estimator's 7 cm (rank 2, F̂ 15 -> 4.7 N, the guard
tripped on the stack). These checks fail for that placement and hold for every full-rank push of the
force experiments on both robots.
"""

from __future__ import annotations

import dataclasses

import pytest

from anycontact.common.estimation.estimator import EstimatorConfig
from anycontact.common.robot_params import load_robot_params
from anycontact.experiments.definitions import COMPATIBLE, DRIFT
from anycontact.experiments.geometry import push_conditioning

SIGMA_MIN = EstimatorConfig().force.sigma_min  # [m]
#: a push's lever arm at least this times sigma_min (residual noise on F̂ at most 1 / (2 sigma_min) per Nm)
LEVER_MARGIN = 2.0
#: after following the hand back by its depth, J_c's smallest singular value at least this times sigma_min
FOLLOW_MARGIN = 1.3


def _full_rank(pc) -> bool:
    return pc.sigma[2] > SIGMA_MIN


@pytest.mark.parametrize("robot", ["lwr4", "iiwa7"])
@pytest.mark.parametrize("exp", [COMPATIBLE, DRIFT], ids=lambda e: e.name)
def test_full_rank_pushes_are_well_conditioned_and_stay_so(robot: str, exp) -> None:
    params = load_robot_params(robot)
    judged = 0
    for k in range(len(exp.contacts)):
        pc = push_conditioning(params, exp, k)
        if not _full_rank(pc):  # a rank-2 point on purpose (V-D's link 3: |F̂| = 15 N while |F| is larger)
            continue
        judged += 1
        assert pc.sigma_d >= LEVER_MARGIN * SIGMA_MIN, (robot, exp.name, k, pc)
        if exp is COMPATIBLE:  # V-D follows its hands; V-C's X push is meant to drive the arm away (12 cm)
            assert pc.sigma_min_followed >= FOLLOW_MARGIN * SIGMA_MIN, (robot, exp.name, k, pc)
    assert judged >= 1


def test_the_old_link5_push_fails_these_checks() -> None:
    params = load_robot_params("lwr4")
    cs = list(COMPATIBLE.contacts)
    cs[1] = {**cs[1], "direction": [0.6, 0.0, -0.8]}
    old = push_conditioning(params, dataclasses.replace(COMPATIBLE, contacts=tuple(cs)), 1)
    new = push_conditioning(params, COMPATIBLE, 1)
    assert old.sigma_d < LEVER_MARGIN * SIGMA_MIN and old.sigma_min_followed < FOLLOW_MARGIN * SIGMA_MIN, old
    assert new.lambda_d < 0.3 * old.lambda_d, (old, new)  # a lighter force loop: it settles faster
