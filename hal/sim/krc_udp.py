"""The emulator as a KRC on the network: FRI 1.x over real UDP datagrams (the link; the command line
``anycontact emulator`` is :mod:`anycontact.hal.sim.emulator_cli`).

:class:`KrcUdpLink` wraps a :class:`anycontact.hal.sim.emulator.LwrEmulator` and plays the KRC's side of
FRI against a remote (e.g. :class:`anycontact.hal.fri.remote.FriRemoteBackend` in another process):

* every sample period it encodes the emulator's measurement MSR_k (:mod:`anycontact.hal.fri.codec`) and sends
  it to the remote's address, then waits for the CMD whose ``reflSeqCount`` answers MSR_k;
* the emulator then integrates one period with that answer and the answer's real round-trip
  latency (MSR send -> CMD receipt, host monotonic clock), or with ``None`` when nothing valid
  arrived before the answer deadline, so its statistics, quality, fall backs and stops act on what
  actually arrived over the socket.

Pacing:

* ``realtime``: absolute deadlines on ``time.monotonic_ns`` (t_k = t_0 + k T). MSR_k leaves at t_k
  whatever the remote does. The period's physics starts as soon as the answer arrives, at the
  latest at t_k + ``answer_window`` T (default 0.7) or t_k+1 minus a reserve for the physics
  (:attr:`KrcUdpLink.step_reserve_ns`, from the 90th percentile of the recent step costs),
  whichever is earlier, so a missing answer does not make the next MSR late; the period is then
  bridged with the previous command. An answer that still arrives before t_k+1 (less the 0.2 ms
  send spin) is *in time* for FRI's statistics and quality, as at a real KRC whose answer window
  is the period, and becomes the command that bridges the next period if that one's answer is
  missing too (``answered_after_physics``). Only answers later than that are misses (``missed``;
  arriving still later they are counted ``late_cmd`` and dropped). If the emulator itself falls
  more than one period behind, the schedule is shifted (counted in ``overruns``), never caught
  up with a burst; an MSR that left more than ``LATE_SEND_FRACTION`` T after its deadline
  re-anchors the schedule on its actual send (``late_sends``), and a wait for the answer from which
  this process woke up that late (the host did not run it) stops the KRC's clock for as long and
  goes on waiting (``stalls``): the emulator's own lateness is never charged to the remote. (Measured
  on the stack: whole-host stalls of 10-45 ms — the kernel's RT throttling, the VM — froze the KRC
  and the remote alike, and the KRC counted three misses in a row and left command mode.)
* ``lockstep``: MSR_{k+1} leaves as soon as MSR_k's answer has arrived and the period is
  integrated; the answer is given the fixed ``lockstep_latency_s`` (so the KRC's quality does not
  depend on host load and runs are reproducible). No answer within ``lockstep_timeout_s`` = miss.

Wire choices: the MSR ``sendSeqCount`` is this link's own counter (restarted by a KRC restart),
``reflSeqCount`` the last in-time command's ``sendSeqCount``.

Fault injection (seeded, :mod:`anycontact.hal.sim.link_faults`, applied to MSRs, CMDs or both): loss
rate, loss bursts, blackout windows (every datagram lost), added latency and jitter, duplicates,
reordering; and KRC restarts (:attr:`KrcUdpLink.restart_at_s`): FRI closed, no MSR for ``restart_pause_s``, then the KRL
program starts again (friOpen, monitor mode) with a new sequence, optionally from a new UDP port
(a "new KRC address" for the remote).

``on_period(emulator)`` is called once per period after the physics step, in the time left before
the next MSR: outside the part that must meet the send deadline, and its cost is not part of the
physics reserve, so it never narrows the answer window (e.g. the sim bridge takes the ground truth
there). Not right after an MSR: the sim bridge's threads would then compete with the remote's.
"""

from __future__ import annotations

import math
import random
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from anycontact.hal.fri.codec import CmdCodec, MsrCodec, next_seq
from anycontact.hal.interface import Command
from anycontact.hal.sim.link_faults import FaultyChannel, LinkFaults

if TYPE_CHECKING:
    from anycontact.hal.sim.emulator import LwrEmulator

