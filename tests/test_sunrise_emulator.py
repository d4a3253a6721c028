"""The emulated Sunrise cabinet (hal/sim/sunrise_cabinet.py) and its UDP link (hal/sim/sunrise_udp.py).

* the session state machine and the application's start of commanding, in process: IDLE is never sent,
  MONITORING_WAIT -> MONITORING_READY -> COMMANDING_WAIT -> COMMANDING_ACTIVE, the arm (iiwa 7) held in
  pure torque mode; lost answers end the overlay (quality POOR) and the application starts it again;
* ``anycontact emulator --protocol sunrise --robot iiwa7`` as its own process in lock step with the HAL's
  Sunrise backend over real UDP: every measurement bit for bit what the same commands give in process;
* fuzzed command datagrams never crash the emulator and never reach the arm: a run with them is bit for bit
  the run without them.
"""

from __future__ import annotations

import random
import socket
import threading

import numpy as np
import pytest
from emulator_process import running

from anycontact.hal.interface import TORQUE_MODE_FLAGS, Command
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.krc_udp import KrcLinkConfig
from anycontact.hal.sim.sunrise_cabinet import SunriseAppConfig, SunriseCabinet
from anycontact.hal.sim.sunrise_udp import SunriseUdpLink
from anycontact.hal.sunrise.backend import SunriseBackend
from anycontact.hal.sunrise.client import SunriseSession
from anycontact.hal.sunrise.codec import CommandCodec, MonitoringCodec
from anycontact.hal.sunrise.messages import CommandMessage
from anycontact.hal.sunrise.schema import ConnectionQuality, SessionState

CYCLES = 300
LATENCY_S = 2e-4  # the lock-step link's reported answer latency (KrcLinkConfig's default)


def _cabinet(**app) -> SunriseCabinet:
    return SunriseCabinet(LwrEmulator(EmulatorConfig(robot="iiwa7", scenario=None)), SunriseAppConfig(**app))


def _active_cabinet() -> tuple[SunriseCabinet, MonitoringCodec, CommandCodec]:
    """A cabinet driven into COMMANDING_ACTIVE (60 periods answered by a client holding the arm), its codecs."""
    cab = _cabinet()
    mon, cmd = MonitoringCodec(), CommandCodec()
    client = SunriseSession()
    for k in range(60):
        client.receive(bytes(mon.encode(cab.monitoring_message(k + 1))))
        cab.step(cmd.decode(bytes(client.answer())), LATENCY_S)
    assert cab.state == SessionState.COMMANDING_ACTIVE
    return cab, mon, cmd


def _torque(k: int) -> np.ndarray:
    """The test's torque command in cycle k [Nm]: small, different per joint and cycle."""
    return 0.5 * np.sin(0.05 * k + np.arange(7))


def _run_in_process(cycles: int) -> tuple[np.ndarray, list[int]]:
    """The cabinet driven by the client session with encoded datagrams, no socket: (q per cycle, states)."""
    cab = _cabinet()
    mon, cmd = MonitoringCodec(), CommandCodec()
    client = SunriseSession()
    qs, states = np.zeros((cycles, 7)), []
    for k in range(cycles):
        m = client.receive(bytes(mon.encode(cab.monitoring_message(k + 1))))
        assert m is not None
        qs[k] = m.measured_joint_position
        states.append(int(m.session_state))
        if client.state == SessionState.COMMANDING_ACTIVE:
            client.set_joint_position(m.measured_joint_position)
            client.set_torque(_torque(k))
        reply = client.answer()
        cab.step(cmd.decode(bytes(reply)) if reply is not None else None, LATENCY_S)
    return qs, states


def _backend_client(backend: SunriseBackend, cycles: int) -> tuple[np.ndarray, list[int]]:
    """The HAL backend answering ``cycles`` measurements with the same commands as :func:`_run_in_process`."""
    cmd = Command()
    cmd.flags = TORQUE_MODE_FLAGS
    qs, states = np.zeros((cycles, 7)), []
    k = 0
    while k < cycles:
        wait_s = 5.0 if k else 60.0  # the first: the emulator process imports and builds its model
        meas = backend.receive(wait_s)
        assert meas is not None, f"no measurement {k} within {wait_s} s"
        qs[k] = meas.msr_jnt_pos
        states.append(int(backend.session.state))
        cmd.jnt_pos[:] = meas.msr_jnt_pos
        cmd.add_jnt_trq[:] = _torque(k)
        backend.send(cmd)
        k += 1
    return qs, states


