"""The virtual human: scenario files, force and spring-damper contacts, visible hand and forearm."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from test_sim_physics import enter_command_mode, run, torque_mode

from anycontact.common.robot_params import load_robot_params
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.human import (
    HAND_RADIUS,
    OTHER_LINK_CLEARANCE,
    ContactSpec,
    Scenario,
    ScenarioGeometryError,
    approach_touch,
    available_scenarios,
    check_scenario,
    hand_centre,
    link_poses_at,
    load_scenario,
    surface_geometry,
)

T = 0.005


def _surface_distance(params, emu: LwrEmulator, p_world: np.ndarray) -> float:
    """Distance [m] from a world point to the robot's surface (all capsules, current pose)."""
    return min(_link_distances(params, emu, p_world).values())


def test_every_shipped_scenario_loads_and_the_paper_links_are_covered():
    names = available_scenarios()
    assert {"paper_force_control_links_3_5_6", "static_pushes_links_4_7", "paper_link6_directions"} <= set(names)
    links = set()
    for name in names:
        sc = load_scenario(name)
        assert sc.contacts, name
        links |= {c.link for c in sc.contacts}
        for c in sc.contacts:
            assert np.linalg.norm(c.direction) == pytest.approx(1.0)
    assert {3, 5, 6} <= links
    static = load_scenario("static_pushes_links_4_7")
    for link in (4, 5, 6, 7):
        dirs = {tuple(c.direction) for c in static.contacts if c.link == link}
        assert len(dirs) >= 6
    forces = [c.force for c in static.contacts]
    assert min(forces) == 5.0 and max(forces) == 30.0


def test_bad_scenarios_are_rejected_clearly():
    with pytest.raises(ValueError, match="link"):
        ContactSpec.from_dict({"link": 9, "t_start": 0, "direction": [1, 0, 0]})
    with pytest.raises(ValueError, match="direction"):
        ContactSpec.from_dict({"link": 3, "t_start": 0, "direction": [0, 0, 0]})
    with pytest.raises(ValueError, match="profile"):
        ContactSpec.from_dict({"link": 3, "t_start": 0, "direction": [1, 0, 0], "profile": "slap"})
    with pytest.raises(ValueError, match="unknown"):
        ContactSpec.from_dict({"link": 3, "t_start": 0, "direction": [1, 0, 0], "forse": 3})
    with pytest.raises(FileNotFoundError):
        load_scenario("no_such_scenario")


def test_force_profile_ramps_holds_and_releases():
    c = ContactSpec.from_dict(
        {"link": 6, "t_start": 1.0, "direction": [0, 2, 0], "force": 10, "ramp_s": 0.2, "hold_s": 1, "release_s": 0.2}
    )
    assert c.envelope(0.99) == 0.0 and c.envelope(1.1) == pytest.approx(0.5)
    assert c.envelope(1.5) == 1.0 and c.envelope(2.3) == pytest.approx(0.5) and c.envelope(2.41) == 0.0


def test_spring_hand_is_unilateral_and_the_robot_can_push_back(params):
    """A stiff robot (position hold) feels k·depth; a floating robot (torque mode) yields to the hand."""
    spec = {
        "link": 6,
        "t_start": 0.7,
        "direction": [0, 1, 0],
        "profile": "spring",
        "stiffness": 2000.0,
        "damping": 40.0,
        "depth": 0.01,
        "ramp_s": 0.3,
        "hold_s": 1.5,
        "release_s": 0.3,
    }
    scenario = Scenario.from_dict({"name": "t", "contact": [spec]})
    stiff = LwrEmulator(EmulatorConfig(), params)
    stiff.set_scenario(scenario)
    for _ in range(round(1.8 / T)):
        stiff.step(None, None)  # monitor mode: the KRC holds the arm stiffly
    f_stiff = np.linalg.norm(stiff.ground_truth().contacts[0].force_world)
    assert 15.0 < f_stiff <= 20.0  # k·depth = 20 N minus the arm's small give

    soft = LwrEmulator(EmulatorConfig(), params)
    cmd, req = enter_command_mode(soft)
    torque_mode(cmd, k=30.0, d=0.7)
    # scenario times are KRC times: start the same hand 0.7 s from now
    soft.set_scenario(Scenario.from_dict({"name": "t", "contact": [{**spec, "t_start": soft.time + 0.7}]}))
    run(soft, cmd, req, 1.8)
    (c,) = soft.ground_truth().contacts
    f_soft = float(np.linalg.norm(c.force_world))
    assert f_soft < 0.6 * f_stiff  # the compliant robot gives way
    assert c.force_world[0] == 0.0 and c.force_world[2] == 0.0 and c.force_world[1] > 0.0
    # after the release the hand lets go completely (never pulls)
    run(soft, cmd, req, 1.0)
    assert soft.ground_truth().contacts == []