__all__ = ["PACINGS", "KrcLinkConfig", "KrcUdpLink"]

PACINGS = ("realtime", "lockstep")
RING = 1 << 16  # samples kept for the timing statistics
STEP_MARGIN_NS = 300_000  # kept free before a deadline on top of the physics cost (at most 0.1 T)
STEP_WINDOW = 100  # step costs the physics reserve is estimated from
SPIN_NS = 200_000  # busy-wait the last 0.2 ms before an MSR deadline (select wakes up coarsely),
#: but at most this fraction of the period: at 1 ms a 0.2 ms spin is a fifth of a core (the sim
#: bridge 48.5 % of a core against 38.0 % with 0.1 ms in `bench loop --periods 0.001 --configs
#: composed`, 8 against 15 misses of 15 000 and no command-mode loss in either); 5 ms keeps 0.2 ms
SPIN_FRACTION = 0.1
#: realtime: an MSR sent later than this fraction of the period after its deadline re-anchors the
#: schedule on the actual send (counted ``late_sends``). Measured without it (natural-inertia on the
#: stack, load 7-9): a KRC miss whose MSR left 2.6 ms late had 0.86 ms of answer window left, and
#: three such misses in a row (the remote answering in 2.5-3.4 ms) dropped the KRC to monitor mode
LATE_SEND_FRACTION = 0.1


@dataclass
class KrcLinkConfig:
    """How the emulated KRC talks to the remote."""

    remote: tuple[str, int] = ("127.0.0.1", 49938)
    bind: tuple[str, int] = ("0.0.0.0", 0)
    pacing: str = "realtime"
    answer_window: float = 0.7  # realtime: fraction of the period the answer may take
    lockstep_latency_s: float = 2e-4  # lockstep: the latency reported to the emulator's statistics
    lockstep_timeout_s: float = 1.0  # lockstep: no answer within this = miss
    msr_faults: LinkFaults = field(default_factory=LinkFaults)
    cmd_faults: LinkFaults = field(default_factory=LinkFaults)
    restart_at_s: tuple[float, ...] = ()  # KRC times of KRC restarts
    restart_pause_s: float = 0.2  # no MSR for this long during a restart
    restart_new_port: bool = False  # after a restart, send from a new UDP port
    seed: int = 0

    def validate(self) -> None:
        if self.pacing not in PACINGS:
            raise ValueError(f"pacing must be one of {PACINGS}, got {self.pacing!r}")
        if not 0.05 <= self.answer_window <= 1.0:
            raise ValueError("answer_window must be within 0.05..1 (fraction of the period)")
        self.msr_faults.validate()
        self.cmd_faults.validate()