def test_session_reaches_commanding_active_holds_the_arm_and_restarts_after_poor_quality() -> None:
    cab = _cabinet()
    assert cab.state == SessionState.MONITORING_WAIT  # the application has opened the session
    q0 = cab.measurement.msr_jnt_pos.copy()
    mon, cmd = MonitoringCodec(), CommandCodec()
    client = SunriseSession()
    seen: list[int] = []
    for k in range(200):
        m = client.receive(bytes(mon.encode(cab.monitoring_message(k + 1))))
        if not seen or seen[-1] != m.session_state:
            seen.append(int(m.session_state))
        if client.state == SessionState.COMMANDING_ACTIVE:
            client.set_joint_position(m.measured_joint_position)
            client.set_torque(np.zeros(7))
        reply = client.answer()
        cab.step(cmd.decode(bytes(reply)) if reply is not None else None, LATENCY_S)
    assert seen == [SessionState.MONITORING_WAIT, SessionState.COMMANDING_WAIT, SessionState.COMMANDING_ACTIVE] \
        or seen == [SessionState.MONITORING_WAIT, SessionState.MONITORING_READY, SessionState.COMMANDING_WAIT,
                    SessionState.COMMANDING_ACTIVE], seen
    assert cab.counters["overlays_active"] == 1 and cab.counters["overlay_errors"] == 0
    # pure torque mode (the application's stiffness 0) with zero torque: gravity compensation holds the arm
    assert np.max(np.abs(cab.measurement.msr_jnt_pos - q0)) < np.radians(0.05)
    assert m.tracking_performance == 1.0 and m.client_command_mode == 3  # TORQUE
    # no answers: misses -> quality POOR -> the overlay ends with an error, the arm holds
    for _ in range(5):
        cab.step(None, None)
    assert cab.state in (SessionState.MONITORING_WAIT, SessionState.MONITORING_READY)
    assert cab.quality == ConnectionQuality.POOR
    assert cab.counters["overlay_errors"] == 1
    # answers again: quality recovers (GOOD once the misses have left the 100-message window) and the
    # application starts its overlay again after restart_delay_s (0.5 s) of MONITORING_READY
    for k in range(250):
        m = client.receive(bytes(mon.encode(cab.monitoring_message(1000 + k))))
        if client.state == SessionState.COMMANDING_ACTIVE:
            client.set_joint_position(m.measured_joint_position)
            client.set_torque(np.zeros(7))
        reply = client.answer()
        cab.step(cmd.decode(bytes(reply)) if reply is not None else None, LATENCY_S)
    assert cab.state == SessionState.COMMANDING_ACTIVE and cab.counters["overlays_active"] == 2
    assert np.max(np.abs(cab.measurement.msr_jnt_pos - q0)) < np.radians(0.1)


def test_a_command_without_the_mode_fields_ends_the_overlay_and_never_drives_the_arm() -> None:
    cab, _, _ = _active_cabinet()
    bad = CommandMessage()
    bad.present = 0  # the header alone: no jointPosition / jointTorque in TORQUE mode
    bad.sequence_counter, bad.reflected_sequence_counter = 999, 61
    cab.step(bad, LATENCY_S)
    assert cab.state < SessionState.COMMANDING_WAIT
    assert cab.counters["missing_mode_fields"] == 1 and cab.counters["overlay_errors"] == 1
    assert "fields of TORQUE" in cab.report()["overlay_errors"][0]


def test_send_period_and_mode_are_checked() -> None:
    with pytest.raises(ValueError, match="whole milliseconds"):
        SunriseCabinet(LwrEmulator(EmulatorConfig(robot="iiwa7", scenario=None, period_s=0.0025)))
    with pytest.raises(ValueError, match="WRENCH is not emulated"):
        SunriseAppConfig(command_mode="wrench").validate()
    with pytest.raises(ValueError, match="needs 7 finite values"):
        SunriseAppConfig.from_dict({"joint_stiffness": [1.0, 2.0]})
    with pytest.raises(ValueError, match="unknown keys"):
        SunriseAppConfig.from_dict({"stiffness": 1.0})


def test_emulator_process_and_backend_in_lockstep_are_bit_identical_to_in_process() -> None:
    """``anycontact emulator --protocol sunrise --robot iiwa7`` (own process, real UDP) against the HAL backend."""
    expected_q, expected_states = _run_in_process(CYCLES)
    assert expected_states[-1] == SessionState.COMMANDING_ACTIVE
    backend = SunriseBackend(bind="127.0.0.1", port=0, period_s=0.005)
    backend.open()
    try:
        with running(backend.port, 0, "--protocol", "sunrise", "--robot", "iiwa7", "--pacing", "lockstep",
                     "--cycles", str(CYCLES)):
            qs, states = _backend_client(backend, CYCLES)
    finally:
        backend.close()
    assert states == expected_states
    assert np.array_equal(qs, expected_q)  # bit for bit: same physics, same commands, same wire
    assert backend.faults["command_mode_mismatch"] == 0


def _fuzzed(rng: random.Random, valid: bytes) -> bytes:
    """A broken variant of a valid command datagram (or random bytes)."""
    b = bytearray(valid)
    kind = rng.randrange(6)
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
    if kind == 1:
        return bytes(b[: rng.randrange(len(b))])  # truncated
    if kind == 2:
        return bytes(b + bytes(rng.randrange(256) for _ in range(rng.randrange(1, 40))))  # trailing junk
    if kind == 3:
        return bytes(rng.randrange(256) for _ in range(1501))  # larger than any FRI message
    for _ in range(rng.randrange(1, 6)):
        b[rng.randrange(len(b))] = rng.randrange(256)
    return bytes(b)


