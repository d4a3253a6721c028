"""The session factory on real Zenoh sessions: hub + peers on free loopback ports, per-stream QoS,
liveliness per service, and garbage on a stream counted by the receiving service's decoder."""

from __future__ import annotations

import threading
import time
import uuid

import pytest
import zenoh

from anycontact.common import messages as m
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import (
    QOS_BULK,
    QOS_CONTROL,
    QOS_RECORD,
    ZenohSession,
    ZenohSettings,
    peer_settings,
    qos_for,
    router_settings,
    services_alive,
)
from anycontact.launcher.supervisor import resolve_router

pytestmark = pytest.mark.integration


def test_settings_validation_and_qos_table() -> None:
    with pytest.raises(ValueError):
        ZenohSettings(mode="mesh")
    with pytest.raises(ValueError):
        ZenohSettings(connect=["127.0.0.1:7447"])
    ZenohSettings(config_file="deploy/zenoh/peer-loopback.json5").zenoh_config()
    t = Topics("q1")
    assert qos_for(t.command()) is QOS_CONTROL and qos_for(t.state) is QOS_CONTROL
    assert qos_for(t.depth()) is QOS_BULK and qos_for(t.ground_truth) is QOS_RECORD
    assert QOS_CONTROL.congestion_control == zenoh.CongestionControl.DROP and QOS_CONTROL.express


def test_config_file_per_identity_and_tx_queues(tmp_path) -> None:
    """``{service}`` in config_file names each service's own JSON5; the fields apply on top of it."""
    import json
    import shutil

    from anycontact.common.profile import parse_profile
    from anycontact.common.zenoh_session import TX_QUEUE_BATCHES, router_settings
    from anycontact.services.runtime import ServiceContext

    for ident in ("robot", "router"):
        shutil.copy("deploy/zenoh/peer-loopback.json5", tmp_path / f"{ident}.json5")
    prof = parse_profile({"profile": {"name": "t", "robot": "cf"},
                          "zenoh": {"mode": "client", "connect": ["tcp/127.0.0.1:1"], "listen": [],
                                    "config_file": str(tmp_path / "{service}.json5")},
                          "services": {"robot": {"module": "anycontact.services.robot"}}})
    s = ServiceContext(prof, prof.service("robot")).zenoh_settings()
    assert s.config_file == str(tmp_path / "robot.json5") and "{service}" in prof.zenoh.config_file
    conf = s.zenoh_config()
    assert json.loads(conf.get_json("mode")) == "client"
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    for k, v in TX_QUEUE_BATCHES.items():
        assert json.loads(conf.get_json(k)) == v
    with pytest.raises(ValueError, match="service"):
        prof.zenoh.zenoh_config()  # an unsubstituted placeholder is refused, not opened as a file name
    from anycontact.common.zenoh_session import SHARED_MEMORY

    shm_key = "transport/shared_memory/enabled"
    assert json.loads(ZenohSettings().zenoh_config().get_json(shm_key)) is SHARED_MEMORY[shm_key] is True
    (tmp_path / "no-shm.json5").write_text('{transport: {shared_memory: {enabled: false}}}')
    assert json.loads(ZenohSettings(config_file=str(tmp_path / "no-shm.json5")).zenoh_config().get_json(shm_key)) \
        is False  # a config file's own shared-memory choice is kept
    hub = router_settings(["tcp/127.0.0.1:2"], str(tmp_path / "{service}.json5"))
    assert hub.config_file == str(tmp_path / "router.json5") and hub.mode == "router"
    assert json.loads(hub.zenoh_config().get_json("listen/endpoints")) == ["tcp/127.0.0.1:2"]


def test_hub_peers_pubsub_liveliness_and_bad_payloads() -> None:
    topics = Topics(f"s-{uuid.uuid4().hex[:8]}")
    hub_ep = resolve_router("tcp/127.0.0.1:0")
    got: list[m.TorqueCommand] = []
    ev = threading.Event()
    dec = m.Decoder(m.TorqueCommand)

    def on_cmd(sample) -> None:
        msg = dec.decode_sample(sample)
        if msg is not None:
            got.append(msg)
            ev.set()

    with ZenohSession(router_settings(hub_ep), handle_signals=False) as hub, \
            ZenohSession(peer_settings(hub_ep), handle_signals=False) as a, \
            ZenohSession(peer_settings(hub_ep), handle_signals=False) as b:
        b.subscriber(topics.command(), on_cmd)
        b.declare_token(topics.alive("controller"))
        pub = a.publisher(topics.command())
        time.sleep(0.5)
        wrong_version = m.encode(m.TorqueCommand(seq=1)).replace(b"\xa1v" + bytes([m.SCHEMA_VERSION]), b"\xa1v\x09")
        for junk in (b"", b"\x00\x01", wrong_version):
            pub.put(junk)
        pub.put(m.encode(m.TorqueCommand(seq=7, tau=[1.0] * 7, producer="controller")))
        assert ev.wait(5.0)
        assert got[0].seq == 7 and got[0].tau == [1.0] * 7
        assert dec.errors == 3 and len(got) == 1
        assert services_alive(hub, topics) == ["controller"]
        b.close()  # closing removes the token
        end = time.monotonic() + 5
        while services_alive(hub, topics) and time.monotonic() < end:
            time.sleep(0.1)
        assert services_alive(hub, topics) == []


def _depth_sized_puts(shm_at_publisher: bool) -> tuple[int, int, int]:
    """12 depth-sized frames from one project peer to another through the hub (shm_frames.py)."""
    from shm_frames import send_frames

    from anycontact.common.zenoh_session import SHARED_MEMORY

    topics = Topics(f"shm-{uuid.uuid4().hex[:8]}")
    hub_ep = resolve_router("tcp/127.0.0.1:0")
    cam_settings = peer_settings(hub_ep)
    if not shm_at_publisher:
        cam_settings.extra = {"transport/shared_memory/enabled": False}
    assert SHARED_MEMORY["transport/shared_memory/enabled"] is True
    with ZenohSession(router_settings(hub_ep), handle_signals=False), \
            ZenohSession(cam_settings, handle_signals=False) as cam, \
            ZenohSession(peer_settings(hub_ep), handle_signals=False) as rec:
        return send_frames(cam, rec, topics.depth())


def test_depth_frames_travel_in_shared_memory_and_fall_back_without_it() -> None:
    """Between two peers of one host the fabric's sessions move a depth-sized message through
    shared memory (the wheel has SHM and SHARED_MEMORY turns it on; the first message of a session
    may still take the link while its pool is set up lazily); with SHM off on one side the same
    frames arrive over the link, whole and in order."""
    n_shm, intact_shm, in_shm = _depth_sized_puts(shm_at_publisher=True)
    assert (n_shm, intact_shm) == (12, 12)
    assert in_shm >= 10
    n_tcp, intact_tcp, in_shm_tcp = _depth_sized_puts(shm_at_publisher=False)
    assert (n_tcp, intact_tcp, in_shm_tcp) == (12, 12, 0)
