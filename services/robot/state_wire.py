"""The robot service's :class:`~anycontact.common.messages.RobotState` payload written straight from
the FRI measurement by one compiled call (:class:`StateWriter`): the same bytes as
``messages.encode(robot_state_message(...))`` of :mod:`anycontact.services.robot.messages`.

Why: building the message Struct (thirteen ``tolist`` conversions, three Structs) and encoding it
cost 7 + 2 µs back to back but 54 + 11 µs p50 (123 + 31 µs p99) after a 4.5 ms idle gap on the
project's 2-core host, i.e. as the robot runs it once per 5 ms period: most of the robot's
``publish`` span, on the critical path of every cycle. The kernel reads the measurement's one float
buffer (:attr:`Measurement.floats`, every float field a view of it) at the fields' offsets.

The values follow ``robot_state_message``: ``q_cmd`` = cmdJntPos + cmdJntPosFriOffset (also left in
``mirror``, as :meth:`Measurement.mirrored_jnt_pos` does), ``period`` the measurement's desired
sample time or the configured period when that is 0, the robot's name a constant of the template.
Field order is checked against the Structs when this module is imported;
``tests/test_robot_state_wire.py`` compares the bytes with msgspec's.
"""

from __future__ import annotations

import msgspec
import numba as nb
import numpy as np

from anycontact.common import messages as m
from anycontact.common.kernels import JIT
from anycontact.common.msgpack_kernels import (
    INT64_END,
    STAMPS_FIELDS,
    bool_,
    check_layout,
    f64,
    int_,
    key,
    map_header,
    seg,
    template,
    vec,
)
from anycontact.hal.interface import Measurement

_STAMPS = STAMPS_FIELDS
_FRI_STATS = ("answer_rate", "latency", "jitter", "miss_rate", "miss_counter")
_STATE = ("v", "robot", "seq", "fri_seq", "epoch", "stamps", "krc_time", "period", "q", "qd", "qd_cutoff_hz", "tau_J",
          "tau_ext_krc", "ft_ext_krc", "gravity", "mass_matrix", "q_cmd", "cart_pos", "fri_state", "fri_quality",
          "fri_stats", "control", "strategy", "power", "error", "warning", "in_torque_mode")
check_layout(((m.Stamps, _STAMPS), (m.FriStats, _FRI_STATS), (m.RobotState, _STATE)), __name__)

#: the measurement's float fields the state carries, in the order of :data:`_OFFSETS` rows
_FLOAT_FIELDS = ("msr_jnt_pos", "msr_jnt_trq", "est_ext_jnt_trq", "est_ext_tcp_ft", "gravity", "mass_matrix",
                 "cmd_jnt_pos", "cmd_jnt_pos_fri_offset", "msr_cart_pos")
(O_Q, O_TAU, O_TAU_EXT, O_FT, O_GRAVITY, O_MASS, O_CMD, O_CMD_OFFSET, O_CART) = range(len(_FLOAT_FIELDS))

#: ``ints`` layout: version, seq, fri_seq, epoch, 8 stamps, then the state's integer fields
(I_V, I_SEQ, I_FRI_SEQ, I_EPOCH) = range(4)
I_STAMPS = 4
(I_FRI_STATE, I_FRI_QUALITY, I_MISS_COUNTER, I_CONTROL, I_STRATEGY, I_POWER, I_ERROR, I_WARNING,
 I_TORQUE_MODE) = range(12, 21)
N_INTS = 21
#: ``flo`` layout
(F_KRC_TIME, F_PERIOD, F_CUTOFF, F_ANSWER_RATE, F_LATENCY, F_JITTER, F_MISS_RATE) = range(7)


def _template(robot: str) -> tuple[np.ndarray, np.ndarray]:
    """The constant bytes between the values, segment k before value k (the name is constant)."""
    name = msgspec.msgpack.encode(robot)
    segs = [map_header(len(_STATE)) + key("v"), key("robot") + name + key("seq"), key("fri_seq"), key("epoch"),
            key("stamps") + map_header(len(_STAMPS)) + key(_STAMPS[0])]
    segs += [key(s) for s in _STAMPS[1:]]
    segs += [key(s) for s in _STATE[6:20]]
    segs += [key("fri_stats") + map_header(len(_FRI_STATS)) + key(_FRI_STATS[0])]
    segs += [key(s) for s in _FRI_STATS[1:]]
    segs += [key(s) for s in _STATE[21:]]
    return template(segs)


