"""The FRI-like robot interface that every backend implements (``sim`` in-process, ``fri`` UDP).

The types mirror KUKA FRI 1.x (friComm.h rev. 1.17; the facts used are in the README's "FRI 1.x facts") field for
field, as numpy arrays in FRI joint order (A1, A2, E1, A3, A4, A5, A6) and FRI units (rad, Nm, m,
s). Arrays are preallocated once per object and overwritten in place every cycle: a backend fills
one :class:`Measurement` per period, the caller fills one :class:`Command`.

Timestamps taken on this host are ``time.monotonic_ns()`` values [ns]; ``timestamp`` is the KRC's
own clock [s] as it sends it.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import numpy as np

#: FRI 1.x's LBR_MNJ: every joint array of the protocol has 7 entries (the LWR's joints)
N_JOINTS = 7
FRI_USER_SIZE = 16
FRI_CART_FRM_DIM = 12
FRI_CART_VEC = 6


class FriState(IntEnum):
    """FRI interface state (``intf.state``)."""

    OFF = 0
    MON = 1
    CMD = 2


class FriQuality(IntEnum):
    """FRI communication quality (``intf.quality``); commanding is allowed from BAD upwards."""

    UNACCEPTABLE = 0
    BAD = 1
    OK = 2
    PERFECT = 3


class RobotControl(IntEnum):
    """Active controller on the KRC (``robot.control``)."""

    OTHER = 0
    POSITION = 1
    CART_IMP = 2
    JNT_IMP = 3


class Strategy(IntEnum):
    """KRL ``$stiffness.strategy`` values."""

    JOINT_POSITION = 10
    CARTESIAN_IMPEDANCE = 20
    JOINT_IMPEDANCE = 30


class CmdFlags(IntFlag):
    """Which command fields the KRC reads (``cmd.cmdFlags``)."""

    NONE = 0
    JNTPOS = 0x0001
    JNTVEL = 0x0002  # declared by KUKA, unsupported
    JNTTRQ = 0x0004
    JNTSTIFF = 0x0010
    JNTDAMP = 0x0020
    CARTPOS = 0x0100
    CARTVEL = 0x0200  # declared by KUKA, unsupported
    TCPFT = 0x0400
    CARTSTIFF = 0x1000
    CARTDAMP = 0x2000


#: The torque profile of the paper: strategy 30 with zero stiffness, positions mirrored.
TORQUE_MODE_FLAGS = CmdFlags.JNTPOS | CmdFlags.JNTTRQ | CmdFlags.JNTSTIFF | CmdFlags.JNTDAMP
#: Cartesian impedance (strategy 20): frame, wrench, stiffness and damping. A remote may add JNTPOS
#: (the null-space joint position, KUKA's ``newJntNullspace``); the flags are latched at friStart.
CARTESIAN_IMPEDANCE_FLAGS = CmdFlags.CARTPOS | CmdFlags.TCPFT | CmdFlags.CARTSTIFF | CmdFlags.CARTDAMP
STRATEGY_FLAGS = {
    Strategy.JOINT_POSITION: CmdFlags.JNTPOS,
    Strategy.CARTESIAN_IMPEDANCE: CARTESIAN_IMPEDANCE_FLAGS,
    Strategy.JOINT_IMPEDANCE: TORQUE_MODE_FLAGS,
}
STRATEGY_CONTROL = {
    Strategy.JOINT_POSITION: RobotControl.POSITION,
    Strategy.CARTESIAN_IMPEDANCE: RobotControl.CART_IMP,
    Strategy.JOINT_IMPEDANCE: RobotControl.JNT_IMP,
}
#: the identity frame (3x4 row-major [R | p]): cmdCartPosFriOffset when FRI commands no Cartesian offset
IDENTITY_FRAME = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0])
IDENTITY_FRAME.setflags(write=False)


def _z(*shape: int, dtype: type = np.float64) -> np.ndarray:
    return np.zeros(shape, dtype=dtype)


@dataclass
class KrlData:
    """The KRL user channel: 16 reals, 16 ints and 16 bools (bit i = KRL index i+1)."""

    real: np.ndarray = field(default_factory=lambda: _z(FRI_USER_SIZE))
    int: np.ndarray = field(default_factory=lambda: _z(FRI_USER_SIZE, dtype=np.int32))
    bool_bits: int = 0

    def copy_from(self, other: KrlData) -> None:
        self.real[:] = other.real
        self.int[:] = other.int
        self.bool_bits = other.bool_bits


@dataclass
class FriStatistics:
    """The KRC's link statistics: rates are averages over the last 100 packets."""

    answer_rate: float = 0.0  # fraction of measurements answered in time, 0..1
    latency: float = 0.0  # [s] mean answer latency
    jitter: float = 0.0  # [s] latency variation
    miss_rate: float = 0.0  # fraction of measurements not answered in time, 0..1
    miss_counter: int = 0  # absolute count since friOpen

    def copy_from(self, other: FriStatistics) -> None:
        self.answer_rate, self.latency, self.jitter = other.answer_rate, other.latency, other.jitter
        self.miss_rate, self.miss_counter = other.miss_rate, other.miss_counter


