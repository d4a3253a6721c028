"""The controller service on a real Zenoh fabric: commands per estimate, and the config queryable."""

from __future__ import annotations

import json
import socket
import threading
import time
import uuid

import numpy as np
import pytest
import zenoh

from anycontact.common import fabric_auth
from anycontact.common import messages as m
from anycontact.common.profile import parse_profile
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, router_settings
from anycontact.services.controller.service import ControllerService
from anycontact.services.runtime import ServiceContext

pytestmark = pytest.mark.integration
Q0 = np.radians([0, 30, 0, -60, 0, 60, 0])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture()
def fabric(tmp_path):
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    robot = f"ctrltest-{uuid.uuid4().hex[:8]}"
    prof = parse_profile({
        "profile": {"name": "t", "robot": robot, "period_s": 0.005, "run_dir": str(tmp_path)},
        "zenoh": {"router": endpoint},
        "services": {"controller": {"module": "anycontact.services.controller", "config": {
            "input": "estimate", "law": "contact", "safety": {"v_max": 1.0},
            "laws": {"contact": {"mode": "impedance"}},
        }}},
    })
    # the test plays estimator and operator: it tags with the run's key (common/fabric_auth.py)
    hub = ZenohSession(router_settings(endpoint), handle_signals=False, auth=fabric_auth.for_run_dir(tmp_path)).open()
    svc = ControllerService(ServiceContext(prof, prof.service("controller")))
    th = threading.Thread(target=svc.run, daemon=True)
    th.start()
    try:
        topics = Topics(robot)
        deadline = time.monotonic() + 10
        while not hub.alive(topics.alive("controller"), 0.2):
            assert time.monotonic() < deadline, "controller did not come up"
        yield hub, topics, svc
    finally:
        svc.stop.set()
        th.join(timeout=10)
        hub.close()


def _query(hub: ZenohSession, key: str, payload: bytes | None) -> tuple[bool, dict]:
    for reply in hub.get(key, payload, timeout_s=3.0):
        if reply.ok is not None:
            return True, json.loads(reply.ok.payload.to_bytes())
        return False, json.loads(reply.err.payload.to_bytes())
    raise AssertionError("no reply")


def _estimate(seq: int, detected: bool, F: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> bytes:
    st = m.StateEcho(seq=seq, krc_time=seq * 0.005, period=0.005, q=Q0.tolist(), in_torque_mode=True)
    est = m.ContactEstimate(seq=seq, state=st, detected=detected, link=6 if detected else 0,
                            point_link=[0.0, -0.08, 0.0], F_hat=list(F), point_stale=not detected,
                            force_valid=detected, point_status=m.POINT_OK if detected else m.POINT_MISSING)
    return m.encode(est)


def test_commands_and_validated_runtime_changes(fabric) -> None:
    hub, topics, svc = fabric
    got: list[m.TorqueCommand] = []
    dec = m.Decoder(m.TorqueCommand)
    sub = hub.subscriber(topics.command("controller"), lambda s: got.append(dec.decode_sample(s)))
    pub = hub.publisher(topics.estimate)
    key = topics.config("controller")
    try:
        time.sleep(0.3)
        for k in range(1, 21):
            pub.put(_estimate(k, detected=False))
            time.sleep(0.005)
        deadline = time.monotonic() + 3
        while len(got) < 20 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert [c.seq for c in got[:20]] == list(range(1, 21))
        assert all(c.law == "contact" and np.all(np.isfinite(c.tau)) for c in got)

        ok, rep = _query(hub, key, None)
        assert ok and rep["mode"] == "impedance" and rep["phase"] == "free"
        # refused: nothing changes
        for bad, msg in (({"mode": "dance"}, "unknown mode"), ({"impedance": {"M_d": [20, 3]}}, "shape"),
                         ({"force": {"K_f": [[1, 2, 0], [2, 1, 0], [0, 0, 1]]}}, "positive definite")):
            ok, rep = _query(hub, key, json.dumps(bad).encode())
            assert not ok and msg in rep["error"]
        ok, rep = _query(hub, key, b"{not json")
        assert not ok and "JSON" in rep["error"]
        ok, rep = _query(hub, key, None)
        assert rep["mode"] == "impedance" and rep["config"]["impedance"]["M_d"] == "natural"
        # accepted: applied at the next cycle
        result: dict = {}
        change = json.dumps({"impedance": {"M_d": [20, 3, 10]}}).encode()
        t = threading.Thread(target=lambda: result.update(zip(("ok", "rep"), _query(hub, key, change), strict=True)))
        t.start()
        seq = 100
        while t.is_alive():
            seq += 1
            pub.put(_estimate(seq, detected=False))
            time.sleep(0.005)
        assert result["ok"] and result["rep"]["applied"]
        assert result["rep"]["config"]["impedance"]["M_d"][1][1] == 3.0
        # a detected contact moves the controller into the contact phase
        for _ in range(10):
            seq += 1
            pub.put(_estimate(seq, detected=True, F=(5.0, 0.0, 0.0)))
            time.sleep(0.005)
        time.sleep(0.1)
        ok, rep = _query(hub, key, None)
        assert rep["phase"] == "contact" and rep["contact_link"] == 6
        assert svc.counters["law_errors"] == 0
    finally:
        sub.undeclare()
        pub.undeclare()


def test_bad_payload_never_reaches_the_law(fabric) -> None:
    hub, topics, svc = fabric
    pub = hub.publisher(topics.estimate)
    try:
        time.sleep(0.2)
        pub.put(b"\x00garbage")
        pub.put(zenoh.ZBytes(b""))
        time.sleep(0.3)
        assert svc.decode_errors() >= 1 and svc.counters["law_errors"] == 0
    finally:
        pub.undeclare()
