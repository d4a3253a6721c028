"""End to end over loopback UDP: FriRemoteBackend (this process) <-> ``anycontact emulator`` (subprocess).

The remote runs a real control law in the torque profile: joint damping τ = -D q̇ with q̇ estimated
from consecutive measured positions (FRI sends positions only). Timing assertions carry margins:
CI is a shared, noisy 2-core machine, and the emulator's physics shares it.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import emulator_process
import numpy as np
import pytest

from anycontact.hal.fri.profiles import torque_command
from anycontact.hal.fri.remote import FriRemoteBackend
from anycontact.hal.interface import Command, FriQuality, FriState, Measurement, Strategy
from anycontact.hal.krl_channel import ACT_ERROR, ACT_PHASE, KrlError, KrlPhase
from anycontact.launcher.supervisor import free_udp_port

pytestmark = pytest.mark.integration

PERIOD = 0.005
DAMPING = 3.0  # [Nm s/rad]
#: both ends run SCHED_FIFO when permitted (falls back to normal scheduling otherwise): the shared
#: CI machine is loaded by other test runs, and a 5 ms loop needs the CPU when its datagram comes
RT_PRIORITY = 20
#: ANYCONTACT_STRICT_TIMING=1 (a quiet or dedicated machine): the issue's figures (PERFECT while
#: commanding, late answers only rarely). Default: the behaviour strictly, timing with a margin.
STRICT = os.environ.get("ANYCONTACT_STRICT_TIMING") == "1"
#: remote's port -> the UDP port its emulator sends from (the remote's configured KRC address)
_KRC_PORT: dict[int, int] = {}


@dataclass
class Trace:
    """What the remote saw, one row per measurement."""

    state: list[int] = field(default_factory=list)
    quality: list[int] = field(default_factory=list)
    miss_rate: list[float] = field(default_factory=list)
    miss_counter: list[int] = field(default_factory=list)
    phase: list[int] = field(default_factory=list)
    error: list[int] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    t: list[float] = field(default_factory=list)

    def add(self, m: Measurement) -> None:
        self.state.append(int(m.state))
        self.quality.append(int(m.quality))
        self.miss_rate.append(m.stats.miss_rate)
        self.miss_counter.append(m.stats.miss_counter)
        self.phase.append(int(m.krl.int[ACT_PHASE]))
        self.error.append(int(m.krl.int[ACT_ERROR]))
        self.q.append(m.msr_jnt_pos.copy())
        self.t.append(m.timestamp)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in vars(self).items()}


def start_emulator(remote: FriRemoteBackend, tmp_path: Path, *args: str) -> tuple[subprocess.Popen, Path]:
    """The emulated KRC, sending from the address the remote was configured with (its pinned KRC)."""
    stats = tmp_path / f"emulator_{remote.port}.json"
    proc = emulator_process.start(remote.port, _KRC_PORT[remote.port], "--period", str(PERIOD), "--stats-out",
                                  str(stats), "--rt-priority", str(RT_PRIORITY), *args)
    return proc, stats


def finish(proc: subprocess.Popen, stats: Path) -> dict:
    emulator_process.finish(proc)
    return json.loads(stats.read_text())


def run_remote(
    backend: FriRemoteBackend,
    cycles: int,
    start_at: int = 10,
    stop_at: int | None = None,
    close_at: int | None = None,
    first_timeout_s: float = 30.0,
) -> Trace:
    """The remote's loop: damping law in the torque profile, command mode requested at ``start_at``."""
    gc.collect()
    gc.freeze()  # no full collection of the test process's heap in the middle of the loop
    try:
        return _loop(backend, cycles, start_at, stop_at, close_at, first_timeout_s)
    finally:
        gc.unfreeze()


def _loop(backend, cycles, start_at, stop_at, close_at, first_timeout_s) -> Trace:
    trace, cmd = Trace(), Command()
    q_prev = np.zeros(7)
    qd = np.zeros(7)
    tau = np.zeros(7)
    n = 0
    for m in backend.measurements(cycles, first_timeout_s):
        if n:
            np.subtract(m.msr_jnt_pos, q_prev, out=qd)
            qd /= PERIOD
        q_prev[:] = m.msr_jnt_pos
        np.multiply(qd, -DAMPING, out=tau)
        backend.send(torque_command(cmd, m, tau))
        trace.add(m)
        n += 1
        if n == start_at:
            backend.request_command_mode(Strategy.JOINT_IMPEDANCE)
        if n == stop_at:
            backend.request_monitor_mode()
        if n == close_at:
            backend.request_close()
    if n == 0:
        raise AssertionError("no measurement from the emulator")
    return trace


