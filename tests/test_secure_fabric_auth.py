"""The run key and the MAC of the control streams (common/fabric_auth.py), the per-stream payload
bounds (common/messages.py) and the runtime's drop-before-decode (services/runtime.py), on real
Zenoh sessions in this process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import msgspec
import pytest
from repo import REPO_ROOT

from anycontact.common import fabric_auth as fa
from anycontact.common import messages as m
from anycontact.common.profile import parse_profile
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import MAX_MESSAGE_BYTES, ZenohSession, peer_settings, router_settings
from anycontact.services.runtime import Service, ServiceContext

ROOT = REPO_ROOT


# --------------------------------------------------------------------------- the key and the tag

def test_tag_binds_key_expression_payload_and_key() -> None:
    a, b = fa.FabricAuth(os.urandom(32)), fa.FabricAuth(os.urandom(32))
    key, payload = "anycontact/r/controller/command", m.encode(m.TorqueCommand(seq=3, producer="controller"))
    tag = a.tag(key, payload)
    assert len(tag) == fa.TAG_BYTES and a.verify(key, payload, tag)
    assert not a.verify(key, payload + b"\x00", tag)  # another payload
    assert not a.verify("anycontact/r/robot/state", payload, tag)  # replayed on another stream
    assert not b.verify(key, payload, tag)  # another run's key
    assert not a.verify(key, payload, None) and not a.verify(key, payload, os.urandom(16))
    assert not a.verify(key, payload, tag[:8])


def test_key_file_is_private_and_checked(tmp_path: Path) -> None:
    path = fa.new_run_key(tmp_path / "run" / "fabric.key")
    assert (path.stat().st_mode & 0o777) == 0o600
    key = fa.load_key(path)
    assert len(key) == fa.KEY_BYTES
    assert fa.load_key(fa.new_run_key(path)) != key  # a fresh one per run
    path.chmod(0o644)
    with pytest.raises(fa.FabricKeyError, match="0600"):
        fa.load_key(path)
    path.chmod(0o600)
    path.write_text("abcd\n")
    with pytest.raises(fa.FabricKeyError, match="bytes"):
        fa.load_key(path)
    with pytest.raises(fa.FabricKeyError, match="no fabric key"):
        fa.load_key(tmp_path / "missing.key")
    link = tmp_path / "link.key"
    link.symlink_to(fa.new_run_key(tmp_path / "real.key"))
    with pytest.raises(fa.FabricKeyError):
        fa.load_key(link)  # never follows a symlink someone else may have planted


def test_concurrent_creators_agree_on_one_key(tmp_path: Path) -> None:
    path = tmp_path / "fabric.key"
    code = ("import sys; from anycontact.common.fabric_auth import load_or_create_key; "
            "print(load_or_create_key(sys.argv[1]).hex())")
    procs = [subprocess.Popen([sys.executable, "-c", code, str(path)], stdout=subprocess.PIPE, text=True,
                              env={**os.environ, "PYTHONPATH": str(ROOT)}) for _ in range(6)]
    keys = {p.communicate(timeout=60)[0].strip() for p in procs}
    assert len(keys) == 1 and keys == {fa.load_key(path).hex()}


# --------------------------------------------------------------------------- bounded messages

def _longest(t: type[msgspec.Struct]) -> msgspec.Struct:
    """The largest valid instance of ``t``: every string at its max length of 4-byte characters,
    every list and map full, every number 9 bytes."""
    info = msgspec.inspect.type_info(t)

    def fill(ti):
        ins = msgspec.inspect
        if isinstance(ti, ins.StructType):
            return ti.cls(**{f.name: m.SCHEMA_VERSION if f.name == "v" else fill(f.type) for f in ti.fields})
        if isinstance(ti, ins.StrType):
            return "\U0001f916" * (ti.max_length or 0)
        if isinstance(ti, ins.BytesType):
            return b"\xff" * (ti.max_length or 0)
        if isinstance(ti, ins.ListType):
            return [fill(ti.item_type) for _ in range(ti.max_length or 0)]
        if isinstance(ti, ins.DictType):
            return {f"{i:04d}" + "\U0001f916" * ((ti.key_type.max_length or 8) - 4): fill(ti.value_type)
                    for i in range(ti.max_length or 0)}
        if isinstance(ti, ins.FloatType):
            return -1.0e11
        if isinstance(ti, ins.IntType):
            return ti.le if ti.le is not None else (1 << 63) - 1
        if isinstance(ti, ins.BoolType):
            return True
        if isinstance(ti, ins.UnionType):
            return fill(ti.types[0])
        raise TypeError(ti)

    return fill(info)


@pytest.mark.parametrize("t", [*m.ALL_TYPES, m.RobotStateView, m.RobotStateClock, m.ContactEstimateView],
                         ids=lambda t: t.__name__)
def test_every_message_type_is_bounded_and_its_largest_instance_passes(t) -> None:
    bound = m.encoded_size_bound(m.WIRE_TYPE.get(t, t))
    assert bound is not None, f"{t.__name__} has an unbounded field"
    wire = m.WIRE_TYPE.get(t, t)
    payload = m.encode(_longest(wire)) if wire is not m.DepthFrame else None
    if payload is not None:
        assert len(payload) <= bound  # the bound is an upper bound ...
        assert len(payload) >= 0.5 * bound  # ... and not a vague one
        assert m.Decoder(t).decode(payload) is not None  # the largest valid message is accepted
    assert m.max_payload_bytes(t) <= MAX_MESSAGE_BYTES  # and Zenoh's own limit lets it through


def test_a_type_with_an_unbounded_field_has_no_payload_bound() -> None:
    class Loose(msgspec.Struct):
        v: int = 2
        text: str = ""

    assert m.encoded_size_bound(Loose) is None
    with pytest.raises(TypeError, match="unbounded"):
        m.max_payload_bytes(Loose)


class _Payload:
    """A Zenoh payload that records whether it was copied."""

    def __init__(self, n: int) -> None:
        self.n, self.copied = n, False

    def __len__(self) -> int:
        return self.n

    def to_bytes(self) -> bytes:
        self.copied = True
        return b"\x00" * self.n


class _Sample:
    def __init__(self, n: int) -> None:
        self.payload = _Payload(n)


def test_an_oversized_payload_is_dropped_before_it_is_copied() -> None:
    dec = m.Decoder(m.TorqueCommand)
    s = _Sample(m.max_payload_bytes(m.TorqueCommand) + 1)
    assert dec.decode_sample(s) is None
    assert dec.oversized == 1 and dec.errors == 0 and not s.payload.copied
    big_law = msgspec.msgpack.encode(m.TorqueCommand(producer="controller", law="x" * 10_000_000))
    assert dec.decode(big_law) is None and dec.oversized == 2


# --------------------------------------------------------------------------- the runtime, live

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _Sink(Service):
    def setup(self) -> None:
        self.got: list[m.TorqueCommand] = []
        self.subscribe(self.topics.command(), m.TorqueCommand, self.got.append)
        self.queries = 0
        self._q = self.queryable(self.topics.config(), self._on_query)

    def _on_query(self, query) -> None:
        self.queries += 1
        query.reply(query.key_expr, b'{"ok": true}')

    def teardown(self) -> None:
        self._q.undeclare()


def test_service_drops_untagged_wrongly_tagged_and_oversized_before_decoding(tmp_path: Path) -> None:
    ep = f"tcp/127.0.0.1:{_free_port()}"
    robot = f"auth-{uuid.uuid4().hex[:8]}"
    prof = parse_profile({"profile": {"name": "t", "robot": robot, "run_dir": str(tmp_path)},
                          "zenoh": {"router": ep}, "services": {"sink": {"module": "anycontact.services.monitor"}}})
    topics = Topics(robot)
    with ZenohSession(router_settings(ep), handle_signals=False):
        svc = _Sink(ServiceContext(prof, prof.service("sink")))
        th = threading.Thread(target=svc.run, daemon=True)
        th.start()
        try:
            with ZenohSession(peer_settings(ep), handle_signals=False, auth=fa.for_run_dir(tmp_path)) as good, \
                    ZenohSession(peer_settings(ep), handle_signals=False) as bad:
                end = time.monotonic() + 20
                while not good.alive(topics.alive("sink"), 0.2):
                    assert time.monotonic() < end, "sink not alive"
                key = topics.command()
                p_good, p_bad = good.publisher(key), bad.publisher(key)
                time.sleep(0.5)
                payload = m.encode(m.TorqueCommand(seq=1, producer="controller"))
                p_bad.put(payload)  # no tag
                p_bad.put(payload, attachment=os.urandom(16))  # a wrong tag
                p_bad.put(payload, attachment=fa.FabricAuth(os.urandom(32)).tag(key, payload))  # another key
                p_good.put(msgspec.msgpack.encode(m.TorqueCommand(seq=2, law="x" * 5000)))  # tagged, too large
                p_good.put(payload)  # the one that counts
                end = time.monotonic() + 5
                while not svc.got and time.monotonic() < end:
                    time.sleep(0.02)
                time.sleep(0.2)
                assert [c.seq for c in svc.got] == [1]
                d = svc.dropped_counters()
                assert d["unauthenticated"] == 3 and d["oversized"] == 1 and svc.decode_errors() == 0
                # queries: a read needs no tag, a change request does
                qk = topics.config()
                assert any(r.ok is not None for r in bad.get(qk, None))
                assert all(r.ok is None for r in bad.get(qk, b'{"mode": "force"}'))
                assert any(r.ok is not None for r in good.get(qk, b'{"mode": "force"}'))
                assert svc.queries == 2 and svc.dropped_counters()["query_unauthenticated"] == 1
        finally:
            svc.stop.set()
            th.join(timeout=10)