def test_hand_and_forearm_are_visible_at_the_contact_and_parked_away_otherwise(params):
    """Pushes on links 3, 5 and 6 as in the paper, shortened: the hand touches, withdraws, parks."""
    contacts = [
        {"link": link, "t_start": t, "direction": d, "force": 15.0, "ramp_s": 0.1, "hold_s": 0.3, "release_s": 0.1,
         "approach_s": 0.3}
        for link, t, d in ((3, 0.6, [0, 1, 0]), (5, 2.0, [0, -1, 0]), (6, 3.4, [1, 0, 0]))
    ]  # fmt: skip
    emu = LwrEmulator(EmulatorConfig(), params)
    emu.set_scenario(Scenario.from_dict({"name": "t", "contact": contacts}))
    seen_links = set()
    parked_checks = 0
    for k in range(round(4.2 / T)):
        emu.step(None, None)
        if k % 5:
            continue
        gt = emu.ground_truth()
        hand_gap = _surface_distance(params, emu, gt.hand_pos) - HAND_RADIUS
        if gt.contacts:
            c = gt.contacts[0]
            seen_links.add(c.link)
            assert np.linalg.norm(gt.hand_pos - c.point_world) == pytest.approx(HAND_RADIUS, abs=1e-3)
            assert hand_gap < 1e-2
            # the forearm lies behind the hand, along -direction (away from the robot)
            d = c.force_world / np.linalg.norm(c.force_world)
            np.testing.assert_allclose(_quat_rotate(gt.forearm_quat, np.array([0.0, 0.0, 1.0])), -d, atol=1e-9)
            assert (gt.forearm_pos - gt.hand_pos) @ d < 0
        elif gt.time < 0.25 or abs(gt.time - 1.55) < 0.1:  # before the first contact, between contacts
            assert hand_gap >= 0.3
            parked_checks += 1
    assert seen_links == {3, 5, 6} and parked_checks > 10
    # the 7-vector poses the robot service publishes (anycontact.common.messages.Pose7: xyz + wxyz)
    gt = emu.ground_truth()
    np.testing.assert_array_equal(gt.hand_pose, np.r_[gt.hand_pos, gt.hand_quat])
    np.testing.assert_array_equal(gt.forearm_pose, np.r_[gt.forearm_pos, gt.forearm_quat])
    # the mocap bodies really moved in the MuJoCo model (what a depth camera renders)
    assert np.allclose(emu.arm.data.mocap_pos[0], emu.human.hand_pos)


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r @ v


def test_push_along_a_link_axis_touches_the_end_cap(params):
    emu = LwrEmulator(EmulatorConfig(), params)
    # at the home pose link 7's axis points along the flange z: push straight down the tool axis
    R = emu.arm.data.xmat[emu.arm.link_body_ids[6]].reshape(3, 3)
    spec = ContactSpec.from_dict({"link": 7, "t_start": 0.0, "direction": list(-R[:, 2])})
    p = emu.human.contact_point_link(spec)
    cap = next(c for c in params.capsules if c.link == 7)
    assert np.linalg.norm(p - cap.b) == pytest.approx(cap.radius) and p[2] > cap.b[2]


def _link_distances(params, emu: LwrEmulator, p_world: np.ndarray) -> dict[int, float]:
    """Distance [m] from a world point to each link's surface (its capsules, current pose)."""
    d = emu.arm.data
    out: dict[int, float] = {}
    for cap in params.capsules:
        if cap.link == 0:
            R, o = np.eye(3), np.zeros(3)
        else:
            b = emu.arm.link_body_ids[cap.link - 1]
            R, o = d.xmat[b].reshape(3, 3), d.xpos[b]
        a, bb = R @ cap.a + o, R @ cap.b + o
        ab = bb - a
        s = 0.0 if ab @ ab < 1e-12 else float(np.clip((p_world - a) @ ab / (ab @ ab), 0, 1))
        dist = float(np.linalg.norm(p_world - (a + s * ab))) - cap.radius
        out[cap.link] = min(out.get(cap.link, np.inf), dist)
    return out


def test_every_shipped_scenario_touches_only_its_link_at_the_start_pose():
    """Validated at load (the emulator's default q0) on the robot the scenario was placed for: the
    hand >= 1 cm from every other link."""
    robots = set()
    for name in available_scenarios():
        params = load_robot_params(load_scenario(name).robot)
        robots.add(params.name)
        sc = load_scenario(name, params)  # raises ScenarioGeometryError if a contact is ambiguous
        assert sc.geometry == "strict", name
        for c in check_scenario(sc, params, link_poses_at(params, params.home_q)):
            assert not c.problems(), (name, c.problems())
            assert c.human_other >= OTHER_LINK_CLEARANCE and abs(c.hand_own) < 1e-3, (name, c)
    assert robots == {"lwr4", "iiwa7"}


