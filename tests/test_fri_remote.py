"""FriRemoteBackend against a hand-driven KRC socket: one answer per MSR, profiles, faults.

The "KRC" here is a plain UDP socket in the test that sends MSR datagrams built with the codec and
reads back what the backend answers, so every check is on real datagrams over loopback.
"""

from __future__ import annotations

import socket
import struct
import time

import numpy as np
import pytest

from anycontact.hal.fri.codec import CMD_DATAGRAM_ID, CMD_SIZE, CmdCodec, MsrCodec
from anycontact.hal.fri.profiles import torque_command
from anycontact.hal.fri.remote import FriRemoteBackend
from anycontact.hal.interface import TORQUE_MODE_FLAGS, CmdFlags, Command, FriQuality, FriState, Measurement, Strategy
from anycontact.hal.krl_channel import MODE_COMMAND, MODE_MONITOR, REQ_COUNTER, REQ_MODE, REQ_STRATEGY

pytestmark = pytest.mark.integration


class Krc:
    """A test-side KRC: sends MSRs to the remote and reads its CMDs; like a real KRC it reflects
    the last CMD it received (``reflSeqCount``) unless ``reflect`` is False."""

    def __init__(self, remote_port: int, reflect: bool = True) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(2.0)
        self.remote = ("127.0.0.1", remote_port)
        self.codec = MsrCodec()
        self.msr = Measurement(state=FriState.MON, quality=FriQuality.PERFECT, power=0x7F)
        self.msr.desired_msr_sample_time = 0.005
        self.msr.cmd_jnt_pos[:] = np.linspace(0.1, 0.7, 7)
        self.msr.cmd_jnt_pos_fri_offset[:] = 0.01
        self.msr.msr_jnt_pos[:] = np.linspace(0.2, 0.8, 7)
        self.seq = 0
        self.reflect = reflect
        self.last_cmd_seq = 0

    @property
    def address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def send(self, seq: int | None = None, raw: bytes | None = None) -> int:
        if raw is None:
            self.seq = self.seq + 1 if seq is None else seq
            refl = self.last_cmd_seq if self.reflect else 0
            raw = bytes(self.codec.encode(self.msr, send_seq=self.seq, refl_seq=refl))
        self.sock.sendto(raw, self.remote)
        return self.seq

    def recv_cmd(self) -> tuple[bytes, Command]:
        data = self.sock.recv(2048)
        cmd = Command()
        assert CmdCodec().decode(data, cmd)
        self.last_cmd_seq = cmd.send_seq
        return data, cmd

    def no_cmd(self, wait_s: float = 0.05) -> bool:
        self.sock.settimeout(wait_s)
        try:
            self.sock.recv(2048)
            return False
        except TimeoutError:
            return True
        finally:
            self.sock.settimeout(2.0)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture()
def link():
    """The backend with the test KRC's address configured (as the profiles do: pinned by its first MSR)."""
    krc = Krc(0)
    backend = FriRemoteBackend("127.0.0.1", 0, disconnect_periods=10, krc_address=krc.address)
    backend.open()
    krc.remote = ("127.0.0.1", backend.port)
    try:
        yield backend, krc
    finally:
        krc.close()
        backend.close()


def _cycle(backend: FriRemoteBackend, krc: Krc, command: Command, seq: int | None = None) -> Command:
    krc.send(seq)
    msr = backend.receive(1.0)
    assert msr is not None
    backend.send(command)
    return krc.recv_cmd()[1]


def test_default_port_and_binds_port_zero():
    assert FriRemoteBackend().port == 49938
    b = FriRemoteBackend("127.0.0.1", 0)
    with b:
        assert b.port != 0


