"""Perception against the emulator's ground truth over EVERY shipped scenario (hal/sim/scenarios).

The emulator runs lock-step through a scenario; kinect-sim renders its true state; the localiser
gets the depth frames and the *measured* joint positions. Frames are sorted with ground truth
(anycontact/evaluation/localisation.py): localisable contact frames (hand in view, the human clear of
other links) are scored against the acceptance of issue 7 — median contact-point error ≤ 1.5 cm,
right link in ≥ 98 % — and frames with the human ≥ 10 cm from the robot must report no contact.
Occluded and geometrically ambiguous frames are counted and printed, not scored.

Frames are sub-sampled (one every 0.25 s of emulator time) to keep the test short; the full table
at 10 Hz is ``anycontact bench perception --scenarios-only`` (JSON in .bench/perception.json).
A new scenario file is picked up automatically; the per-scenario minimum counts make sure every
scenario really exercises both touching and away frames.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

from anycontact.common.robot_params import load_robot_params
from anycontact.evaluation import localisation as ev
from anycontact.hal.sim.human import available_scenarios, load_scenario

pytestmark = pytest.mark.slow

FRAME_PERIOD_S = 0.25


def test_every_shipped_scenario_is_covered() -> None:
    assert len(available_scenarios()) >= 7  # the seven shipped at the time of writing


@pytest.mark.parametrize("name", available_scenarios())
def test_localisation_over_shipped_scenario(name: str) -> None:
    params = load_robot_params(load_scenario(name).robot)  # on the robot the scenario was placed for
    s = ev.evaluate_scenarios(params, [name], frame_period_s=FRAME_PERIOD_S, seed=5)[name]
    row = ev.scenario_row(s)
    print("\n" + ev.format_scenario_table({name: row}))
    sc = s.score
    assert sc.frames_touch >= 5 and sc.frames_away >= 3, row
    assert np.median(sc.errors_m) <= 0.015, row
    assert sc.link_rate >= 0.98, row
    assert sc.false_contacts == 0, row
    # the occluded/ambiguous frames are few: the scenarios are meant to be seen by the camera
    assert s.occluded + s.ambiguous <= 0.25 * s.contact_frames, row