@pytest.mark.parametrize("name", ["single_push_link5", "paper_force_control_links_3_5_6"])
def test_shipped_scenario_hand_touches_its_link_alone_for_the_whole_contact(params, name):
    """Run through the scenario (monitor mode: the KRC holds q0, the pushes deflect the arm): at
    every contact frame the hand surface touches the pushed link (no penetration, also for the
    oblique link-3 spring hand) and clears every other link by >= 1 cm."""
    emu = LwrEmulator(EmulatorConfig(scenario=name), params)
    end = max(c.t_end for c in emu.scenario.contacts)
    frames, worst_other, worst_touch = 0, np.inf, 0.0
    while emu.time < end:
        emu.step(None, None)
        gt = emu.ground_truth()
        if not gt.contacts or round(emu.time / T) % 4:
            continue
        frames += 1
        dist = _link_distances(params, emu, gt.hand_pos)
        link = gt.contacts[0].link
        worst_touch = max(worst_touch, abs(dist.pop(link) - HAND_RADIUS))
        worst_other = min(worst_other, min(dist.values()) - HAND_RADIUS)
    assert frames > 100
    assert worst_touch < 1e-3  # the hand lags the moving link by at most one period
    assert worst_other >= OTHER_LINK_CLEARANCE
    assert emu.human.geometry_problems == []


def _old_single_push_link5(tmp_path, **extra) -> str:
    """The pre-validation single_push_link5: +y at the middle of link 5 puts the hand in link 6."""
    lines = ['name = "bad"', *(f"{k} = {v}" for k, v in extra.items()), "[[contact]]", "link = 5",
             "t_start = 1.0", "direction = [0, 1, 0]", "force = 20.0", "s = 0.5"]  # fmt: skip
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def test_an_ambiguous_contact_is_rejected_with_a_clear_message(params, tmp_path):
    path = _old_single_push_link5(tmp_path)
    msg = r"(?s)scenario 'bad'.*contact #0 \(link 5, t_start = 1 s.*the hand is 1[0-9]\.\d mm inside link 6"
    with pytest.raises(ScenarioGeometryError, match=msg):
        load_scenario(path, params)
    with pytest.raises(ScenarioGeometryError, match=msg):  # the emulator checks at its own q0
        LwrEmulator(EmulatorConfig(scenario=path), params)
    # the same contact built in code ("warn"): it runs, and the problem is on record
    emu = LwrEmulator(EmulatorConfig(), params)
    old = {"link": 5, "t_start": 0.1, "direction": [0, 1, 0]}
    emu.set_scenario(Scenario.from_dict({"name": "w", "contact": [old]}))
    assert len(emu.human.geometry_problems) == 1 and "link 6" in emu.human.geometry_problems[0]
    for _ in range(40):
        emu.step(None, None)
    assert emu.ground_truth().contacts  # pushed all the same
    assert len(emu.human.geometry_problems) == 2  # checked again when its hand was placed
    assert "when its hand was placed" in emu.human.geometry_problems[1]
    # "strict" in code raises; "off" does not check
    strict = {"name": "s", "geometry": "strict", "contact": [old]}
    with pytest.raises(ScenarioGeometryError):
        emu.set_scenario(Scenario.from_dict(strict))
    emu.set_scenario(Scenario.from_dict({**strict, "geometry": "off"}))
    assert emu.human.geometry_problems == [] and emu.human.load_checks == []
    with pytest.raises(ValueError, match="geometry"):
        Scenario.from_dict({**strict, "geometry": "maybe"})
    with pytest.raises(ValueError, match="unknown"):
        Scenario.from_dict({**strict, "contacts": []})


def test_other_geometry_faults_are_named(params):
    q0 = params.home_q

    def problems(contact: dict) -> str:
        sc = Scenario.from_dict({"name": "t", "contact": [{"link": 4, "t_start": 1.0, **contact}]})
        return "; ".join(check_scenario(sc, params, link_poses_at(params, q0))[0].problems())

    assert problems({"direction": [0, -1, 0], "s": 0.5}) == ""
    # a point off the surface: the hand cannot touch it
    with pytest.raises(ScenarioGeometryError, match="off the link's surface"):
        problems({"direction": [0, -1, 0], "point_link": [0.0, 0.0, 0.1]})
    # on the surface, but pushed along the surface instead of into it
    assert "must press into the surface" in problems({"direction": [0, 0, 1], "point_link": [0.07, 0.03, 0.1]})
    # from +x the link-4 hand sits in the links 5/6 behind it, and so does the forearm
    p = problems({"direction": [1, 0, 0], "s": 0.0})
    assert "the hand is" in p and "the forearm is" in p and "inside link" in p