#: MSR float arrays after robot.warning, in wire order: (Measurement attribute, number of floats)
MSR_FLOAT_FIELDS: tuple[tuple[str, int], ...] = (
    ("temperature", N_JOINTS),
    ("msr_jnt_pos", N_JOINTS),
    ("msr_cart_pos", FRI_CART_FRM_DIM),
    ("cmd_jnt_pos", N_JOINTS),
    ("cmd_jnt_pos_fri_offset", N_JOINTS),
    ("cmd_cart_pos", FRI_CART_FRM_DIM),
    ("cmd_cart_pos_fri_offset", FRI_CART_FRM_DIM),
    ("msr_jnt_trq", N_JOINTS),
    ("est_ext_jnt_trq", N_JOINTS),
    ("est_ext_tcp_ft", FRI_CART_VEC),
    ("jacobian", 6 * N_JOINTS),
    ("mass_matrix", N_JOINTS * N_JOINTS),
    ("gravity", N_JOINTS),
)
#: CMD float arrays after cmd.cmdFlags, in wire order: (Command attribute, number of floats)
CMD_FLOAT_FIELDS: tuple[tuple[str, int], ...] = (
    ("jnt_pos", N_JOINTS),
    ("cart_pos", FRI_CART_FRM_DIM),
    ("add_jnt_trq", N_JOINTS),
    ("add_tcp_ft", FRI_CART_VEC),
    ("jnt_stiffness", N_JOINTS),
    ("jnt_damping", N_JOINTS),
    ("cart_stiffness", FRI_CART_VEC),
    ("cart_damping", FRI_CART_VEC),
)
_MSR_SCALARS = ("send_seq", "refl_seq", "timestamp", "state", "quality", "desired_msr_sample_time",
                "desired_cmd_sample_time", "safety_limits", "power", "control", "error", "warning", "recv_ns")


def float_offsets(table: tuple[tuple[str, int], ...]) -> dict[str, int]:
    """Where each float array of ``table`` (:data:`MSR_FLOAT_FIELDS`, :data:`CMD_FLOAT_FIELDS`) starts in
    its message's ``floats`` block: for compiled code that reads or writes the block directly."""
    offsets, off = {}, 0
    for name, n in table:
        offsets[name] = off
        off += n
    return offsets


def _pack(obj: object, table: tuple[tuple[str, int], ...]) -> np.ndarray:
    """One float64 buffer for the float arrays of ``table`` (wire order); each attribute becomes a
    view on it of its own shape, keeping the values it had."""
    buf = np.zeros(sum(n for _, n in table))
    off = 0
    for name, n in table:
        arr = getattr(obj, name)
        view = buf[off:off + n].reshape(arr.shape)
        view[...] = arr
        setattr(obj, name, view)
        off += n
    return buf