def test_answers_every_msr_once_with_head_set(link):
    backend, krc = link
    user = Command()
    for k in range(1, 6):
        krc.send(seq=65533 + k - 1 if k < 4 else k - 4)  # 65533, 65534, 65535, 0, 1
        msr = backend.receive(1.0)
        assert msr is not None and msr.send_seq == krc.seq
        backend.send(user)
        backend.send(user)  # a second answer to the same MSR is refused
        data, cmd = krc.recv_cmd()
        assert len(data) == CMD_SIZE
        assert struct.unpack_from("<4H", data, 0) == (k, krc.seq, CMD_SIZE, CMD_DATAGRAM_ID)
        assert cmd.refl_seq == krc.seq
        assert krc.no_cmd(0.02)
    assert backend.faults["send_without_msr"] == 5
    assert backend.faults["seq_jump"] == 0 and backend.faults["krc_restart"] == 0
    assert backend.krc_address == krc.sock.getsockname()
    assert backend.received == backend.answered == 5


def test_monitor_mode_mirrors_and_sets_torque_profile_flags(link):
    backend, krc = link
    backend.request_command_mode(Strategy.JOINT_IMPEDANCE)
    user = Command(flags=CmdFlags.JNTPOS)
    user.add_jnt_trq[:] = 5.0
    user.jnt_pos[:] = 3.0
    cmd = _cycle(backend, krc, user)
    # the remote sums what it received (float32 on the wire) and rounds again for the wire
    f32 = np.float32
    expected = f32(f32(krc.msr.cmd_jnt_pos).astype(float) + f32(krc.msr.cmd_jnt_pos_fri_offset))
    np.testing.assert_array_equal(cmd.jnt_pos, expected)
    assert np.all(cmd.add_jnt_trq == 0.0) and np.all(cmd.jnt_stiffness == 0.0)
    assert cmd.flags == TORQUE_MODE_FLAGS
    assert (cmd.krl.int[REQ_STRATEGY], cmd.krl.int[REQ_MODE], cmd.krl.int[REQ_COUNTER]) == (30, MODE_COMMAND, 1)
    assert user.add_jnt_trq[0] == 5.0  # the caller's command is not modified

    # command mode with drives off: still mirrored
    krc.msr.state, krc.msr.power = FriState.CMD, 0
    cmd = _cycle(backend, krc, user)
    np.testing.assert_array_equal(cmd.jnt_pos, expected)
    assert np.all(cmd.add_jnt_trq == 0.0)


def test_command_mode_passes_the_torque_profile(link):
    backend, krc = link
    backend.request_command_mode(Strategy.JOINT_IMPEDANCE)
    krc.msr.state = FriState.CMD
    tau = np.array([1.0, -2.0, 0.5, 0.25, -0.125, 3.0, -1.5])
    krc.send()
    msr = backend.receive(1.0)
    out = torque_command(Command(), msr, tau)
    backend.send(out)
    cmd = krc.recv_cmd()[1]
    np.testing.assert_array_equal(cmd.add_jnt_trq, tau)
    np.testing.assert_array_equal(cmd.jnt_pos, np.float32(krc.msr.msr_jnt_pos))
    assert cmd.flags == TORQUE_MODE_FLAGS and np.all(cmd.jnt_stiffness == 0.0)

    # a non-finite command never leaves: monitor profile instead, counted
    out.add_jnt_trq[2] = np.nan
    cmd = _cycle(backend, krc, out)
    assert np.all(cmd.add_jnt_trq == 0.0) and backend.faults["nonfinite_command"] == 1

    # the KRC falls back to monitor mode without being asked -> reported
    krc.msr.state = FriState.MON
    _cycle(backend, krc, out)
    assert backend.faults["fell_back"] == 1
    assert backend.events[-1][1] == "fell_back"
    # a requested stop is not a fall back
    backend.request_monitor_mode()
    krc.msr.state = FriState.CMD
    _cycle(backend, krc, out)
    krc.msr.state = FriState.MON
    cmd = _cycle(backend, krc, out)
    assert backend.faults["fell_back"] == 1
    assert cmd.krl.int[REQ_MODE] == MODE_MONITOR and cmd.krl.int[REQ_COUNTER] == 2


