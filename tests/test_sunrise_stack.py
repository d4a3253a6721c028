"""The sim-iiwa stack (deploy/profiles/sim-iiwa.toml) through the launcher: real processes, real Zenoh, real UDP.

The emulated Sunrise cabinet (sim_bridge, protocol "sunrise", LBR iiwa 7), the robot service's Sunrise backend
and a controller (the test's light chain: the joint damping law on the robot state, to keep CI's time down;
the demo runs the full chain): the emulated application starts its torque overlay by itself, the session must
reach COMMANDING_ACTIVE, the robot service must be in torque command mode (the controller's commands obeyed)
and the arm must stay where it started (no human in this run).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from stack import Collector, Stack

from anycontact.common import messages as m
from anycontact.common.profile import load_profile
from anycontact.common.robot_params import load_robot_params
from anycontact.hal.sunrise.schema import SessionState
from anycontact.security.lab import processes_of

SERVICES = ["sim_bridge", "robot", "controller"]

# a launched stack: an integration test (3.11's run, on a machine it has to itself), not a unit test
pytestmark = pytest.mark.integration


def test_sim_iiwa_reaches_commanding_active_and_holds_the_arm(tmp_path: Path) -> None:
    prof = load_profile("sim-iiwa")
    assert prof.robot_params == "iiwa7"
    # the test's light chain (tests/stack.py's), no human, and the cabinet in lock step: its quality then
    # does not depend on this shared host's load (real-time pacing is the demo's and test_sunrise_emulator's)
    prof.services["controller"].config.update({"input": "state", "law": "joint_damping"})
    prof.services["controller"].after = ["robot"]
    prof.services["sim_bridge"].config.pop("scenario", None)
    prof.services["sim_bridge"].config["pacing"] = "lockstep"
    path = prof.save_json(tmp_path / "sim-iiwa-light.json")
    s = Stack(tmp_path, profile=str(path), only=",".join(SERVICES), light=False)
    states = Collector(m.RobotState)
    try:
        zs = s.connect()
        zs.subscriber(s.topics.state, states)
        s.wait_alive(SERVICES, timeout_s=120)
        s.wait_commanding(timeout_s=60)
        states.clear()
        s.timing.clear()
        time.sleep(2.0)
        items = s.timing.snapshot()
        seen = states.snapshot()
        # 2 s at 5 ms: 400 cycles; a loaded host delivers fewer, a stalled loop none
        assert len(items) >= 150 and len(seen) >= 150, (len(items), len(seen))
        commanding = [t for t in items if t.commanding]
        assert len(commanding) >= 0.9 * len(items)  # the overlay stays active
        served = [t for t in commanding if t.deadline_met]
        # the controller's command in time in most cycles on a quiet host; a loaded CI box serves fewer (each
        # miss gets the robot's fallback), a chain that cannot answer none
        assert len(served) >= 0.1 * len(commanding), (len(served), len(commanding))
        home = np.asarray(load_robot_params("iiwa7").home_q)
        q = np.array([x.q for x in seen])
        assert np.max(np.abs(q - home)) < np.radians(1.0), np.degrees(np.max(np.abs(q - home), axis=0))
        deadline = time.monotonic() + 5.0
        while "sunrise_session_state" not in s.status.get("sim_bridge", m.ServiceStatus()).counters:
            assert time.monotonic() < deadline, "no sim_bridge status with the Sunrise counters"
            time.sleep(0.2)
        bridge = s.status["sim_bridge"].counters
        assert bridge["sunrise_session_state"] == SessionState.COMMANDING_ACTIVE
        assert bridge["sunrise_overlays_active"] >= 1
        robot = s.status["robot"].counters
        assert robot.get("send_errors", 0) == 0
    finally:
        s.close()
        assert processes_of(str(s.run_dir)) == []