@dataclass
class Measurement:
    """One FRI measurement datagram (MSR, KRC -> remote), decoded.

    Frames (``msr_cart_pos`` etc.) are 3x4 row-major [R | p] (m), flattened to 12 as on the wire.
    ``jacobian`` rows are X Y Z RZ RY RX (FRI's order), columns joints.

    The float arrays are views on one contiguous float64 buffer, :attr:`floats`, in the datagram's
    wire order (:data:`MSR_FLOAT_FIELDS`): the codec converts the whole float block in one copy,
    :meth:`copy_from` copies it in one. Fill the arrays in place (``meas.msr_jnt_pos[:] = q``);
    never rebind them.
    """

    send_seq: int = 0
    refl_seq: int = 0
    krl: KrlData = field(default_factory=KrlData)
    timestamp: float = 0.0  # [s] KRC clock
    state: FriState = FriState.OFF
    quality: FriQuality = FriQuality.UNACCEPTABLE
    desired_msr_sample_time: float = 0.0  # [s]
    desired_cmd_sample_time: float = 0.0  # [s]
    safety_limits: float = 0.0
    stats: FriStatistics = field(default_factory=FriStatistics)
    power: int = 0  # bit per drive
    control: RobotControl = RobotControl.OTHER
    error: int = 0
    warning: int = 0
    temperature: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [degC]
    msr_jnt_pos: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [rad]
    msr_cart_pos: np.ndarray = field(default_factory=lambda: _z(FRI_CART_FRM_DIM))
    cmd_jnt_pos: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [rad]
    cmd_jnt_pos_fri_offset: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [rad]
    cmd_cart_pos: np.ndarray = field(default_factory=lambda: _z(FRI_CART_FRM_DIM))
    cmd_cart_pos_fri_offset: np.ndarray = field(default_factory=lambda: _z(FRI_CART_FRM_DIM))
    msr_jnt_trq: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [Nm] joint torque sensors
    est_ext_jnt_trq: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [Nm]
    est_ext_tcp_ft: np.ndarray = field(default_factory=lambda: _z(FRI_CART_VEC))  # Fx Fy Fz Tz Ty Tx
    jacobian: np.ndarray = field(default_factory=lambda: _z(6, N_JOINTS))
    mass_matrix: np.ndarray = field(default_factory=lambda: _z(N_JOINTS, N_JOINTS))
    gravity: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [Nm]
    recv_ns: int = 0  # local monotonic_ns when this measurement was received / produced
    floats: np.ndarray = field(default_factory=lambda: _z(0), repr=False)  # every float array's storage

    def __post_init__(self) -> None:
        self.floats = _pack(self, MSR_FLOAT_FIELDS)

    @property
    def drives_on(self) -> bool:
        return self.power != 0

    def mirrored_jnt_pos(self, out: np.ndarray) -> np.ndarray:
        """The joint position a remote must send outside command mode: cmdJntPos + FRI offset."""
        np.add(self.cmd_jnt_pos, self.cmd_jnt_pos_fri_offset, out=out)
        return out

    def mirrored_cart_pos(self, out: np.ndarray) -> np.ndarray:
        """The Cartesian frame a remote must send outside command mode (strategy 20): cmdCartPos with
        the FRI offset applied, R = R_off R_cmd, p = p_cmd + p_off (base frame, 3x4 row-major)."""
        c, o = self.cmd_cart_pos.reshape(3, 4), self.cmd_cart_pos_fri_offset.reshape(3, 4)
        f = out.reshape(3, 4)
        np.matmul(o[:, :3], c[:, :3], out=f[:, :3])
        np.add(c[:, 3], o[:, 3], out=f[:, 3])
        return out

    def copy_from(self, other: Measurement) -> None:
        """Overwrite every field with ``other``'s (no allocation)."""
        np.copyto(self.floats, other.floats)
        self.krl.copy_from(other.krl)
        self.stats.copy_from(other.stats)
        for name in _MSR_SCALARS:
            setattr(self, name, getattr(other, name))


