"""The emulated Sunrise cabinet on the network: Sunrise FRI over real UDP datagrams.

:class:`SunriseUdpLink` is :class:`anycontact.hal.sim.krc_udp.KrcUdpLink` (the same pacing ``realtime`` /
``lockstep``, answer window, physics reserve, fault injection and statistics) with Sunrise's wire instead of
FRI 1.x's: every period it encodes the :class:`~anycontact.hal.sim.sunrise_cabinet.SunriseCabinet`'s monitoring
message (:mod:`anycontact.hal.sunrise.codec`, KUKA's byte layout) and sends it to the client (KUKA's default
client port 30200), then waits for the command message whose ``reflectedSequenceCounter`` answers it.

Differences from the FRI 1.x link:

* counters are uint32 (Sunrise's); the monitoring message's ``sequenceCounter`` is this link's own, starting at 1;
* in session state IDLE nothing is sent (a cabinet without an FRI session is silent);
* a datagram that is not a valid command message (malformed, too large, wrong identifier) is counted in
  ``rejected_cmd`` by reason and dropped: it never reaches the arm;
* cabinet restarts (``restart_at_s``) are not emulated (refused).
"""

from __future__ import annotations

import time
from collections.abc import Callable

from anycontact.hal.sim.krc_udp import RING, KrcLinkConfig, KrcUdpLink
from anycontact.hal.sim.sunrise_cabinet import SunriseCabinet
from anycontact.hal.sunrise.codec import CommandCodec, MonitoringCodec
from anycontact.hal.sunrise.messages import CommandMessage
from anycontact.hal.sunrise.schema import DEFAULT_PORT, SEQUENCE_MODULO, SessionState

__all__ = ["DEFAULT_PORT", "SunriseUdpLink", "copy_command"]


def copy_command(src: CommandMessage, dst: CommandMessage) -> CommandMessage:
    """``dst`` := ``src`` (the fields the controller acts on; arrays copied in place)."""
    dst.present = src.present
    dst.message_id = src.message_id
    dst.sequence_counter = src.sequence_counter
    dst.reflected_sequence_counter = src.reflected_sequence_counter
    dst.joint_position[:] = src.joint_position
    dst.joint_torque[:] = src.joint_torque
    dst.wrench[:] = src.wrench
    return dst


class _CommandReader:
    """The command side of the link's codec interface (``buffer``, ``check``, ``refl_seq``,
    ``decode_from_buffer``, ``rejected``) on Sunrise's :class:`CommandCodec`."""

    def __init__(self) -> None:
        self.codec = CommandCodec()
        self.buffer = self.codec.recv_buffer
        self.rejected = self.codec.rejected
        self.refl_seq = -1

    def check(self, nbytes: int) -> bool:
        try:
            c = self.codec.decode_from_buffer(nbytes)
        except (ValueError, OverflowError, UnicodeError):  # defensive: the codec counts what it knows
            self.rejected.add("bad_length")
            return False
        if c is None:
            return False
        self.refl_seq = c.reflected_sequence_counter
        return True

    def decode_from_buffer(self, nbytes: int, out: CommandMessage) -> None:
        copy_command(self.codec.latest, out)  # check() has just decoded it


class SunriseUdpLink(KrcUdpLink):
    """The emulated Sunrise cabinet on a UDP socket. ``run()`` blocks; ``stop()`` (any thread/signal) ends it."""

    def __init__(
        self,
        cabinet: SunriseCabinet,
        config: KrcLinkConfig | None = None,
        on_period: Callable[[SunriseCabinet], None] | None = None,
    ) -> None:
        cfg = config or KrcLinkConfig(remote=("127.0.0.1", DEFAULT_PORT))
        if cfg.restart_at_s:
            raise ValueError("cabinet restarts are not emulated for Sunrise FRI (restart_at_s must be empty)")
        super().__init__(cabinet, cfg, on_period)  # type: ignore[arg-type]  # the cabinet has the emulator's API
        self.cabinet = cabinet
        self.monitoring_codec = MonitoringCodec()
        self.cmd_codec = _CommandReader()  # type: ignore[assignment]
        self._rx, self._answer = CommandMessage(), CommandMessage()  # type: ignore[assignment]
        self.counters["idle_not_sent"] = 0

    def _send_msr(self, deadline_ns: int) -> int:
        """Encode and send the monitoring message of this period (none in IDLE); returns the send time [ns]."""
        cab = self.cabinet
        self.seq = (self.seq + 1) % SEQUENCE_MODULO
        wire = self.monitoring_codec.encode(cab.monitoring_message(self.seq))
        now = time.monotonic_ns()
        self.send_jitter_ns[self.counters["msr_sent"] % RING] = now - deadline_ns
        if cab.state == SessionState.IDLE:
            self.counters["idle_not_sent"] += 1
            return now
        self.counters["msr_sent"] += 1
        if self.msr_channel.faults.active:
            self.msr_channel.offer(wire, now, cab.time)
            self._flush_msr(now)
        else:
            self._sendto(wire)
        return now

    def report(self) -> dict:
        out = super().report()
        out["sunrise"] = self.cabinet.report()
        out["rejected_cmd"] = self.cmd_codec.rejected.as_dict()
        return out
