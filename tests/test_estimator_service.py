"""The estimator service as a real process on a real Zenoh fabric (loopback, free port, unique robot).

The test plays robot and perception: it publishes RobotState from the rigid Pinocchio simulation
(a 15 N push on link 6) and ContactLocation at ~30 Hz, and reads the ContactEstimate stream.
"""

from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from test_estimator_sim import Push, RigidLwrSim, hold_controller

from anycontact.common import fabric_auth
from anycontact.common import messages as m
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams
from anycontact.common.timing import span_stats
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, peer_settings, router_settings

ROOT = Path(__file__).resolve().parents[1]
DT = 0.005
Q0 = np.radians([10, 45, 10, -80, 20, 60, 10])

pytestmark = pytest.mark.integration


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _profile(tmp_path: Path, robot: str, endpoint: str, config: dict) -> Path:
    prof = {
        "profile": {"name": "est-test", "robot": robot, "robot_params": "lwr4", "period_s": DT,
                    "run_dir": str(tmp_path / "run")},
        "zenoh": {"router": endpoint},
        "services": {"estimator": {"module": "anycontact.services.estimator", "config": config}},
    }
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(prof))
    return path


def _wait_alive(zs: ZenohSession, key: str, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if proc.poll() is not None:
            raise AssertionError(f"estimator exited early with {proc.returncode}: {proc.stderr.read().decode()}")
        if zs.alive(key, timeout_s=0.3):
            return
        time.sleep(0.1)
    raise AssertionError("estimator never became alive")


@pytest.fixture()
def fabric(tmp_path: Path):
    """A router on a free loopback port, the estimator process, and a peer session for the test."""
    robot = f"est-{uuid.uuid4().hex[:8]}"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    topics = Topics(robot)
    path = _profile(tmp_path, robot, endpoint, {"max_point_age_s": 0.1})
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    with ZenohSession(router_settings(endpoint), handle_signals=False):
        proc = subprocess.Popen(
            [sys.executable, "-m", "anycontact.services.run_service", "estimator", "--config", str(path)],
            cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )
        try:
            # the test plays robot and perception: it tags with the run's key (common/fabric_auth.py)
            with ZenohSession(peer_settings(endpoint), handle_signals=False,
                              auth=fabric_auth.for_run_dir(tmp_path / "run")) as zs:
                _wait_alive(zs, topics.alive("estimator"), proc)
                yield zs, topics, proc
        finally:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait()


def test_one_estimate_per_state_with_force_and_staleness(fabric, params: RobotParams) -> None:
    zs, topics, proc = fabric
    estimates: queue.Queue = queue.Queue()
    statuses: list[m.ServiceStatus] = []
    est_dec, st_dec = m.Decoder(m.ContactEstimate), m.Decoder(m.ServiceStatus)
    sub = zs.subscriber(topics.estimate, lambda s: estimates.put(est_dec.decode_sample(s)))
    sub_status = zs.subscriber(topics.status("estimator"), lambda s: statuses.append(st_dec.decode_sample(s)))
    pub_state = zs.publisher(topics.state)
    pub_contacts = zs.publisher(topics.contacts)
    time.sleep(0.5)  # let the routes settle

    model = LwrModel(params)
    model.update(Q0, np.zeros(7))
    p_link = np.array([0.0, -0.08, 0.03])  # on link 6's sphere
    force = np.array([0.0, 15.0, 0.0])
    sim = RigidLwrSim(params, q=Q0.copy(), pushes=[Push(6, p_link, force, t_on=0.3)])
    law = hold_controller(LwrModel(params), Q0)
    sim.set_torque(law(sim.q, sim.qd, 0.0))
    n_cycles, contacts_until = 260, 200  # perception falls silent at cycle 200
    received: list[m.ContactEstimate] = []
    t_next = time.monotonic()
    for k in range(1, n_cycles + 1):
        # real-time pacing: the point's age is measured on the host clock. After a stall (a loaded
        # host, the service busy) the schedule restarts from now instead of catching up back to back:
        # a burst of cycles would make the 60 cycles after the last report shorter than 0.1 s
        t_next = max(t_next + DT, time.monotonic())
        time.sleep(max(0.0, t_next - time.monotonic()))
        now = time.monotonic_ns()
        if k % 6 == 0 and k <= contacts_until:
            pw = model.point_world(6, p_link)
            loc = m.ContactLocation(robot=topics.robot, frame_seq=k, frame_stamp=now, pub_stamp=now, contacts=[
                m.ContactPoint(link=6, point_link=p_link.tolist(), point_world=pw.tolist(), confidence=1.0)])
            pub_contacts.put(m.encode(loc))
        st = m.RobotState(robot=topics.robot, seq=k, krc_time=sim.t, period=DT, q=sim.q.tolist(),
                          qd=sim.qd.tolist(), tau_J=sim.tau_J.tolist(), stamps=m.Stamps(meas_recv=now),
                          in_torque_mode=True)
        st.stamps.state_pub = time.monotonic_ns()
        pub_state.put(m.encode(st))
        if k == 100:
            pub_state.put(b"\x93garbage")  # malformed: counted and dropped, nothing else happens
        est = estimates.get(timeout=5.0)
        assert est is not None and est.seq == k and est.state.seq == k
        assert est.stamps.meas_recv == now <= est.stamps.est_recv <= est.stamps.est_pub
        received.append(est)
        model.update(sim.q, np.zeros(7))
        sim.step(law(sim.q, sim.qd, sim.t), DT)
    time.sleep(0.3)
    sub.undeclare()
    assert estimates.empty()  # exactly one estimate per state

    on = next(e for e in received if e.detected)
    assert on.state.krc_time - 0.3 <= 3.0 / 50.0  # detection delay ≤ 3/K_I
    settled = received[contacts_until - 2]
    assert settled.detected and not settled.point_stale and settled.link == 6 and settled.rank == 3
    f_hat = np.asarray(settled.F_hat)
    assert np.linalg.norm(f_hat - force) <= max(0.5, 0.05 * np.linalg.norm(force))
    basis = np.asarray(settled.observable).reshape(3, 3)
    np.testing.assert_allclose(basis @ basis.T, np.eye(3), atol=1e-9)
    np.testing.assert_allclose(settled.point_link, p_link)
    # the estimator's diagnostics travel with the estimate
    assert settled.point_status == m.POINT_OK and settled.force_valid and settled.n_contacts == 1
    assert 1 <= settled.isolated_link <= 6 and settled.link_consistent and settled.fit_consistent
    assert settled.detection_ratio > 1.0 and 0.0 <= settled.fit_error < 0.05 * np.abs(np.asarray(settled.r)).max()
    assert np.all(np.asarray(settled.threshold) > 0.0)
    # no report for more than 0.1 s: stale, F̂ not given, the residual still sees the contact
    last = received[-1]
    assert last.point_stale and last.detected and np.all(np.asarray(last.F_hat) == 0.0) and last.rank == 0
    assert last.point_age > 0.1
    assert last.point_status == m.POINT_STALE and not last.force_valid
    before = received[10]
    assert not before.detected and np.all(np.asarray(before.F_hat) == 0.0)
    assert not before.force_valid and before.detection_ratio < 1.0
    # a new robot session (KRC clock and seq start over): the residual restarts, no transient
    sub = zs.subscriber(topics.estimate, lambda s: estimates.put(est_dec.decode_sample(s)))
    for k in range(1, 4):
        st = m.RobotState(robot=topics.robot, seq=k, krc_time=(k - 1) * DT, period=DT, q=Q0.tolist(), qd=[0.0] * 7,
                          tau_J=model.gravity(Q0).tolist(), stamps=m.Stamps(meas_recv=time.monotonic_ns()))
        pub_state.put(m.encode(st))
        est = estimates.get(timeout=5.0)
        assert est.seq == k and not est.detected and np.abs(np.asarray(est.r)).max() < 0.05
    pub_state.put(m.encode(st))  # a duplicate: dropped (no estimate) and counted
    time.sleep(1.5)
    sub.undeclare()
    assert estimates.empty()
    counters = [s for s in statuses if s is not None][-1].counters
    assert counters["decode_errors"] >= 1 and counters["estimates"] == n_cycles + 3
    assert counters["resets"] == 1 and counters["out_of_order"] == 1
    assert counters["callback_errors"] == 0 and counters["link_inconsistent"] == 0
    # every state callback is timed in wall and thread-CPU time (bench loop's per-hop figures)
    span = span_stats({}, counters)["estimator"]
    n = counters["span.estimator.n"]
    assert n == span["wall"]["n"] >= counters["estimates"] and span["cpu"]["n"] == n // 4  # CPU: 1 in 4
    assert 0 < span["cpu"]["p50"] <= span["wall"]["p50"] + 5.0  # µs; CPU time never exceeds wall time
    sub_status.undeclare()
    assert proc.poll() is None
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=10) == 0
