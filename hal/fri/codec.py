"""FRI 1.x datagram codec: the 916-byte measurement (MSR) and the 376-byte command (CMD).

Byte-compatible with KUKA's ``friComm.h`` rev. 1.17 (README, "FRI 1.x facts"): little-endian,
naturally aligned C structs, every float IEEE-754 single precision. In memory the values live in
the preallocated float64 arrays of :class:`anycontact.hal.interface.Measurement` /
:class:`~anycontact.hal.interface.Command`.

Each codec owns one preallocated ``bytearray`` of exactly one datagram plus numpy views on it, so a
cycle costs a handful of ``struct.unpack_from``/``pack_into`` calls and in-place array copies:

* ``decode(data, out)`` / ``decode_from_buffer(nbytes, out)`` -> ``bool`` — never raises on bad input;
  a datagram of the wrong size, datagram id or ``head.packetSize`` is rejected and counted in
  ``codec.rejected`` (one reason per datagram, checked in that order).
* ``encode(src, ...)`` -> ``memoryview`` on the codec's buffer (valid until the next ``encode``).

Both directions exist for both datagrams: the remote decodes MSR and encodes CMD, the emulator
(the KRC side) encodes MSR and decodes CMD.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields
from typing import Generic, TypeVar

import numpy as np

from anycontact.hal.interface import (
    CMD_FLOAT_FIELDS,
    FRI_CART_FRM_DIM,
    FRI_CART_VEC,
    FRI_USER_SIZE,
    MSR_FLOAT_FIELDS,
    N_JOINTS,
    CmdFlags,
    Command,
    FriQuality,
    FriState,
    KrlData,
    Measurement,
    RobotControl,
)

MSR_SIZE = 916
CMD_SIZE = 376
MSR_DATAGRAM_ID = 0x2006
CMD_DATAGRAM_ID = 0x1005
SEQ_MODULO = 1 << 16  # sequence counters are uint16
#: receive buffer size: more than any valid FRI datagram, so oversized ones are seen as such
RECV_CAPACITY = 2048

_HEAD = struct.Struct("<4H")  # sendSeqCount, reflSeqCount, packetSize, datagramId
_KRL_BOOL = struct.Struct("<HH")  # boolData, fill
# intf: timestamp, state, quality, desiredMsrSampleTime, desiredCmdSampleTime, safetyLimits,
#       stat.answerRate, stat.latency, stat.jitter, stat.missRate, stat.missCounter
_INTF = struct.Struct("<f2H3f4fI")
_ROBOT = struct.Struct("<4H")  # power, control, error, warning
_CMD_FLAGS = struct.Struct("<I")

_KRL_REAL_OFFSET = _HEAD.size  # 8
_KRL_INT_OFFSET = _KRL_REAL_OFFSET + 4 * FRI_USER_SIZE  # 72
_KRL_BOOL_OFFSET = _KRL_INT_OFFSET + 4 * FRI_USER_SIZE  # 136
_KRL_END = _KRL_BOOL_OFFSET + _KRL_BOOL.size  # 140
_INTF_OFFSET = _KRL_END  # 140
_ROBOT_OFFSET = _INTF_OFFSET + _INTF.size  # 180
_MSR_FLOATS_OFFSET = _ROBOT_OFFSET + _ROBOT.size  # 188: from here on everything is f32

_FRM, _VEC, _J = FRI_CART_FRM_DIM, FRI_CART_VEC, N_JOINTS

_CMD_FLOATS_OFFSET = _KRL_END + _CMD_FLAGS.size  # 144


def _offsets(start: int, table: tuple[tuple[str, int], ...]) -> dict[str, int]:
    out, off = {}, start
    for name, n in table:
        out[name] = off
        off += 4 * n
    out["_end"] = off
    return out


MSR_FLOAT_OFFSETS = _offsets(_MSR_FLOATS_OFFSET, MSR_FLOAT_FIELDS)
CMD_FLOAT_OFFSETS = _offsets(_CMD_FLOATS_OFFSET, CMD_FLOAT_FIELDS)
assert MSR_FLOAT_OFFSETS["_end"] == MSR_SIZE, MSR_FLOAT_OFFSETS
assert CMD_FLOAT_OFFSETS["_end"] == CMD_SIZE, CMD_FLOAT_OFFSETS

# value -> enum member without constructing enums (unknown values map to the safe member)
_STATE = {int(s): s for s in FriState}
_QUALITY = {int(q): q for q in FriQuality}
_CONTROL = {int(c): c for c in RobotControl}


def next_seq(seq: int) -> int:
    """The sequence number after ``seq`` (uint16, wraps 65535 -> 0)."""
    return (seq + 1) & 0xFFFF


def seq_diff(newer: int, older: int) -> int:
    """Signed distance ``newer - older`` on the uint16 circle, in [-32768, 32767]."""
    return ((newer - older + 0x8000) & 0xFFFF) - 0x8000


@dataclass
class RejectCounters:
    """Datagrams dropped by a decoder, by the first reason found (checked in this order)."""

    wrong_size: int = 0  # datagram length != struct size
    wrong_datagram_id: int = 0  # head.datagramId != expected id
    wrong_packet_size: int = 0  # head.packetSize != struct size

    @property
    def total(self) -> int:
        return self.wrong_size + self.wrong_datagram_id + self.wrong_packet_size

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_Msg = TypeVar("_Msg", Measurement, Command)


class _Codec(Generic[_Msg]):
    """Shared machinery: the receive/encode ``buffer`` (the datagram is its first ``size`` bytes),
    views on its KRL block and float block, head handling, validation, the decode entry points."""

    size: int
    datagram_id: int
    #: the datagram's float fields (name, count) in wire order and their byte offsets
    float_fields: tuple[tuple[str, int], ...]
    float_offsets: dict[str, int]

    def __init__(self) -> None:
        # larger than one datagram so that recv_into reports an oversized datagram's true length
        # (a UDP datagram longer than the buffer would be truncated silently to a valid size)
        self.buffer = bytearray(RECV_CAPACITY)
        self._mv = memoryview(self.buffer)[: self.size]
        self.rejected = RejectCounters()
        #: values that were not a known enum member (mapped to the safe member, not rejected)
        self.unknown_enum = 0
        #: head fields of the last datagram decoded (or encoded)
        self.send_seq = 0
        self.refl_seq = 0
        self._krl_real = np.frombuffer(self.buffer, dtype="<f4", count=FRI_USER_SIZE, offset=_KRL_REAL_OFFSET)
        self._krl_int = np.frombuffer(self.buffer, dtype="<i4", count=FRI_USER_SIZE, offset=_KRL_INT_OFFSET)
        self._floats = self._float_block(self.float_fields, self.float_offsets)

    def _float_block(self, table: tuple[tuple[str, int], ...], offsets: dict[str, int]) -> np.ndarray:
        """The datagram's float32 block (every float field, wire order) as one view on ``buffer``:
        it matches the interface object's ``floats`` buffer element for element."""
        first = table[0][0]
        return np.frombuffer(self.buffer, dtype="<f4", count=sum(n for _, n in table), offset=offsets[first])

    def decode(self, data: bytes | bytearray | memoryview, out: _Msg) -> bool:
        """Decode ``data`` into ``out`` (in place). False (and counted) if the datagram is invalid."""
        return self.decode_from_buffer(self._load(data), out)

    def decode_from_buffer(self, nbytes: int, out: _Msg) -> bool:
        """Decode the datagram that ``sock.recv_into(codec.buffer)`` just put into ``buffer``."""
        if not self.check(nbytes):
            return False
        out.send_seq, out.refl_seq = self.send_seq, self.refl_seq
        with np.errstate(invalid="ignore"):  # NaNs from the wire: never warn, never raise
            self._read_krl(out.krl)
            self._decode(out)
        return True

    def _decode(self, out: _Msg) -> None:
        """The message's own fields from ``buffer`` (after the head and the KRL block, which
        :meth:`decode_from_buffer` has read: :meth:`check` passed)."""
        raise NotImplementedError

    def check(self, nbytes: int) -> bool:
        """Validate the datagram of ``nbytes`` now in ``buffer``; count and return False if bad."""
        if nbytes != self.size:
            self.rejected.wrong_size += 1
            return False
        send_seq, refl_seq, packet_size, datagram_id = _HEAD.unpack_from(self.buffer, 0)
        if datagram_id != self.datagram_id:
            self.rejected.wrong_datagram_id += 1
            return False
        if packet_size != self.size:
            self.rejected.wrong_packet_size += 1
            return False
        self.send_seq, self.refl_seq = send_seq, refl_seq
        return True

    def _load(self, data: bytes | bytearray | memoryview) -> int:
        n = len(data)
        if n == self.size:
            self._mv[:] = data
        return n

    def encode(self, src: _Msg, send_seq: int | None = None, refl_seq: int | None = None) -> memoryview:
        """Encode ``src`` (head counters from ``src`` unless given) into ``buffer``; returns a view on it."""
        self._write_head(src.send_seq if send_seq is None else send_seq, src.refl_seq if refl_seq is None else refl_seq)
        self._write_krl(src.krl)
        self._encode(src)
        self._floats[:] = src.floats
        return self._mv

    def _encode(self, src: _Msg) -> None:
        """The message's own fields into ``buffer`` (between the KRL block and the float block, which
        :meth:`encode` writes)."""
        raise NotImplementedError

    def _write_head(self, send_seq: int, refl_seq: int) -> None:
        self.send_seq, self.refl_seq = send_seq & 0xFFFF, refl_seq & 0xFFFF
        _HEAD.pack_into(self.buffer, 0, self.send_seq, self.refl_seq, self.size, self.datagram_id)

    def _read_krl(self, krl: KrlData) -> None:
        krl.real[:] = self._krl_real
        krl.int[:] = self._krl_int
        krl.bool_bits = _KRL_BOOL.unpack_from(self.buffer, _KRL_BOOL_OFFSET)[0]

    def _write_krl(self, krl: KrlData) -> None:
        self._krl_real[:] = krl.real
        self._krl_int[:] = krl.int
        _KRL_BOOL.pack_into(self.buffer, _KRL_BOOL_OFFSET, krl.bool_bits & 0xFFFF, 0)