def test_bad_strategy_request_is_refused():
    with pytest.raises(ValueError, match="unsupported strategy"):
        FriRemoteBackend("127.0.0.1", 0).request_command_mode(40)


def test_sequence_jump_stale_and_restart_are_counted(link):
    backend, krc = link
    c = Command()
    _cycle(backend, krc, c, seq=100)
    _cycle(backend, krc, c, seq=101)
    _cycle(backend, krc, c, seq=104)  # 102, 103 lost
    assert backend.faults["seq_jump"] == 1 and backend.faults["msr_lost"] == 2
    krc.send(seq=104)  # duplicate
    krc.send(seq=103)  # reordered
    assert backend.receive(0.1) is None
    assert backend.faults["msr_stale"] == 2
    assert krc.no_cmd()
    _cycle(backend, krc, c, seq=105)
    _cycle(backend, krc, c, seq=40000)  # restart
    assert backend.faults["krc_restart"] == 1
    kinds = [e[1] for e in backend.events]
    assert "seq_jump" in kinds and "krc_restart" in kinds


@pytest.mark.parametrize("configured", [True, False])
def test_pinned_krc_is_never_replaced_not_even_after_an_outage(configured):
    """Once pinned (by configuration or by the handshake) the KRC's address stays for the
    process's life: another sender is dropped while the KRC talks and after it fell silent."""
    krc = Krc(0)
    backend = FriRemoteBackend("127.0.0.1", 0, disconnect_periods=10,
                               krc_address=krc.address if configured else None)
    c = Command()
    other = None
    with backend:
        krc.remote = ("127.0.0.1", backend.port)
        try:
            if not configured:  # the handshake: answered by the backend itself, then pinned
                krc.send(seq=1)
                assert backend.receive(0.1) is None and backend.krc_address is None
                assert krc.recv_cmd()[1].refl_seq == 1
            _cycle(backend, krc, c, seq=2)
            assert backend.krc_address == krc.address
            other = Krc(backend.port)
            other.send(seq=3)
            assert backend.receive(0.05) is None
            assert backend.faults["foreign_sender"] == 1
            assert other.no_cmd()
            # the KRC goes silent for more than disconnect_periods * 5 ms -> disconnected
            assert backend.receive(0.1) is None
            assert not backend.connected and backend.faults["disconnected"] == 1
            # another address is still not adopted (that needs a restart of the robot service)
            for s in range(7, 12):
                other.last_cmd_seq = 1  # even one that reflects what the KRC got
                other.send(seq=s)
                assert backend.receive(0.02) is None
            assert backend.faults["foreign_sender"] == 6 and other.no_cmd() and backend.krc_address == krc.address
            # the KRC itself comes back: accepted at once
            assert _cycle(backend, krc, c, seq=20).refl_seq == 20 and backend.connected
        finally:
            krc.close()
            if other is not None:
                other.close()


def test_handshake_adopts_only_a_sender_that_reflects_our_commands():
    """Without a configured port the first sender must answer our CMD (reflSeqCount): one that
    cannot receive our datagrams (a spoofed source) is given up and never handed to the loop."""
    from anycontact.hal.fri.remote import HANDSHAKE_MSRS

    backend = FriRemoteBackend("127.0.0.1", 0, disconnect_periods=10)
    with backend:
        blind, krc = Krc(backend.port, reflect=False), Krc(backend.port)
        try:
            for _ in range(HANDSHAKE_MSRS + 1):
                blind.send()
                assert backend.receive(0.05) is None
            assert backend.faults["handshake_failed"] == 1 and backend.krc_address is None
            assert backend.received == 0  # nothing of it reached the robot loop
            krc.send()
            assert backend.receive(0.05) is None  # answered by the handshake
            krc.recv_cmd()
            krc.send()
            assert backend.receive(1.0) is not None and backend.krc_address == krc.address
            blind.send()
            assert backend.receive(0.05) is None and backend.faults["foreign_sender"] >= 1
        finally:
            blind.close()
            krc.close()