@pytest.fixture()
def remote():
    """The remote with the emulator's address configured (as the sim profile does): pinned at its first MSR."""
    krc_port = free_udp_port()
    backend = FriRemoteBackend("127.0.0.1", 0, disconnect_periods=20, rt_priority=RT_PRIORITY,
                               krc_address=("127.0.0.1", krc_port))
    backend.open()
    _KRC_PORT[backend.port] = krc_port
    try:
        yield backend
    finally:
        _KRC_PORT.pop(backend.port, None)
        backend.close()


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def emulated_run(remote: FriRemoteBackend, tmp_path: Path, cycles: int, emulator_args: list[str],
                 **loop) -> tuple[Trace, dict]:
    """One run against the emulated KRC: start it with ``emulator_args``, run the remote's loop for
    ``cycles`` (``loop``: run_remote's keywords), return the trace and the emulator's report. The
    emulator is killed on every exit path."""
    proc, stats_path = start_emulator(remote, tmp_path, *emulator_args)
    try:
        trace = run_remote(remote, cycles, **loop)
        return trace, finish(proc, stats_path)
    finally:
        _kill(proc)


def test_realtime_5ms_command_mode_clean(remote, tmp_path):
    cycles = 2400
    trace, report = emulated_run(remote, tmp_path, cycles, ["--pacing", "realtime", "--cycles", str(cycles)],
                                 stop_at=2200)
    tr = trace.arrays()
    n = len(tr["state"])
    # every MSR reached the loop, or was skipped as stale because a newer one was already queued
    # (a machine stall of a period or more; the remote answers the newest): few, and counted
    # (also at the start: MSRs queued while the test process loads its compiled code). Each skip is
    # an answer the KRC did not get, so it is bounded by the KRC's miss budget below
    skipped = remote.faults["msr_skipped"]
    assert n + skipped == cycles and skipped <= (0.02 if STRICT else 0.05) * cycles, remote.faults
    in_cmd = tr["state"] == FriState.CMD
    # command mode reached after the KRL program's quality hold, and left on request
    first_cmd = int(np.argmax(in_cmd))
    assert in_cmd.any() and first_cmd < 1200, f"command mode reached at cycle {first_cmd}"
    assert in_cmd.sum() >= 2000 - first_cmd, "command mode was not held until the stop request"
    assert not in_cmd[2220:].any(), "friStop did not bring the KRC back to monitor mode"
    assert tr["phase"][-1] == KrlPhase.MONITOR and tr["error"][-1] == KrlError.NONE
    assert remote.faults["fell_back"] == 0
    # the remote answered every measurement it took exactly once, and nothing was lost on loopback
    assert remote.received == remote.answered == cycles - skipped and report["counters"]["msr_sent"] == cycles
    f = remote.faults
    assert f["seq_jump"] == f["msr_stale"] == f["unanswered"] == f["send_without_msr"] == 0
    # KRC side: every period answered in time, quality PERFECT while commanding (margin: a
    # scheduling hiccup of the shared CI machine may make a handful of answers late)
    c = report["counters"]
    assert c["answered"] + c["missed"] == cycles
    assert c["missed"] <= (0.02 if STRICT else 0.05) * cycles, report
    assert skipped <= c["missed"], (skipped, c)  # a skipped MSR is one the KRC counted as missed
    assert report["rejected_cmd"] == {"wrong_size": 0, "wrong_datagram_id": 0, "wrong_packet_size": 0}
    # (one answer 2.5 ms late keeps the 100-packet jitter above the PERFECT bound, 0.05 T, for 100
    # cycles; with other test runs' SCHED_FIFO processes at higher priority on this 2-core
    # machine, 62-85 % was measured at load 6-7, 100 % on a quiet machine)
    perfect = (tr["quality"][in_cmd] == FriQuality.PERFECT).mean()
    if STRICT:
        assert perfect >= 0.9, f"quality PERFECT in {perfect:.0%} of the command-mode cycles"
    assert (tr["quality"][in_cmd] >= FriQuality.OK).mean() >= (0.9 if STRICT else 0.6)
    # the damping law did its job: the arm stays still (no drift, no oscillation)
    q = tr["q"][in_cmd]
    assert np.abs(q - q[0]).max() < 0.05
    print("\nrealtime 5 ms:", json.dumps({"missed": c["missed"], "rtt_us": report["rtt_us"],
                                          "send_jitter_us": report["send_jitter_us"]}))  # fmt: skip