def _lockstep_run(fuzz: bool) -> tuple[np.ndarray, dict]:
    """The link in a thread, a client on a socket answering with the test's commands; with ``fuzz`` every
    answer is preceded by 3 broken datagrams built from a valid command that answers an *older* monitoring
    message (so even a broken one that still decodes is not the answer)."""
    cab = _cabinet()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    link = SunriseUdpLink(cab, KrcLinkConfig(remote=("127.0.0.1", sock.getsockname()[1]), bind=("127.0.0.1", 0),
                                             pacing="lockstep", lockstep_timeout_s=2.0))
    report: dict = {}
    thread = threading.Thread(target=lambda: report.update(link.run(cycles=CYCLES)), daemon=True)
    thread.start()
    client = SunriseSession()
    stale = CommandCodec()
    rng = random.Random(7)
    qs = np.zeros((CYCLES, 7))
    try:
        for k in range(CYCLES):
            data, peer = sock.recvfrom(2048)
            m = client.receive(data)
            assert m is not None
            qs[k] = m.measured_joint_position
            if fuzz:
                old = CommandMessage()
                old.present = client.command.present
                old.joint_position[:] = m.measured_joint_position
                old.joint_torque[:] = 100.0  # what must never reach the arm
                old.sequence_counter = 4242
                old.reflected_sequence_counter = max(0, m.sequence_counter - 3)
                valid_old = bytes(stale.encode(old))
                for _ in range(3):
                    sock.sendto(_fuzzed(rng, valid_old), peer)
            if client.state == SessionState.COMMANDING_ACTIVE:
                client.set_joint_position(m.measured_joint_position)
                client.set_torque(_torque(k))
            reply = client.answer()
            if reply is not None:
                sock.sendto(reply, peer)
        thread.join(10.0)
    finally:
        link.stop()
        thread.join(5.0)
        link.close()
        sock.close()
    assert not thread.is_alive()
    return qs, report


def test_fuzzed_datagrams_never_crash_the_emulator_nor_reach_the_arm() -> None:
    clean_q, clean = _lockstep_run(fuzz=False)
    fuzz_q, fuzzed = _lockstep_run(fuzz=True)
    assert fuzzed["cycles"] == clean["cycles"] == CYCLES
    assert fuzzed["counters"]["answered"] == CYCLES
    rejected = sum(fuzzed["rejected_cmd"].values())
    others = fuzzed["counters"]["late_cmd"] + fuzzed["counters"]["unexpected_cmd"] + fuzzed["counters"][
        "duplicate_cmd"]
    assert rejected + others == 3 * CYCLES  # every broken datagram accounted for, none taken as the answer
    assert rejected > CYCLES  # most do not decode at all
    assert fuzzed["sunrise"]["session_state"] == "COMMANDING_ACTIVE"
    assert fuzzed["sunrise"]["counters"]["overlay_errors"] == 0
    assert np.array_equal(fuzz_q, clean_q)  # nothing of it reached the arm


def test_backend_reports_the_overlay_like_the_krl_program_and_renders_a_hold_spring_within_the_limits() -> None:
    """The robot service reads the running overlay from ``krl.int`` (strategy 30, phase COMMAND); its fallback
    hold (a commanded joint stiffness) leaves as a spring torque, clamped into the robot's torque limits."""
    from anycontact.hal.backends import make_backend
    from anycontact.hal.interface import CmdFlags
    from anycontact.hal.krl_channel import ACT_PHASE, ACT_STRATEGY, KrlPhase

    cab, mon, cmd = _active_cabinet()
    backend = make_backend({"kind": "sunrise", "bind": "127.0.0.1", "port": 0}, 0.005, "iiwa7")
    backend.open()
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(2.0)
    tau_max = np.array([176, 176, 110, 110, 110, 40, 40], dtype=float)
    try:
        out = Command()
        out.flags = TORQUE_MODE_FLAGS
        for seq, (k, dq) in enumerate(((300.0, 0.1), (5000.0, 1.0)), start=100):
            peer.sendto(bytes(mon.encode(cab.monitoring_message(seq))), ("127.0.0.1", backend.port))
            meas = backend.receive(2.0)
            assert meas is not None
            assert int(meas.krl.int[ACT_STRATEGY]) == 30 and int(meas.krl.int[ACT_PHASE]) == KrlPhase.COMMAND
            out.jnt_pos[:] = meas.msr_jnt_pos + dq
            out.jnt_stiffness[:] = k
            out.add_jnt_trq[:] = 1.0
            assert out.flags & CmdFlags.JNTSTIFF
            backend.send(out)
            c = cmd.decode(peer.recv(2048))
            assert c is not None
            assert np.allclose(c.joint_torque, np.minimum(1.0 + k * dq, tau_max)), c.joint_torque
    finally:
        backend.close()
        peer.close()
