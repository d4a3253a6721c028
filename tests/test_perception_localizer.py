"""Contact localisation from kinect-sim depth frames against known hand placements.

The hand (sphere of hal/sim/mjcf.py) is put on known points of the link capsules at random robot
configurations; kinect-sim renders the scene with Kinect noise; the localiser sees only the depth
image and q. Acceptance (issue 7): median contact-point error ≤ 1.5 cm, right link in ≥ 98 % of the
frames with contact, no contact while the hand is ≥ 10 cm from the robot.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from anycontact.common.perception.geometry import RobotSurface
from anycontact.common.perception.localizer import ContactLocalizer, PerceptionConfig
from anycontact.evaluation import localisation as ev
from anycontact.services.cameras.kinect_sim import KinectSim, KinectSimConfig, pose7

Q_HOME = np.radians([0, 30, 0, -60, 0, 60, 0])
CAM = KinectSimConfig(seed=21)


@pytest.fixture(scope="module")
def sim(params):
    with KinectSim(CAM, params) as s:
        yield s


@pytest.fixture(scope="module")
def localizer(params, sim):
    loc = ContactLocalizer(params, sim.intrinsics, sim.T_world_cam, PerceptionConfig())
    loc.learn_background([sim.render(Q_HOME).depth_mm for _ in range(5)], [Q_HOME] * 5)
    return loc


def run(sim, loc, cases) -> ev.Score:
    score = ev.Score([], [], 0, 0, 0, [])
    for case in cases:
        frame = sim.render(case.q, case.placement.hand, case.placement.forearm)
        res = loc.process(frame.depth_mm, case.q)
        ev.score_frame(score, case.placement, res.contacts, res.elapsed_ns)
    return score


def test_contact_point_accuracy(params, sim, localizer) -> None:
    # hands the camera sees (ground truth by ray casting; a hand hidden by a link cannot be localised)
    cases = ev.sample_cases(
        RobotSurface(params),
        np.random.default_rng(7),
        80,
        Q_HOME,
        np.array(CAM.position),
        accept=ev.hand_in_view(sim),
    )
    score = run(sim, localizer, cases)
    assert score.frames_touch == 80
    assert score.median_error_m <= 0.015, score.median_error_m
    assert score.link_rate >= 0.98, score.link_rate
    assert np.percentile(score.errors_m, 90) < 0.04


def test_no_contact_while_the_hand_is_away(params, sim, localizer) -> None:
    rng = np.random.default_rng(8)
    surface = RobotSurface(params)
    cases = []
    for gap in (0.10, 0.15, 0.25):
        cases += ev.sample_cases(surface, rng, 15, Q_HOME, np.array(CAM.position), gap_m=gap, min_visibility=0.0)
    score = run(sim, localizer, cases)
    assert score.frames_away == 45
    assert score.false_contacts == 0


def test_robot_alone_gives_no_human_and_no_contact(sim, localizer) -> None:
    rng = np.random.default_rng(9)
    for _ in range(10):
        q = Q_HOME + rng.normal(0.0, 0.5, 7)  # far from where the background was learned
        res = localizer.process(sim.render(q).depth_mm, q)
        assert res.contacts == []
        assert res.n_clusters == 0
        assert res.n_robot > 500


def test_static_clutter_is_learned_as_background(params, sim) -> None:
    clutter = pose7([-0.3, -0.7, 0.3])  # something standing in the workspace, away from the robot
    cfg = PerceptionConfig(contact_threshold_m=2.0)  # so that a cluster anywhere would be a "contact"
    plain = ContactLocalizer(params, sim.intrinsics, sim.T_world_cam, cfg)
    res = plain.process(sim.render(Q_HOME, clutter).depth_mm, Q_HOME)
    assert res.n_clusters == 1  # no background model: the clutter is a human candidate
    learned = ContactLocalizer(params, sim.intrinsics, sim.T_world_cam, cfg)
    learned.learn_background([sim.render(Q_HOME, clutter).depth_mm for _ in range(5)], [Q_HOME] * 5)
    for _ in range(5):
        res = learned.process(sim.render(Q_HOME, clutter).depth_mm, Q_HOME)
        assert res.n_clusters == 0 and res.contacts == []


def test_two_humans_give_two_contacts(params, sim, localizer) -> None:
    surface = RobotSurface(params)
    surface.update(Q_HOME)
    link_caps = {int(surface.link[c]): c for c in range(surface.n)}

    def facing_camera(link: int) -> ev.Placement:
        options = [ev.place_hand(surface, link_caps[link], 0.5, ang) for ang in np.linspace(0, 2 * np.pi, 36)]
        options = [pl for pl in options if ev.unambiguous(surface, pl)]
        return max(options, key=lambda pl: ev.visible_from(CAM.position, pl))

    a, b = facing_camera(2), facing_camera(5)
    depth = []
    for pl in (a, b):
        sim.set_state(Q_HOME, pl.hand, pl.forearm)
        depth.append(sim.render_ideal())
    both = sim.noise.apply(np.minimum(depth[0], depth[1]))  # the scene with both humans in it
    res = localizer.process(both, Q_HOME)
    assert sorted(c.link for c in res.contacts) == [2, 5]
    for pl in (a, b):
        c = next(c for c in res.contacts if c.link == pl.link)
        assert np.linalg.norm(c.point_world - pl.contact_world) < 0.03
        assert 0.0 < c.confidence <= 1.0 and c.n_points >= c.n_near > 0
        np.testing.assert_allclose(
            surface.link_pose[c.link][:3, :3] @ c.point_link + surface.link_pose[c.link][:3, 3],
            c.point_world,
            atol=1e-9,
        )


def test_bad_frames(sim, localizer) -> None:
    empty = np.zeros((sim.intrinsics.height, sim.intrinsics.width), np.uint16)
    res = localizer.process(empty, Q_HOME)
    assert res.contacts == [] and res.n_foreground == 0
    with pytest.raises(ValueError):
        localizer.process(np.zeros((10, 10), np.uint16), Q_HOME)


def test_per_pixel_pass_matches_the_array_self_filter(params, sim, localizer) -> None:
    """classify_pixels (robot pixels stop at the first capsule within the margin) against the
    array version of steps 1-4: the same robot pixels, and for every human candidate the same
    nearest capsule and distance as the (N, C) distance matrix gives."""
    rng = np.random.default_rng(5)
    surface = RobotSurface(params)
    cases = ev.sample_cases(surface, rng, 6, Q_HOME, np.array(CAM.position), accept=ev.hand_in_view(sim))
    loc, cfg = localizer, localizer.cfg
    for case in cases:
        depth = sim.render(case.q, case.placement.hand, case.placement.forearm).depth_mm
        small = loc.subsample(depth)
        res = loc.process(depth, case.q)
        flat = small.ravel().astype(np.float64)
        fg = np.flatnonzero((flat > 0) & (small.ravel() < loc.background.threshold_mm.ravel()))
        pts = loc._origin + (flat[fg] * 1e-3)[:, None] * loc._rays_world[fg]
        inside = np.all((pts >= loc._lo) & (pts <= loc._hi), axis=1)
        fg, pts = fg[inside], pts[inside]
        d = surface_at(surface, case.q).distances(pts)
        robot = d.min(axis=1) < cfg.robot_margin_m
        assert res.n_foreground == len(fg)
        np.testing.assert_array_equal(res.robot_pixels, fg[robot])
        n_h = res.n_human
        np.testing.assert_array_equal(loc._human_idx[:n_h], fg[~robot])
        np.testing.assert_allclose(loc._human_dist[:n_h], d[~robot].min(axis=1), atol=1e-9)
        np.testing.assert_array_equal(loc._human_cap[:n_h], d[~robot].argmin(axis=1))


def surface_at(surface: RobotSurface, q: np.ndarray) -> RobotSurface:
    surface.update(q)
    return surface