@nb.njit(**JIT)
def write_state(buf: np.ndarray, tmpl: np.ndarray, starts: np.ndarray, fs: np.ndarray, fb: np.ndarray,
                ints: np.ndarray, flo: np.ndarray, floats: np.ndarray, off: np.ndarray, n: int, qd: np.ndarray,
                mirror: np.ndarray) -> int:
    """The msgpack bytes of the state into ``buf`` (uint8); returns their length. ``floats`` the
    measurement's float buffer, ``off`` each field's start in it (:data:`_FLOAT_FIELDS` order),
    ``n`` joints; ``ints`` / ``flo`` the scalars (I_* / F_*); ``q_cmd`` is also written to ``mirror``."""
    for i in range(n):
        mirror[i] = floats[off[O_CMD] + i] + floats[off[O_CMD_OFFSET] + i]
    k = 0
    pos = 0
    for i in range(I_STAMPS + 8):  # v, seq, fri_seq, epoch, the stamps
        pos = int_(buf, seg(buf, pos, tmpl, starts, k), ints[i], fs, fb)
        k += 1
    for i in range(2):  # krc_time, period
        pos = f64(buf, seg(buf, pos, tmpl, starts, k), flo[F_KRC_TIME + i], fs, fb)
        k += 1
    pos = vec(buf, seg(buf, pos, tmpl, starts, k), floats[off[O_Q]:], n, False, fs, fb)
    k += 1
    pos = vec(buf, seg(buf, pos, tmpl, starts, k), qd, n, False, fs, fb)
    k += 1
    pos = f64(buf, seg(buf, pos, tmpl, starts, k), flo[F_CUTOFF], fs, fb)
    k += 1
    for o, length in ((O_TAU, n), (O_TAU_EXT, n), (O_FT, 6), (O_GRAVITY, n), (O_MASS, n * n)):
        pos = vec(buf, seg(buf, pos, tmpl, starts, k), floats[off[o]:], length, False, fs, fb)
        k += 1
    pos = vec(buf, seg(buf, pos, tmpl, starts, k), mirror, n, False, fs, fb)
    k += 1
    pos = vec(buf, seg(buf, pos, tmpl, starts, k), floats[off[O_CART]:], 12, False, fs, fb)
    k += 1
    pos = int_(buf, seg(buf, pos, tmpl, starts, k), ints[I_FRI_STATE], fs, fb)
    k += 1
    pos = int_(buf, seg(buf, pos, tmpl, starts, k), ints[I_FRI_QUALITY], fs, fb)
    k += 1
    for i in range(4):  # answer_rate, latency, jitter, miss_rate
        pos = f64(buf, seg(buf, pos, tmpl, starts, k), flo[F_ANSWER_RATE + i], fs, fb)
        k += 1
    pos = int_(buf, seg(buf, pos, tmpl, starts, k), ints[I_MISS_COUNTER], fs, fb)
    k += 1
    for i in range(I_CONTROL, I_TORQUE_MODE):  # control, strategy, power, error, warning
        pos = int_(buf, seg(buf, pos, tmpl, starts, k), ints[i], fs, fb)
        k += 1
    return bool_(buf, seg(buf, pos, tmpl, starts, k), ints[I_TORQUE_MODE] != 0)


class StateWriter:
    """Encodes one cycle's :class:`RobotState` from the measurement (see the module docstring)."""

    def __init__(self, robot: str, n: int) -> None:
        self.n = n
        self._tmpl, self._starts = _template(robot)
        self._buf = np.zeros(4096, dtype=np.uint8)
        self._fs = np.zeros(1)
        self._fb = self._fs.view(np.uint8)
        self._ints = np.zeros(N_INTS, dtype=np.int64)
        self._flo = np.zeros(7)
        self._floats: np.ndarray | None = None  # the measurement buffer the offsets belong to
        self._off = np.zeros(len(_FLOAT_FIELDS), dtype=np.int64)

    def _offsets(self, meas: Measurement) -> bool:
        """Each float field's start in ``meas.floats``, found once per buffer (the fields are views
        of it that are filled in place, never rebound: :class:`Measurement`); False if one is not a
        contiguous view of it (never for the HAL's measurements; the caller encodes the Struct)."""
        floats = meas.floats
        if floats is self._floats:
            return True
        base = floats.ctypes.data
        for i, name in enumerate(_FLOAT_FIELDS):
            a = getattr(meas, name)
            start = (a.ctypes.data - base) // 8
            if not (np.shares_memory(a, floats) and a.flags.c_contiguous and 0 <= start <= floats.size - a.size):
                return False
            self._off[i] = start
        self._floats = floats
        return True

    def encode(self, meas: Measurement, seq: int, epoch: int, meas_recv: int, state_pub: int, qd: np.ndarray,
               qd_cutoff_hz: float, period_s: float, commanding: bool, strategy: int,
               mirror: np.ndarray) -> bytes | None:
        """The payload of ``robot_state_message(meas, robot, seq, qd, qd_cutoff_hz, period_s, commanding,
        strategy, mirror)`` with ``epoch`` and the stamps ``meas_recv`` / ``state_pub`` [ns] set (the
        others 0); ``mirror`` gets q_cmd. None when an integer does not fit int64 or the measurement's
        arrays are not views of its buffer: the caller encodes the message Struct instead."""
        s = meas.stats
        ints = (m.SCHEMA_VERSION, seq, meas.send_seq, epoch, meas_recv, state_pub, 0, 0, 0, 0, 0, 0, int(meas.state),
                int(meas.quality), s.miss_counter, int(meas.control), strategy, meas.power, meas.error, meas.warning,
                commanding)
        if not (max(ints) < INT64_END and min(ints) >= -INT64_END) or not self._offsets(meas):
            return None
        self._ints[:] = ints
        self._flo[:] = (meas.timestamp, meas.desired_msr_sample_time or period_s, qd_cutoff_hz, s.answer_rate,
                        s.latency, s.jitter, s.miss_rate)
        end = write_state(self._buf, self._tmpl, self._starts, self._fs, self._fb, self._ints, self._flo,
                          meas.floats, self._off, self.n, qd, mirror)
        return self._buf[:end].tobytes()


def warm_up(n: int = 7) -> None:
    """Compile (or load from numba's cache) the writer's kernel with the types the robot passes."""
    StateWriter("warm-up", n).encode(Measurement(), 1, 2, 3, 4, np.zeros(n), 40.0, 0.005, True, 30, np.zeros(n))