@dataclass
class Command:
    """One FRI command datagram (CMD, remote -> KRC). ``flags`` say which fields the KRC reads.

    The float arrays are views on one float64 buffer, :attr:`floats`, in wire order
    (:data:`CMD_FLOAT_FIELDS`), as in :class:`Measurement`: fill them in place, never rebind them.
    """

    send_seq: int = 0
    refl_seq: int = 0
    krl: KrlData = field(default_factory=KrlData)
    flags: CmdFlags = CmdFlags.NONE
    jnt_pos: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [rad]
    cart_pos: np.ndarray = field(default_factory=lambda: _z(FRI_CART_FRM_DIM))
    add_jnt_trq: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [Nm] added torque τ_FRI
    add_tcp_ft: np.ndarray = field(default_factory=lambda: _z(FRI_CART_VEC))
    jnt_stiffness: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # [Nm/rad]
    jnt_damping: np.ndarray = field(default_factory=lambda: _z(N_JOINTS))  # normalized, 0.7 usual
    cart_stiffness: np.ndarray = field(default_factory=lambda: _z(FRI_CART_VEC))
    cart_damping: np.ndarray = field(default_factory=lambda: _z(FRI_CART_VEC))
    floats: np.ndarray = field(default_factory=lambda: _z(0), repr=False)  # every float array's storage

    def __post_init__(self) -> None:
        self.floats = _pack(self, CMD_FLOAT_FIELDS)

    def copy_from(self, other: Command) -> None:
        np.copyto(self.floats, other.floats)
        self.krl.copy_from(other.krl)
        self.send_seq, self.refl_seq, self.flags = other.send_seq, other.refl_seq, other.flags


class BackendError(RuntimeError):
    """A backend fault the stack must treat as such (disconnected, KRC restarted, ...)."""


class RobotBackend(abc.ABC):
    """What the robot service needs from any robot: FRI semantics, whatever is behind it.

    The cycle is driven by the robot: ``receive`` blocks until the next measurement; the caller
    answers it with exactly one ``send`` before the next measurement is due. Mode requests are
    asynchronous (they travel through the KRL channel); watch ``Measurement.state`` for the result.
    """

    #: configuration name of the backend ("sim", "fri")
    kind: str = ""

    @abc.abstractmethod
    def open(self) -> None:
        """Acquire resources (sockets, emulator); idempotent."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything; idempotent, safe on every exit path."""

    @abc.abstractmethod
    def receive(self, timeout_s: float) -> Measurement | None:
        """Block for the next measurement; ``None`` on timeout. The object is reused every cycle."""

    @abc.abstractmethod
    def send(self, command: Command) -> None:
        """Answer the last measurement. Sequence counters and datagram ids are set by the backend."""

    @abc.abstractmethod
    def request_command_mode(self, strategy: Strategy) -> None:
        """Ask the KRC (KRL program) to switch to ``strategy`` (in monitor mode) and friStart."""

    @abc.abstractmethod
    def request_monitor_mode(self) -> None:
        """Ask the KRC to friStop (back to monitor mode)."""

    @property
    @abc.abstractmethod
    def connected(self) -> bool:
        """False when no measurement came for the configured number of periods."""

    @property
    def send_is_cheap(self) -> bool:
        """True when :meth:`send` only encodes and hands off a datagram (tens of µs): the robot
        service may then call it from the thread that received the controller's command, while its
        loop waits (one thread wake-up less per cycle; never concurrently with ``receive`` or another
        ``send``). False when ``send`` computes, e.g. the in-process emulator stepping its physics."""
        return False

    @property
    @abc.abstractmethod
    def faults(self) -> dict[str, int]:
        """Counters of everything abnormal seen (rejected datagrams, sequence jumps, restarts...)."""

    def ground_truth(self) -> object | None:
        """Simulation only: what really happened (the emulator's ground truth); None for a robot."""
        return None

    def __enter__(self) -> RobotBackend:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
