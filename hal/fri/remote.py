"""``FriRemoteBackend``: the FRI 1.x remote side over UDP — the backend that drives a real KRC.

The KRC (or ``anycontact emulator``, which speaks the same wire format) sends one MSR datagram per
sample period; this backend answers each one with exactly one CMD datagram:

* binds ``bind:port`` (default 0.0.0.0:49938; tests use port 0) and **pins the KRC's address once
  per process** (:meth:`FriRemoteBackend._accept`): with ``krc_address = (host, port)`` configured
  (the ``real`` profile names the KRC, the launcher passes the emulator's in ``sim``) the first
  valid MSR from exactly that address pins it; otherwise (``"host"`` or nothing) the first sender
  must complete a handshake first -- its MSR is answered with the monitor profile by this backend
  itself (never handed to the robot loop), and only an MSR from the same address that reflects one
  of those CMDs (``reflSeqCount``) pins it, so a sender that cannot receive our datagrams (a spoofed
  source) is never adopted. A pinned address never changes while the process runs: MSRs from any
  other address are counted (``foreign_sender``) and dropped, also after an outage; a KRC that
  comes back from another address needs a restart of the robot service and a fresh handshake.
  Every CMD goes to the pinned address;
* CMD head: ``sendSeqCount`` = own counter + 1, ``reflSeqCount`` = the MSR's ``sendSeqCount``,
  ``packetSize`` 376, ``datagramId`` 0x1005;
* outside command mode, or with drives off, the command is replaced by the monitor profile
  (positions mirrored from ``cmdJntPos + cmdJntPosFriOffset``, nothing added, flags of the
  requested strategy so that friStart finds them already set);
* mode requests go through :class:`anycontact.hal.krl_channel.KrlRequester` (the KRL program on the KRC acts
  on them, see deploy/krl/);
* everything abnormal is counted in :attr:`faults` and described in :attr:`events` (never raised out
  of the receive path): rejected datagrams, datagrams from a foreign address, a new KRC address,
  sequence jumps and lost MSRs, stale/duplicated MSRs (dropped, not answered), an MSR left
  unanswered because the loop fell a period behind and a newer one was already waiting (it answers
  the newest: ``msr_skipped``), a KRC restart, a fall
  back from command mode that nobody asked for, and disconnection (no MSR for
  ``disconnect_periods`` sample periods -> :attr:`connected` is False).
"""

from __future__ import annotations

import collections
import socket
import time
from collections.abc import Iterator

import numpy as np

from anycontact.common.kernels import all_finite
from anycontact.common.rt import apply_thread_realtime, restore_thread_scheduling, save_thread_scheduling
from anycontact.hal.fri.codec import MSR_SIZE, CmdCodec, MsrCodec, next_seq, seq_diff
from anycontact.hal.fri.profiles import monitor_command
from anycontact.hal.interface import STRATEGY_FLAGS, Command, FriState, Measurement, RobotBackend, Strategy
from anycontact.hal.krl_channel import ACT_STRATEGY, MODE_CLOSE, MODE_COMMAND, MODE_MONITOR, KrlRequester

DEFAULT_PORT = 49938
#: an MSR up to this many sequence numbers behind the last one is a duplicate / reordered datagram
STALE_WINDOW = 8
#: a forward jump larger than this (or a backward one beyond STALE_WINDOW) is a KRC restart
MAX_LOSS_JUMP = 1000
LATENCY_RING = 4096
#: MSRs a not yet pinned sender has to reflect one of our CMDs before it is given up
HANDSHAKE_MSRS = 40

FAULT_NAMES = (
    "disconnected",  # no MSR for disconnect_periods periods (once per outage)
    "foreign_sender",  # valid MSR from another address than the pinned / handshaking KRC (dropped)
    "handshake",  # MSRs of a not yet pinned sender, answered by the backend itself (not returned)
    "handshake_failed",  # a sender that did not reflect our CMDs within HANDSHAKE_MSRS MSRs (dropped)
    "seq_jump",  # MSR sequence skipped forward (some MSRs lost on the way)
    "msr_lost",  # how many MSRs those jumps skipped in total
    "msr_stale",  # duplicated or reordered old MSR (dropped, not answered)
    "msr_skipped",  # valid MSR not answered because a newer one from the KRC was already queued
    "krc_restart",  # sequence counter restarted
    "fell_back",  # KRC left command mode without being asked
    "unanswered",  # an MSR was followed by the next one before send() answered it
    "send_without_msr",  # send() with no MSR pending (not sent: one CMD per MSR)
    "nonfinite_command",  # command with NaN/inf replaced by the monitor profile
    "socket_error",  # recv/send OSError (e.g. ICMP port unreachable)
    "unknown_enum",  # MSR state/quality/control value unknown (mapped to the safe member)
)