def test_answer_after_the_physics_start_is_in_time_not_a_miss(remote, tmp_path):
    """Every answer delayed 2.2 ms on the wire while the emulated KRC starts each period's physics
    at 0.4 T: the answers come after the physics started but within the period. As at a real KRC
    (whose window is the period) they are in time: command mode is reached and held, quality at
    least BAD, and each late command bridges the next period (the damping law still holds the arm)."""
    cycles = 1200
    trace, report = emulated_run(remote, tmp_path, cycles, ["--pacing", "realtime", "--cycles", str(cycles),
                                 "--answer-window", "0.4", "--latency-ms", "2.2", "--faults-on", "cmd"])
    tr = trace.arrays()
    c = report["counters"]
    assert c["answered"] + c["missed"] == c["msr_sent"] == cycles
    # nearly every answer came after its period's physics had started, and was taken as in time
    # (a shared machine's stalls can make the physics itself overrun a period: those are misses)
    assert c["answered_after_physics"] >= 0.9 * c["answered"] > 0
    assert c["answered"] >= (0.98 if STRICT else 0.5) * cycles, report
    in_cmd = tr["state"] == FriState.CMD
    if STRICT:  # on a quiet machine: command mode reached (quality PERFECT held 0.5 s) and kept
        assert in_cmd.sum() >= 0.5 * cycles, "command mode not reached or not held"
    if in_cmd.any():
        q = tr["q"][in_cmd]
        assert np.abs(q - q[0]).max() < 0.05  # each late command bridging the next period holds the arm
    print("\nanswers after the physics start:", json.dumps({k: c[k] for k in ("answered", "answered_after_physics",
          "missed", "overruns")}), "command-mode cycles", int(in_cmd.sum()), "step cost", report["step_cost_us"])


def test_realtime_5_percent_loss_is_reflected(remote, tmp_path):
    cycles = 1600
    loss_from = 2.5  # [s] KRC time, after command mode is reached
    trace, report = emulated_run(
        remote, tmp_path, cycles, [
            "--pacing", "realtime", "--cycles", str(cycles),
            "--loss", "0.05", "--faults-on", "cmd", "--faults-from", str(loss_from), "--seed", "11"
        ]
    )  # fmt: skip
    tr = trace.arrays()
    skipped = remote.faults["msr_skipped"]  # stale MSRs after a machine stall (see the clean run)
    assert len(tr["state"]) + skipped == cycles and skipped <= (0.02 if STRICT else 0.05) * cycles, remote.faults
    assert skipped <= report["counters"]["missed"]  # a skipped MSR is one the KRC counted as missed
    lossy = tr["t"] >= loss_from + 0.5  # the 100-packet window has filled with the lossy period
    assert lossy.sum() > 500
    cmd_faults = report["cmd_faults"]
    assert 0.025 < cmd_faults["lost"] / max(1, cmd_faults["offered"]) < 0.09  # seeded, ~5 %
    # every lost answer is a miss the KRC counted
    assert report["counters"]["missed"] >= cmd_faults["lost"]
    mean_miss = float(tr["miss_rate"][lossy].mean())
    assert 0.025 < mean_miss < (0.12 if STRICT else 0.3), mean_miss  # load adds misses of its own
    # quality reflects it: no longer PERFECT most of the time (PERFECT needs <= 1 % misses)
    assert (tr["quality"][lossy] == FriQuality.PERFECT).mean() < 0.3
    assert tr["miss_counter"][-1] >= cmd_faults["lost"]
    # the remote saw no damage on its side: all MSRs arrived, and each it took was answered
    assert remote.received == remote.answered == cycles - skipped
    assert remote.faults["seq_jump"] == 0


