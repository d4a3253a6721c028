"""The estimator's force table end to end with perception's contact point (issue 7, second check).

anycontact/evaluation/force_check.py: one emulator run through static pushes at the estimator
table's pose; two estimators read the same measurements, one fed the ground-truth contact point,
one fed the point the perception localiser finds in the kinect-sim depth image of the emulator's
true state (30 Hz, 2 cycles late, capture-stamped). The pushes are chosen so the comparison means
something: the estimator observes the force (rank 3, σ_min of J_c ≥ 1.4 x its threshold), the
camera sees the hand and the touched link is unambiguous. Run with ``-s`` for the table; the
full table (every selected push) is ``anycontact bench perception_force``.

Bounds: the estimator table's own, |F̂ − F| ≤ max(0.5 N, 5 % |F|), for both point sources, and
perception's point within 1.5 cm of the truth on the right link in ≥ 90 % of the window's cycles.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from anycontact.common.estimation.estimator import EstimatorConfig
from anycontact.common.robot_params import RobotParams
from anycontact.evaluation import force_check as fc
from anycontact.services.cameras.kinect_sim import KinectSim, KinectSimConfig


@pytest.fixture(scope="module")
def sim(params: RobotParams):
    with KinectSim(KinectSimConfig(seed=5), params) as s:
        yield s


@pytest.fixture(scope="module")
def candidates(params: RobotParams, sim) -> list[fc.Candidate]:
    return fc.select_pushes(params, sim)


def test_push_selection_keeps_observable_visible_pushes_on_links_4_to_6(candidates) -> None:
    kept = [c for c in candidates if c.kept]
    assert {c.link for c in kept} >= {4, 5, 6}, [(c.link, c.direction, c.reason) for c in candidates]
    for c in kept:
        assert c.sigma_min_m >= fc.SIGMA_MARGIN * EstimatorConfig().force.sigma_min and c.hand_pixels >= 300
        assert c.clearance_m >= 0.02 and c.facing >= 0.2


def test_push_selection_rejects_the_pushes_perception_cannot_localise(candidates) -> None:
    """The pushes of the first version of this test: (4,+y) puts the hand inside link 3, (6,-x)
    touches the far side of the wrist (hidden from the camera) and (7,-y) puts it inside link 5."""
    by = {(c.link, c.direction): c for c in candidates}
    for key in ((4, (0, 1, 0)), (6, (-1, 0, 0)), (7, (0, -1, 0))):
        assert not by[key].kept and by[key].reason, by[key]


@pytest.mark.slow
def test_force_table_with_perception_points_matches_ground_truth_points(params, sim, candidates) -> None:
    pushes = fc.pushes_of(candidates, max_pushes=6)
    table = fc.run_force_table(params, pushes, sim)
    print("\n" + fc.format_table(table))
    k_i = EstimatorConfig().residual.gains(7).max()
    assert table.frames_with_contact >= 0.95 * table.frames
    for r in table.rows:
        bound = max(0.5, 0.05 * r.force_n)
        assert r.truth_rank == 3 and r.perception_rank == 3, r
        assert r.truth_force_error_n <= bound, r
        assert r.perception_right_link >= 0.9, r
        assert r.perception_point_error_m <= 0.015, r
        assert r.perception_force_error_n <= bound, r
        assert r.perception_point_age_s <= 0.06, r  # 2 cycles + at most one frame period
        assert r.detection_delay_s <= 3.0 / k_i and r.released, r
    errs = np.array([r.perception_force_error_n for r in table.rows])
    assert np.isfinite(errs).all()