class FriRemoteBackend(RobotBackend):
    """FRI 1.x remote over UDP. One instance = one socket = one KRC. Not thread-safe: one loop owns
    it (``send`` may run on another thread while that loop waits between ``receive`` calls, see
    :attr:`RobotBackend.send_is_cheap`)."""

    kind = "fri"
    send_is_cheap = True  # encode + sendto

    def __init__(
        self,
        bind: str = "0.0.0.0",
        port: int = DEFAULT_PORT,
        *,
        disconnect_periods: int = 20,
        period_s: float | None = None,
        cpu: int | None = None,
        rt_priority: int | None = None,
        krc_address: tuple[str, int] | str | None = None,
    ) -> None:
        """``period_s``: expected sample period [s] (default: learned from the MSR's
        ``desiredMsrSampleTime``, 5 ms until then). ``cpu``/``rt_priority``: pin the calling
        thread and use SCHED_FIFO at that priority, falling back gracefully when not permitted.
        ``krc_address``: accept MSRs only from this KRC: ``(host, port)``, ``"host:port"`` (pinned by
        its first valid MSR) or just ``"host"`` (any source port of that host, pinned by the
        handshake); default: any sender, pinned by the handshake (see the module docstring)."""
        if disconnect_periods < 1:
            raise ValueError("disconnect_periods must be >= 1")
        self.bind, self.port = bind, int(port)
        self.disconnect_periods = int(disconnect_periods)
        self._configured_period = period_s
        self.period_s = period_s or 0.005
        self.cpu, self.rt_priority = cpu, rt_priority
        self._krc_host, self._krc_port = _parse_krc_address(krc_address)
        self.realtime: dict[str, object] = {}
        self.requester = KrlRequester()
        self.msr_codec, self.cmd_codec = MsrCodec(), CmdCodec()
        self.measurement = Measurement()
        self._out = Command()
        self._sock: socket.socket | None = None
        self._saved_sched: tuple[object, object, object] = (None, None, None)
        self._faults = dict.fromkeys(FAULT_NAMES, 0)
        #: recent abnormal events: (monotonic_ns, fault name, human-readable detail)
        self.events: collections.deque[tuple[int, str, str]] = collections.deque(maxlen=256)
        #: where the CMDs go: pinned once for this process (see the module docstring)
        self.krc_address: tuple[str, int] | None = None
        self._candidate: tuple[str, int] | None = None  # sender in the handshake
        self._candidate_msrs = 0
        self._handshake_first = 0  # first and last CMD seq answered to the candidate
        self._handshake_cmd_seq = 0
        self.received = 0  # valid MSRs accepted
        self.answered = 0  # CMDs sent
        #: receive -> send time of the last answers [ns], ring buffer
        self.answer_ns = np.zeros(LATENCY_RING, dtype=np.int64)
        self._reset_link()

    def _reset_link(self) -> None:
        self._last_seq: int | None = None
        self._last_recv_ns = 0
        self._pending = False
        self._cmd_seq = 0
        self._was_command = False
        self._disconnected_reported = False

    # ---------------------------------------------------------------- lifecycle
    def open(self) -> None:
        """Bind the socket, load the compiled command check, enter real-time scheduling if asked."""
        if self._sock is not None:
            return
        # the command check is first needed on the first command-mode cycle; loading its compiled
        # code there (numba's cache, ~0.2 s on a slow host) made the remote skip ~45 MSRs and the KRC
        # drop out of command mode on quality (measured: command mode held 1 cycle). Load it now
        _finite(self._out)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.bind, self.port))
        except OSError:
            sock.close()
            raise
        self._sock = sock
        self.port = sock.getsockname()[1]
        self._saved_sched = save_thread_scheduling()
        self.realtime = apply_thread_realtime(self.cpu, self.rt_priority)

    def close(self) -> None:
        """Close the socket and give the calling thread back its CPU set and scheduling policy."""
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()
            if self.cpu is not None or self.rt_priority is not None:
                restore_thread_scheduling(self._saved_sched)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port) — port resolved when bound to 0."""
        return (self.bind, self.port)

    # ---------------------------------------------------------------- cycle
    def receive(self, timeout_s: float) -> Measurement | None:
        """Block up to ``timeout_s`` for the next valid MSR from the KRC; None on timeout."""
        sock = self._sock
        if sock is None:
            raise RuntimeError("FriRemoteBackend.receive() before open()")
        deadline = time.monotonic() + max(0.0, timeout_s)
        buf, codec, msr = self.msr_codec.buffer, self.msr_codec, self.measurement
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                self._check_disconnected()
                return None
            sock.settimeout(remaining)
            try:
                nbytes, addr = sock.recvfrom_into(buf)
            except TimeoutError:
                self._check_disconnected()
                return None
            except OSError as exc:
                self._fault("socket_error", f"recv: {exc}")
                continue
            now_ns = time.monotonic_ns()
            unknown_before = codec.unknown_enum
            if not codec.decode_from_buffer(nbytes, msr):
                continue
            if codec.unknown_enum != unknown_before:
                self._faults["unknown_enum"] += 1
            if not self._accept(addr, msr, now_ns):
                continue
            if self._newer_msr_queued(sock):
                # this loop is a period or more behind: the answer to this MSR can only come after
                # the KRC's deadline; answering it would make the next one late too (measured on the
                # stack: a 27 ms stall of the robot, then four queued MSRs answered one after another,
                # each too late: the KRC left command mode). Take the newer one instead
                self._faults["msr_skipped"] += 1
                self._pending = False
                self.received -= 1  # ``received`` counts the MSRs handed to the caller
                continue
            return msr

    def measurements(self, cycles: int, first_timeout_s: float, timeout_s: float = 1.0) -> Iterator[Measurement]:
        """Up to ``cycles`` measurements in turn, each from :meth:`receive`: the first may take
        ``first_timeout_s`` [s] (a KRC or emulator that is still starting), every later one
        ``timeout_s`` [s]; ends early at the first timeout. Each is the backend's one
        :class:`Measurement` object, valid until the next one is received."""
        for n in range(cycles):
            m = self.receive(first_timeout_s if n == 0 else timeout_s)
            if m is None:
                return
            yield m

    def _newer_msr_queued(self, sock: socket.socket) -> bool:
        """True when a datagram of an MSR's size from the pinned KRC is already waiting (not read)."""
        timeout = sock.gettimeout()
        sock.settimeout(0.0)  # in timeout mode Python would first wait for a datagram (MSG_DONTWAIT or not)
        try:
            data, addr = sock.recvfrom(MSR_SIZE + 1, socket.MSG_PEEK)
        except OSError:  # BlockingIOError: nothing queued
            return False
        finally:
            sock.settimeout(timeout)
        return len(data) == MSR_SIZE and addr == self.krc_address

    def _accept(self, addr: tuple[str, int], msr: Measurement, now_ns: int) -> bool:
        """Address and sequence bookkeeping for one decoded MSR; False = drop it."""
        if self._last_recv_ns and not self._link_alive(now_ns):
            self._check_disconnected()  # the outage is reported before whatever ended it
        if self.krc_address is None and not self._pin(addr, msr):
            return False
        if addr != self.krc_address:
            self._fault("foreign_sender", f"MSR from {addr[0]}:{addr[1]}, the KRC is {self.krc_address[0]}:"
                        f"{self.krc_address[1]} (pinned: restart the robot service to talk to another)")
            return False
        seq = msr.send_seq
        if self._last_seq is not None:
            d = seq_diff(seq, self._last_seq)
            if d != 1:
                if -STALE_WINDOW <= d <= 0 and self._link_alive(now_ns):
                    self._faults["msr_stale"] += 1
                    return False
                if 1 < d <= MAX_LOSS_JUMP and self._link_alive(now_ns):
                    self._faults["seq_jump"] += 1
                    self._faults["msr_lost"] += d - 1
                    self.events.append((now_ns, "seq_jump", f"MSR seq {self._last_seq} -> {seq}: {d - 1} lost"))
                else:
                    self._fault("krc_restart", f"MSR seq {self._last_seq} -> {seq}: sequence restarted")
                    self._cmd_seq = 0
        if self._pending:
            self._faults["unanswered"] += 1
        self._last_seq = seq
        self._last_recv_ns = now_ns
        self._disconnected_reported = False
        msr.recv_ns = now_ns
        if self._configured_period is None and msr.desired_msr_sample_time > 0.0:
            self.period_s = float(msr.desired_msr_sample_time)
        in_command = msr.state == FriState.CMD
        if self._was_command and not in_command and self.requester.mode == MODE_COMMAND:
            self._fault("fell_back", f"KRC left command mode (state {msr.state.name}, quality {msr.quality.name})")
        self._was_command = in_command
        self._pending = True
        self.received += 1
        return True

    def _pin(self, addr: tuple[str, int], msr: Measurement) -> bool:
        """Not pinned yet: True when ``addr`` becomes the KRC with this MSR (configured address, or
        the handshake completed); else the MSR is dropped (or answered as part of the handshake)."""
        if (self._krc_host is not None and addr[0] != self._krc_host) or (
            self._krc_port is not None and addr[1] != self._krc_port
        ):
            self._fault("foreign_sender", f"MSR from {addr[0]}:{addr[1]}, configured KRC {self._krc_host}"
                        + (f":{self._krc_port}" if self._krc_port is not None else ""))
            return False
        if self._krc_port is not None:  # the configured (host, port): trusted by configuration
            self.krc_address = addr
            self.events.append((time.monotonic_ns(), "pinned", f"KRC {addr[0]}:{addr[1]} (configured)"))
            return True
        if self._candidate is not None and addr != self._candidate:
            self._fault("foreign_sender", f"MSR from {addr[0]}:{addr[1]} during the handshake with "
                        f"{self._candidate[0]}:{self._candidate[1]}")
            return False
        if self._candidate is not None and self._candidate_msrs and 0 <= seq_diff(
                msr.refl_seq, self._handshake_first) <= seq_diff(self._handshake_cmd_seq, self._handshake_first):
            self.krc_address, self._candidate = addr, None
            self.events.append((time.monotonic_ns(), "pinned", f"KRC {addr[0]}:{addr[1]} (handshake)"))
            return True
        if self._candidate is None:
            self._candidate, self._candidate_msrs = addr, 0
        self._candidate_msrs += 1
        if self._candidate_msrs > HANDSHAKE_MSRS:
            self._fault("handshake_failed", f"{addr[0]}:{addr[1]} reflected none of our CMDs in {HANDSHAKE_MSRS} MSRs")
            self._candidate = None
            return False
        self._faults["handshake"] += 1
        self._answer_handshake(addr, msr)
        return False

    def _answer_handshake(self, addr: tuple[str, int], msr: Measurement) -> None:
        """Answer a not yet pinned sender's MSR with the monitor profile (positions mirrored,
        nothing added): it must reflect this CMD's sequence number to be pinned."""
        out = self._out
        monitor_command(out, msr, self._strategy(msr))
        self.requester.stamp(out.krl.int)
        self._cmd_seq = next_seq(self._cmd_seq)
        if self._candidate_msrs == 1:
            self._handshake_first = self._cmd_seq
        self._handshake_cmd_seq = self._cmd_seq
        wire = self.cmd_codec.encode(out, send_seq=self._cmd_seq, refl_seq=msr.send_seq)
        try:
            assert self._sock is not None
            self._sock.sendto(wire, addr)
        except OSError as exc:
            self._fault("socket_error", f"send: {exc}")

    def send(self, command: Command) -> None:
        """Answer the pending MSR with ``command`` (profile rules applied to a private copy)."""
        msr = self.measurement
        if not self._pending or self._sock is None or self.krc_address is None:
            self._faults["send_without_msr"] += 1
            return
        out = self._out
        out.copy_from(command)
        strategy = self._strategy(msr)
        if msr.state != FriState.CMD or not msr.drives_on:
            monitor_command(out, msr, strategy)
        else:
            out.flags = STRATEGY_FLAGS.get(strategy, out.flags)
            if not _finite(out):
                self._faults["nonfinite_command"] += 1
                monitor_command(out, msr, strategy)
        self.requester.stamp(out.krl.int)
        self._cmd_seq = next_seq(self._cmd_seq)
        wire = self.cmd_codec.encode(out, send_seq=self._cmd_seq, refl_seq=msr.send_seq)
        try:
            self._sock.sendto(wire, self.krc_address)
        except OSError as exc:
            self._fault("socket_error", f"send: {exc}")
        self.answer_ns[self.answered % LATENCY_RING] = time.monotonic_ns() - msr.recv_ns
        self._pending = False
        self.answered += 1

    def _strategy(self, msr: Measurement) -> Strategy:
        """The strategy the flags must match: the requested one, else the one the KRL reports."""
        for value in (self.requester.strategy, int(msr.krl.int[ACT_STRATEGY])):
            if value in _STRATEGY_VALUES:
                return Strategy(value)
        return Strategy.JOINT_IMPEDANCE

    # ---------------------------------------------------------------- modes
    def request_command_mode(self, strategy: Strategy = Strategy.JOINT_IMPEDANCE) -> None:
        if int(strategy) not in _STRATEGY_VALUES:
            raise ValueError(f"unsupported strategy {strategy!r}; supported: {sorted(_STRATEGY_VALUES)}")
        self.requester.request(MODE_COMMAND, int(strategy))

    def request_monitor_mode(self) -> None:
        self.requester.request(MODE_MONITOR)

    def request_close(self) -> None:
        """Ask the KRL program to friStop/friClose and end."""
        self.requester.request(MODE_CLOSE)

    @property
    def request_acknowledged(self) -> bool:
        """True once the KRL program reports it acted on the latest request."""
        return self.requester.acknowledged(self.measurement.krl.int)

    # ---------------------------------------------------------------- health
    def _link_alive(self, now_ns: int) -> bool:
        return self._last_recv_ns != 0 and now_ns - self._last_recv_ns < self._disconnect_ns()

    def _disconnect_ns(self) -> int:
        return int(self.disconnect_periods * self.period_s * 1e9)

    def _check_disconnected(self) -> None:
        if self._last_recv_ns and not self._disconnected_reported and not self.connected:
            self._disconnected_reported = True
            self._pending = False
            self._was_command = False
            self._fault("disconnected", f"no MSR for {self.disconnect_periods} periods")

    @property
    def connected(self) -> bool:
        return self._link_alive(time.monotonic_ns())

    @property
    def faults(self) -> dict[str, int]:
        out = dict(self._faults)
        out.update({f"rejected_{k}": v for k, v in self.msr_codec.rejected.as_dict().items()})
        return out

    def _fault(self, name: str, detail: str) -> None:
        self._faults[name] += 1
        self.events.append((time.monotonic_ns(), name, detail))

    def answer_latency_us(self) -> np.ndarray:
        """Receive -> send times of the last answers [µs] (allocates; for reports, not the cycle)."""
        n = min(self.answered, LATENCY_RING)
        return self.answer_ns[:n] / 1e3


_STRATEGY_VALUES = frozenset(int(s) for s in STRATEGY_FLAGS)


def _finite(cmd: Command) -> bool:
    """Every float of the command finite (one compiled pass over its float buffer)."""
    return all_finite(cmd.floats)


def _parse_krc_address(value: tuple[str, int] | list | str | None) -> tuple[str | None, int | None]:
    """(host, port) filter from ``(host, port)``, ``"host:port"``, ``"host"`` or None (hosts resolved)."""
    if value is None:
        return None, None
    if isinstance(value, str):
        host, sep, port = value.rpartition(":")
        host, port_n = (host, int(port)) if sep and port.isdigit() else (value, None)
    else:
        host, port_n = str(value[0]), int(value[1])
    return socket.gethostbyname(host), port_n