def test_sustained_loss_falls_back_and_stops_the_arm(remote, tmp_path):
    cycles = 1400
    blackout = (4.0, 0.5)  # [s] every answer lost (command mode is usually reached at ~1 s)
    trace, report = emulated_run(
        remote, tmp_path, cycles, [
            "--pacing", "realtime", "--cycles", str(cycles),
            "--blackout", f"{blackout[0]}:{blackout[1]}", "--faults-on", "cmd"
        ]
    )  # fmt: skip
    tr = trace.arrays()
    in_cmd = tr["state"] == FriState.CMD
    t = tr["t"]
    assert in_cmd[t < blackout[0]].any(), "command mode not reached before the blackout"
    assert not in_cmd[(t > blackout[0] + 0.05)].any(), "the KRC kept commanding without answers"
    # the emulator fell back (quality unacceptable) and held the arm: controlled stop
    emu = report["emulator"]
    assert emu["counters"]["quality_fallbacks"] >= 1 and "quality" in emu["last_stop_reason"]
    after = t > blackout[0] + 0.3
    q = tr["q"][after]
    assert np.abs(np.diff(q, axis=0)).max() < 1e-3  # standing still (encoder noise only)
    # and the remote reported it
    assert remote.faults["fell_back"] == 1
    assert any(kind == "fell_back" for _, kind, _ in remote.events)
    assert tr["error"][-1] == KrlError.FELL_BACK and tr["phase"][-1] == KrlPhase.MONITOR


def test_duplicates_reordering_and_krc_restart(remote, tmp_path):
    cycles = 700
    _, report = emulated_run(  # the loop runs until the emulator stops
        remote, tmp_path, 10**6, [
            "--pacing", "realtime", "--cycles", str(cycles),
            "--duplicate", "0.05", "--reorder", "0.05", "--faults-on", "msr", "--seed", "5",
            "--restart-at", "1.5", "--restart-pause", "0.3", "--restart-new-port"
        ], start_at=10**6
    )  # fmt: skip
    f = remote.faults
    msr = report["msr_faults"]
    assert msr["duplicated"] > 0 and msr["reordered"] > 0
    # duplicates and overtaken MSRs are dropped, not answered twice (after the restart every MSR,
    # duplicates included, comes from the new port and is dropped as foreign)
    assert f["msr_stale"] + f["foreign_sender"] >= msr["duplicated"]
    assert f["msr_stale"] <= msr["duplicated"] + msr["reordered"]
    # the restart: silence -> disconnected; then MSRs from a new port: the KRC is pinned, so they
    # are counted and dropped, never answered (a KRC at another address needs a robot restart)
    assert report["counters"]["restarts"] == 1
    assert f["disconnected"] >= 1 and f["foreign_sender"] >= 10
    kinds = [k for _, k, _ in remote.events]
    assert kinds.index("disconnected") < kinds.index("foreign_sender")
    assert "krc_address_changed" not in f
    assert remote.answered == remote.received


def test_remote_reports_disconnection(remote, tmp_path):
    emulated_run(remote, tmp_path, 100, ["--pacing", "realtime", "--cycles", "100"], start_at=10**6)
    assert remote.faults["disconnected"] == 0  # not during the run
    assert remote.receive(20 * PERIOD * 1.5) is None
    assert not remote.connected and remote.faults["disconnected"] == 1


def test_injected_latency_is_what_the_krc_measures(remote, tmp_path):
    tr_q, report = emulated_run(
        remote, tmp_path, 400, [
            "--pacing", "realtime", "--cycles", "400", "--latency-ms", "1.0", "--faults-on", "cmd"
        ], start_at=10**6
    )
    assert report["rtt_us"]["p50"] >= 1000.0  # 1 ms added to every answer
    assert report["counters"]["missed"] <= (0.05 if STRICT else 0.2) * 400
    # the KRC's own statistics, as the remote reads them in the MSR
    m = remote.measurement
    # the 1 ms injected plus the loop's own answer time (a stall of the shared CI host adds to the mean)
    assert 1.0e-3 <= m.stats.latency < (0.3 if STRICT else 0.6) * PERIOD + 1e-3
    assert len(tr_q.state) + remote.faults["msr_skipped"] == 400