class MsrCodec(_Codec[Measurement]):
    """Measurement datagram (KRC -> remote), 916 bytes, datagram id 0x2006."""

    size = MSR_SIZE
    datagram_id = MSR_DATAGRAM_ID
    float_fields = MSR_FLOAT_FIELDS
    float_offsets = MSR_FLOAT_OFFSETS

    def _decode(self, out: Measurement) -> None:
        buf = self.buffer
        (ts, state, quality, t_msr, t_cmd, safety, ans, lat, jit, miss, miss_n) = _INTF.unpack_from(buf, _INTF_OFFSET)
        out.timestamp, out.desired_msr_sample_time, out.desired_cmd_sample_time = ts, t_msr, t_cmd
        out.safety_limits = safety
        st = out.stats
        st.answer_rate, st.latency, st.jitter, st.miss_rate, st.miss_counter = ans, lat, jit, miss, miss_n
        power, control, out.error, out.warning = _ROBOT.unpack_from(buf, _ROBOT_OFFSET)
        out.power = power
        s, q, c = _STATE.get(state), _QUALITY.get(quality), _CONTROL.get(control)
        if s is None or q is None or c is None:
            self.unknown_enum += 1
        out.state = FriState.OFF if s is None else s
        out.quality = FriQuality.UNACCEPTABLE if q is None else q
        out.control = RobotControl.OTHER if c is None else c
        np.copyto(out.floats, self._floats)  # every float field in one conversion (float32 -> float64)

    def _encode(self, src: Measurement) -> None:
        buf = self.buffer
        st = src.stats
        _INTF.pack_into(
            buf, _INTF_OFFSET, src.timestamp, int(src.state) & 0xFFFF, int(src.quality) & 0xFFFF,
            src.desired_msr_sample_time, src.desired_cmd_sample_time, src.safety_limits,
            st.answer_rate, st.latency, st.jitter, st.miss_rate, int(st.miss_counter) & 0xFFFFFFFF,
        )  # fmt: skip
        _ROBOT.pack_into(buf, _ROBOT_OFFSET, src.power & 0xFFFF, int(src.control) & 0xFFFF,
                         src.error & 0xFFFF, src.warning & 0xFFFF)  # fmt: skip


class CmdCodec(_Codec[Command]):
    """Command datagram (remote -> KRC), 376 bytes, datagram id 0x1005."""

    size = CMD_SIZE
    datagram_id = CMD_DATAGRAM_ID
    float_fields = CMD_FLOAT_FIELDS
    float_offsets = CMD_FLOAT_OFFSETS

    def _decode(self, out: Command) -> None:
        out.flags = CmdFlags(_CMD_FLAGS.unpack_from(self.buffer, _KRL_END)[0])
        np.copyto(out.floats, self._floats)

    def _encode(self, src: Command) -> None:
        _CMD_FLAGS.pack_into(self.buffer, _KRL_END, int(src.flags) & 0xFFFFFFFF)