def test_bad_datagrams_are_counted_and_never_raise(link):
    backend, krc = link
    krc.send(raw=b"\x00" * 10)
    good = bytearray(MsrCodec().encode(krc.msr, send_seq=1))
    bad_id = bytearray(good)
    struct.pack_into("<H", bad_id, 6, 0x1005)
    bad_size = bytearray(good)
    struct.pack_into("<H", bad_size, 4, 900)
    krc.send(raw=bytes(bad_id))
    krc.send(raw=bytes(bad_size))
    krc.send(raw=bytes(good) + b"x")
    assert backend.receive(0.1) is None
    f = backend.faults
    assert (f["rejected_wrong_size"], f["rejected_wrong_datagram_id"], f["rejected_wrong_packet_size"]) == (2, 1, 1)
    assert backend.krc_address is None  # nothing valid arrived: nothing learned
    krc.send(raw=bytes(good))
    assert backend.receive(1.0) is not None


def test_unanswered_msr_is_counted(link):
    backend, krc = link
    krc.send()
    assert backend.receive(1.0) is not None
    krc.send()
    assert backend.receive(1.0) is not None
    assert backend.faults["unanswered"] == 1


def test_a_loop_a_period_behind_answers_the_newest_msr(link):
    """Three MSRs queued while the loop was stalled (measured on the stack: the robot stalled 27 ms,
    then answered the four queued MSRs one after another, each after the KRC's deadline, and the KRC
    left command mode): the stale ones are skipped and counted, the newest is the one answered. A
    queued datagram that is not an MSR from the KRC does not make a valid MSR stale."""
    backend, krc = link
    krc.send()
    assert backend.receive(1.0) is not None  # pins the KRC
    backend.send(Command())
    krc.recv_cmd()
    for _ in range(3):
        krc.send()
    time.sleep(0.05)  # all three are in the socket before the loop looks
    msr = backend.receive(1.0)
    assert msr is not None and msr.send_seq == krc.seq
    assert backend.faults["msr_skipped"] == 2 and backend.faults["unanswered"] == 0
    backend.send(Command())
    _, cmd = krc.recv_cmd()
    assert cmd.refl_seq == krc.seq and backend.received == backend.answered == 2
    krc.send()
    krc.send(raw=b"junk")  # not an MSR: the valid one before it is answered
    time.sleep(0.05)
    msr = backend.receive(1.0)
    assert msr is not None and msr.send_seq == krc.seq and backend.faults["msr_skipped"] == 2


def test_realtime_settings_fall_back_gracefully():
    b = FriRemoteBackend("127.0.0.1", 0, cpu=0, rt_priority=10)
    with b:
        # either applied or reported, never raised
        assert b.realtime["sched_fifo"] == 10 or any("SCHED_FIFO" in e for e in b.realtime["errors"])
        assert b.realtime["cpu"] == 0 or b.realtime["errors"]


def test_configured_krc_host_filters_senders():
    backend = FriRemoteBackend("127.0.0.1", 0, krc_address="127.0.0.2")
    with backend:
        krc = Krc(backend.port)
        try:
            krc.send()
            assert backend.receive(0.05) is None
            assert backend.faults["foreign_sender"] == 1 and backend.krc_address is None
        finally:
            krc.close()
    backend = FriRemoteBackend("127.0.0.1", 0, krc_address="127.0.0.1")
    with backend:
        krc = Krc(backend.port)
        try:
            krc.send()  # host only: any port of that host, pinned by the handshake
            assert backend.receive(0.1) is None
            krc.recv_cmd()
            krc.send()
            assert backend.receive(1.0) is not None
            assert backend.krc_address == krc.sock.getsockname()
        finally:
            krc.close()