def test_compiled_approach_placement_equals_the_python_geometry(params):
    """The hand's approach position (compiled approach_touch) is surface_geometry + hand_centre at the
    link's pose now, for side pushes, pushes along a capsule axis (end caps) and a fixed point_link."""
    emu = LwrEmulator(EmulatorConfig(scenario=None), params)
    arm, hu = emu.arm, emu.human
    rng = np.random.default_rng(3)
    kinds = {"side": 0, "cap": 0, "fixed": 0}
    for trial in range(300):
        arm.data.qpos[:7] = params.home_q + rng.normal(0.0, 0.8, 7)
        mujoco.mj_kinematics(arm.model, arm.data)
        link = int(rng.integers(1, 8))
        body = arm.link_body_ids[link - 1]
        R, o = arm.data.xmat[body].reshape(3, 3), arm.data.xpos[body]
        caps = [c for c in params.capsules if c.link == link]
        cap = caps[0]
        spec = {"link": link, "t_start": 1.0, "direction": list(rng.normal(size=3)), "s": float(rng.uniform())}
        if trial % 3 == 1 and np.linalg.norm(cap.b - cap.a) > 1e-9:  # along the axis: an end cap
            spec["direction"] = list(R @ (cap.b - cap.a) * rng.choice([-1.0, 1.0]) + rng.normal(0.0, 0.05, 3))
        if trial % 3 == 2:  # a fixed point on the capsule's surface
            u = np.cross(cap.b - cap.a, [0.3, 0.5, 0.7]) if np.linalg.norm(cap.b - cap.a) > 1e-9 else np.ones(3)
            spec["point_link"] = list(cap.a + 0.4 * (cap.b - cap.a) + cap.radius * u / np.linalg.norm(u))
        spec = ContactSpec.from_dict(spec)
        pl, nl = surface_geometry(params, spec, R)
        want = hand_centre(R @ pl + o, R @ nl)
        on_cap = any(np.allclose(pl, end + cap.radius * nl) for end in (cap.a, cap.b))
        kinds["fixed" if spec.point_link is not None else "cap" if on_cap else "side"] += 1
        got = np.zeros(3)
        approach_touch(arm.data.xmat, arm.data.xpos, body, hu._approach_constants(spec), spec.direction, got)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert min(kinds.values()) > 20, kinds


def test_a_still_hand_is_not_placed_again_and_nothing_changes(params):
    """Parked before the first push and withdrawn between pushes, the hand's placement is skipped
    (VirtualHuman._still): the hand, the forearm, the mocap bodies and the arm's trajectory stay
    bit-identical to a run that places the hand every period, and the skip does happen."""
    contacts = [
        {"link": link, "t_start": t, "direction": d, "force": 15.0, "ramp_s": 0.1, "hold_s": 0.2, "release_s": 0.1,
         "approach_s": 0.3}
        for link, t, d in ((5, 0.5, [0, -1, 0]), (6, 1.6, [1, 0, 0]))
    ]  # fmt: skip
    sc = Scenario.from_dict({"name": "t", "contact": contacts})
    runs = []
    for every_period in (False, True):
        emu = LwrEmulator(EmulatorConfig(), params)
        emu.set_scenario(sc)
        calls = {"n": 0}
        place = emu.human._set_mocap

        def counted(*a, _place=place, _calls=calls):
            _calls["n"] += 1
            return _place(*a)

        emu.human._set_mocap = counted
        trace, skipped = [], 0
        for _ in range(round(2.6 / T)):
            still = emu.human._still
            if every_period:
                emu.human._still = None  # what the code did before the skip: place every period
            emu.step(None, None)
            skipped += still is not None and not every_period
            d = emu.arm.data
            trace.append(np.r_[emu.human.hand_pos, emu.human.forearm_pos, emu.human.forearm_quat,
                               d.mocap_pos.ravel(), d.mocap_quat.ravel(), d.qpos, d.qvel])  # fmt: skip
        runs.append((np.array(trace), skipped, calls["n"]))
    (a, skipped, parked_calls), (b, _, parked_calls_every) = runs
    np.testing.assert_array_equal(a, b)
    assert skipped > 100  # parked 0-0.2 s, withdrawn and still 1.2-1.3 s and 2.3-2.6 s
    assert parked_calls == 2 and parked_calls_every > 30  # parked: placed once, checked once, then skipped