class KrcUdpLink:
    """The emulated KRC on a UDP socket. ``run()`` blocks; ``stop()`` (any thread/signal) ends it."""

    def __init__(
        self,
        emulator: LwrEmulator,
        config: KrcLinkConfig | None = None,
        on_period: Callable[[LwrEmulator], None] | None = None,
    ) -> None:
        self.config = cfg = config or KrcLinkConfig()
        cfg.validate()
        self.emulator = emulator
        self.on_period = on_period
        self.period_s = float(emulator.period)
        self.period_ns = round(self.period_s * 1e9)
        self.msr_codec, self.cmd_codec = MsrCodec(), CmdCodec()
        self._rx, self._answer = Command(), Command()
        rng = random.Random(cfg.seed)
        hold = 1.5 * self.period_s
        self.msr_channel = FaultyChannel(cfg.msr_faults, random.Random(rng.random()), hold)
        self.cmd_channel = FaultyChannel(cfg.cmd_faults, random.Random(rng.random()), hold)
        self._restarts = sorted(cfg.restart_at_s)
        self._stop = threading.Event()
        self.sock: socket.socket | None = None
        self.seq = 0
        self.cycles = 0
        self.counters = {
            "msr_sent": 0,  # MSRs handed to the network (before MSR-side fault injection)
            "answered": 0,  # periods integrated with an in-time answer
            "missed": 0,  # no valid answer within the period (a miss for FRI's statistics)
            "answered_after_physics": 0,  # realtime: in the period, after its physics had to start
            "late_cmd": 0,  # valid CMDs answering an older MSR (arrived after their deadline)
            "duplicate_cmd": 0,  # a second CMD for an already answered MSR
            "unexpected_cmd": 0,  # CMD answering an MSR never sent (future/unknown seq)
            "foreign_cmd": 0,  # valid CMD from another address than the remote's
            "overruns": 0,  # realtime: schedule shifted because the emulator was > 1 period late
            "late_sends": 0,  # realtime: MSR sent > LATE_SEND_FRACTION T late, the period re-anchored on it
            "stalls": 0,  # realtime: answer waits this process woke from that late, the clock stopped as long
            "restarts": 0,
            "socket_errors": 0,
        }
        self.send_jitter_ns = np.zeros(RING, dtype=np.int64)  # MSR send time - deadline
        self.rtt_ns = np.zeros(RING, dtype=np.int64)  # MSR send -> answer receipt
        self.step_cost_ns = np.zeros(RING, dtype=np.int64)  # the period's physics (answer -> done)
        self.window_ns = np.zeros(RING, dtype=np.int64)  # realtime: MSR deadline -> answer deadline
        self._n_rtt = 0
        self._got_ns: int | None = None  # delivery time of the answer just dispatched
        self._answered_seq = -1  # MSR seq of the last answer taken
        self._remote = cfg.remote
        self._step_cost = np.zeros(STEP_WINDOW, dtype=np.int64)
        #: realtime: time kept free before the next deadline for the physics of the period
        self._margin_ns = min(STEP_MARGIN_NS, self.period_ns // 10)
        self.step_reserve_ns = self._margin_ns
        self._late_send_ns = int(LATE_SEND_FRACTION * self.period_ns)
        self._spin_ns = min(SPIN_NS, int(SPIN_FRACTION * self.period_ns))
        self._stalled_ns = 0  # realtime: how much later than asked this process woke in the current wait

    # ------------------------------------------------------------------ socket
    def open(self, any_port: bool = False) -> None:
        """Bind ``config.bind`` (``any_port``: its host on a free port, the restart to a new port)."""
        if self.sock is None:
            host, port = self.config.remote
            self._remote = (socket.gethostbyname(host), int(port))
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind((self.config.bind[0], 0) if any_port else self.config.bind)
            self.sock.setblocking(False)

    def close(self) -> None:
        sock, self.sock = self.sock, None
        if sock is not None:
            sock.close()

    @property
    def local_address(self) -> tuple[str, int]:
        assert self.sock is not None
        return self.sock.getsockname()

    def stop(self) -> None:
        self._stop.set()

    # ------------------------------------------------------------------ run
    def run(self, duration_s: float | None = None, cycles: int | None = None) -> dict:
        """Run until ``stop()``, ``duration_s`` of KRC time or ``cycles`` periods; returns :meth:`report`."""
        from anycontact.hal.sim.emulator import compile_kernels

        # every compiled function of the command path loaded before the first MSR: otherwise the
        # first command-mode period pays numba's cache load (several ms to 0.5 s) and its late MSRs
        # count as the remote's misses
        compile_kernels()
        self.open()
        max_cycles = math.inf if cycles is None else cycles
        if duration_s is not None:
            max_cycles = min(max_cycles, round(duration_s / self.period_s))
        lockstep = self.config.pacing == "lockstep"
        t0 = time.monotonic_ns()
        k_sched = 0  # index of the next deadline t0 + k_sched T
        while self.cycles < max_cycles and not self._stop.is_set():
            if self._restarts and self.emulator.time >= self._restarts[0] - 1e-9:
                self._restarts.pop(0)
                t0, k_sched = self._krc_restart(t0, k_sched)
                continue
            if lockstep:
                deadline_ns = time.monotonic_ns()
            else:
                deadline_ns = t0 + k_sched * self.period_ns
                self._service_until(deadline_ns - self._spin_ns, None)
                while time.monotonic_ns() < deadline_ns:
                    pass
            sent_ns = self._send_msr(deadline_ns)
            if not lockstep and sent_ns - deadline_ns > self._late_send_ns:
                # the emulator itself sent late (its own physics or the host): re-anchor the period on
                # the actual send, so the remote keeps its whole answer window (a real KRC never
                # sends late; charging its lateness to the remote dropped command mode, see below)
                shift = sent_ns - deadline_ns
                t0 += shift
                deadline_ns = sent_ns
                self.counters["late_sends"] += 1
            if lockstep:
                answer_deadline = sent_ns + int(self.config.lockstep_timeout_s * 1e9)
            else:
                answer_deadline = self._answer_deadline(deadline_ns)
                self.window_ns[self.counters["msr_sent"] % RING] = answer_deadline - deadline_ns
            self._stalled_ns = 0
            stopped_ns = 0  # this period's KRC clock stops (the host stalled this process)
            got_ns = self._service_until(answer_deadline, self.seq)
            while got_ns is None and not lockstep and self._stalled_ns and not self._stop.is_set():
                # this process was not running while it waited (the host stalled it): its clock
                # stops for as long, and the remote gets the time back (it was stalled too, or answers now)
                t0, answer_deadline, stopped_ns = t0 + self._stalled_ns, answer_deadline + self._stalled_ns, \
                    stopped_ns + self._stalled_ns
                self._stalled_ns = 0
                self.counters["stalls"] += 1
                got_ns = self._service_until(answer_deadline, self.seq)
            t_step = time.monotonic_ns()
            if got_ns is None and lockstep:
                self.counters["missed"] += 1
                self.emulator.step(None, None)
            elif got_ns is None:
                # the physics must start now (bridged with the previous command); an answer that
                # still comes before the next MSR is in time for FRI's statistics, not applied
                self.emulator.step(None, None, record=False)
                step_cost = time.monotonic_ns() - t_step
                self._stalled_ns = 0
                late_ns = self._service_until(t0 + (k_sched + 1) * self.period_ns - self._spin_ns, self.seq)
                while late_ns is None and self._stalled_ns and not self._stop.is_set():
                    t0, stopped_ns, self._stalled_ns = t0 + self._stalled_ns, stopped_ns + self._stalled_ns, 0
                    self.counters["stalls"] += 1
                    late_ns = self._service_until(t0 + (k_sched + 1) * self.period_ns - self._spin_ns, self.seq)
                if late_ns is None:
                    self.counters["missed"] += 1
                    self.emulator.record_answer(None)
                else:
                    self.counters["answered"] += 1
                    self.counters["answered_after_physics"] += 1
                    self.rtt_ns[self._n_rtt % RING] = late_ns - sent_ns
                    self._n_rtt += 1
                    self.emulator.record_answer((late_ns - sent_ns - stopped_ns) * 1e-9, self._answer)
            else:
                self.counters["answered"] += 1
                lat = self.config.lockstep_latency_s if lockstep else (got_ns - sent_ns - stopped_ns) * 1e-9
                self.rtt_ns[self._n_rtt % RING] = got_ns - sent_ns
                self._n_rtt += 1
                self.emulator.step(self._answer, lat)
            if got_ns is not None or lockstep:
                step_cost = time.monotonic_ns() - t_step
            self.cycles += 1
            self._track_step_cost(step_cost)
            if self.on_period is not None:
                # after the physics, in the time left before the next MSR (when the remote is idle:
                # right after an MSR its threads would compete with the remote's for the cores);
                # not part of the physics reserve, so it never narrows the answer window
                self.on_period(self.emulator)
            k_sched += 1
            if not lockstep:
                behind = time.monotonic_ns() - (t0 + k_sched * self.period_ns)
                if behind > self.period_ns:
                    k_sched += behind // self.period_ns
                    self.counters["overruns"] += 1
        return self.report()

    def _answer_deadline(self, deadline_ns: int) -> int:
        """Realtime: wait for the answer until ``answer_window`` T, but never so long that the
        period's physics (``step_reserve_ns``) would make the next MSR late."""
        by_window = deadline_ns + int(self.config.answer_window * self.period_ns)
        by_reserve = deadline_ns + self.period_ns - self.step_reserve_ns
        return max(deadline_ns, min(by_window, by_reserve))

    def _track_step_cost(self, cost_ns: int) -> None:
        """Reserve for the period's physics: 1.2 x the 90th percentile of the last
        ``STEP_WINDOW`` step costs + min(``STEP_MARGIN_NS``, 0.1 T), at most 0.8 T."""
        i = (self.cycles - 1) % STEP_WINDOW  # self.cycles counts this period already
        self._step_cost[i] = cost_ns
        self.step_cost_ns[(self.cycles - 1) % RING] = cost_ns
        if i == STEP_WINDOW - 1 or self.cycles < STEP_WINDOW:
            n = min(self.cycles, STEP_WINDOW)
            p90 = int(np.partition(self._step_cost[:n], int(0.9 * (n - 1)))[int(0.9 * (n - 1))])
            self.step_reserve_ns = min(int(1.2 * p90) + self._margin_ns, int(0.8 * self.period_ns))

    def _send_msr(self, deadline_ns: int) -> int:
        """Encode and send MSR_k now; returns the send time [monotonic ns]."""
        msr = self.emulator.measurement
        self.seq = next_seq(self.seq)
        wire = self.msr_codec.encode(msr, send_seq=self.seq, refl_seq=msr.refl_seq)
        now = time.monotonic_ns()
        self.send_jitter_ns[self.counters["msr_sent"] % RING] = now - deadline_ns
        self.counters["msr_sent"] += 1
        if self.msr_channel.faults.active:
            self.msr_channel.offer(wire, now, self.emulator.time)
            self._flush_msr(now)
        else:
            self._sendto(wire)
        return now

    def _sendto(self, data: bytes | memoryview) -> None:
        try:
            self.sock.sendto(data, self._remote)  # type: ignore[union-attr]
        except OSError:
            self.counters["socket_errors"] += 1

    def _flush_msr(self, now_ns: int) -> None:
        while (data := self.msr_channel.pop_due(now_ns)) is not None:
            self._sendto(data)

    def _service_until(self, until_ns: int, want_seq: int | None) -> int | None:
        """Receive and dispatch datagrams until ``until_ns``; with ``want_seq``, return as soon as
        the CMD answering it is delivered (its delivery time, ns), else None at ``until_ns``."""
        sock = self.sock
        assert sock is not None
        while True:
            now = time.monotonic_ns()
            self._flush_msr(now)
            got = self._deliver_cmds(now, want_seq)
            if got is not None:
                return got
            if now >= until_ns or self._stop.is_set():
                if want_seq is None or self._stop.is_set():
                    return None
                # what arrived while this thread was busy (e.g. with the physics) still counts
                self._receive_all(want_seq)
                return self._deliver_cmds(now, want_seq)
            wake = until_ns
            for t in (self.msr_channel.next_due_ns(), self.cmd_channel.next_due_ns()):
                if t is not None and t < wake:
                    wake = t
            timeout = min(max(0.0, (wake - now) * 1e-9), 0.05)
            try:
                readable, _, _ = select.select((sock,), (), (), timeout)
            except (OSError, ValueError):
                return None
            if not readable:  # woke up late: the host kept this process from running, for up to
                # the whole wait (when in it the stall began is unknown: the remote is given it all back)
                woke = time.monotonic_ns()
                if woke - (now + int(timeout * 1e9)) > self._late_send_ns:
                    self._stalled_ns += woke - now
            if readable:
                self._receive_all(want_seq)
                if self._got_ns is not None:
                    got, self._got_ns = self._got_ns, None
                    return got

    def _receive_all(self, want_seq: int | None) -> None:
        sock, codec = self.sock, self.cmd_codec
        assert sock is not None
        while True:
            try:
                nbytes, addr = sock.recvfrom_into(codec.buffer)
            except BlockingIOError:
                return
            except OSError:
                self.counters["socket_errors"] += 1
                return
            now = time.monotonic_ns()
            if addr != self._remote:
                self.counters["foreign_cmd"] += 1
                continue
            if self.cmd_channel.faults.active:
                self.cmd_channel.offer(codec.buffer[:nbytes], now, self.emulator.time)
                continue
            if codec.check(nbytes):
                self._dispatch(nbytes, now, want_seq)

    def _deliver_cmds(self, now_ns: int, want_seq: int | None) -> int | None:
        """CMDs whose (fault-injected) delivery time has come; the answer's delivery time or None."""
        codec = self.cmd_codec
        while (data := self.cmd_channel.pop_due(now_ns)) is not None:
            n = len(data)
            codec.buffer[:n] = data
            if codec.check(n):
                self._dispatch(n, now_ns, want_seq)
        got, self._got_ns = self._got_ns, None
        return got

    def _dispatch(self, nbytes: int, now_ns: int, want_seq: int | None) -> None:
        """A valid CMD is in the codec buffer: the answer we wait for, or late / duplicated?"""
        refl = self.cmd_codec.refl_seq
        if want_seq is not None and refl == want_seq and self._got_ns is None and refl != self._answered_seq:
            self.cmd_codec.decode_from_buffer(nbytes, self._rx)
            self._rx, self._answer = self._answer, self._rx
            self._got_ns = now_ns
            self._answered_seq = refl
        elif refl == self._answered_seq:
            self.counters["duplicate_cmd"] += 1
        elif ((self.seq - refl) & 0xFFFF) < 0x8000:  # answers this or an older MSR: too late
            self.counters["late_cmd"] += 1
        else:
            self.counters["unexpected_cmd"] += 1

    def _krc_restart(self, t0: int, k_sched: int) -> tuple[int, int]:
        """KRC restart: FRI closed, silence for ``restart_pause_s`` (physics keeps running, the
        arm holds), then the KRL program starts again: friOpen, new sequence, maybe a new port."""
        emu, cfg = self.emulator, self.config
        self.counters["restarts"] += 1
        emu.fri_close()
        n = max(1, round(cfg.restart_pause_s / self.period_s))
        for _ in range(n):
            if self._stop.is_set():
                break
            emu.step(None, None)
            k_sched += 1
            if cfg.pacing == "realtime":
                self._service_until(t0 + k_sched * self.period_ns, None)
        self.msr_channel.clear()
        self.cmd_channel.clear()
        if cfg.restart_new_port:  # a KRC that comes back from another port than the configured one
            self.close()
            self.open(any_port=True)
        emu.program.reset()
        emu.program.start(emu)
        self.seq = 0
        self._answered_seq = -1
        self._got_ns = None
        return t0, k_sched

    # ------------------------------------------------------------------ results
    def report(self) -> dict:
        """Counters and timing figures (µs) of the run so far (allocates; not for the cycle)."""
        n_j = min(self.counters["msr_sent"], RING)
        n_r = min(self._n_rtt, RING)
        jit = self.send_jitter_ns[:n_j] / 1e3
        rtt = self.rtt_ns[:n_r] / 1e3
        msr = self.emulator.measurement
        return {
            "pacing": self.config.pacing,
            "period_s": self.period_s,
            "cycles": self.cycles,
            "counters": dict(self.counters),
            "msr_faults": dict(self.msr_channel.counts),
            "cmd_faults": dict(self.cmd_channel.counts),
            "rejected_cmd": self.cmd_codec.rejected.as_dict(),
            "send_jitter_us": _percentiles(jit),
            "rtt_us": _percentiles(rtt),
            "step_cost_us": _percentiles(self.step_cost_ns[: min(self.cycles, RING)] / 1e3),
            "answer_window_us": _percentiles(self.window_ns[:n_j] / 1e3) if self.config.pacing == "realtime" else {},
            "rtt_worst_us": sorted((float(x) for x in np.sort(rtt)[-10:]), reverse=True),
            "send_jitter_worst_us": sorted((float(x) for x in np.sort(jit)[-10:]), reverse=True),
            "emulator": {
                "time_s": self.emulator.time,
                "state": msr.state.name,
                "quality": msr.quality.name,
                "miss_counter": int(msr.stats.miss_counter),
                "answer_rate": float(msr.stats.answer_rate),
                "counters": dict(getattr(self.emulator, "counters", {})),
                "last_stop_reason": getattr(self.emulator, "last_stop_reason", ""),
                "power": int(msr.power),
            },
        }


def _percentiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"n": 0}
    p50, p99 = np.percentile(x, [50, 99])
    return {"n": int(x.size), "p50": float(p50), "p99": float(p99), "max": float(x.max()), "mean": float(x.mean())}
