"""Every message that travels on the anycontact Zenoh fabric, in one module.

Wire format
-----------
msgspec Structs encoded as **msgpack maps** (field name -> value), one message per Zenoh sample.
Every message has ``v`` = :data:`SCHEMA_VERSION`; a decoder rejects any version not in
:data:`READABLE_VERSIONS` (older versions whose payloads still decode into today's types).

Arrays
------
Small numeric arrays (joint vectors, 3-vectors, matrices) are msgpack **arrays of float64**,
flattened **row-major** where they are matrices (the mass matrix is 49 values, a 4x4 pose 16, a
3x3 basis 9). Producers may put numpy arrays straight into a Struct: :func:`encode` converts them
(``enc_hook``); decoded messages always hold Python lists (``np.asarray(msg.q)`` to compute).
Images are **bytes** (depth: uint16 little-endian millimetres, row-major, ``width*height*2``
bytes). Every float field is range-checked on decode (``|x| <= 1e12``): NaN and ±inf are invalid
payloads, so a decoded message never carries a non-finite number.

Decoding never raises into a callback: :class:`Decoder.decode` returns ``None`` for an undecodable,
invalid or wrong-version payload and counts it (``errors``, ``last_error``), so a service keeps
running and reports its counters in its :class:`ServiceStatus`.

Units and frames: FRI joint order (A1, A2, E1, A3, A4, A5, A6); rad, rad/s, Nm, N, m, s.
"World" is the robot base frame (z up); link k frames are the URDF link frames of
``common/lwr_model.py``. Stamps ``*_ns`` are ``time.monotonic_ns()`` of the host that took them
(one host: comparable across processes; several hosts: only within one host).

Sequence numbers: ``seq`` is the robot service's **unwrapped** cycle counter (one per FRI
measurement received, strictly increasing, never wraps); ``fri_seq`` is the raw uint16
``sendSeqCount`` of the KRC datagram. A torque command answers exactly one ``seq``.
"""

from __future__ import annotations

from typing import Annotated, Any, Generic, TypeVar

import msgspec
import numpy as np

#: bump when a field is renamed, removed or changes meaning; decoders drop other versions
#: 2: ContactEstimate.state is a :class:`StateEcho` (the part of the robot state the controller
#: uses) instead of the whole RobotState; strings, lists and maps are bounded
SCHEMA_VERSION = 2
#: versions a decoder accepts: a v1 payload decodes into the v2 types (a v1 estimate's full state
#: into StateEcho, its extra fields ignored), so recordings of v1 still replay
READABLE_VERSIONS = frozenset({1, 2})

_BIG = 1e12
#: a finite float (NaN/inf and absurd magnitudes fail validation on decode)
Finite = Annotated[float, msgspec.Meta(ge=-_BIG, le=_BIG)]


def _vec(n: int) -> Any:
    return Annotated[list[Finite], msgspec.Meta(min_length=n, max_length=n)]


Vec3 = _vec(3)
Vec6 = _vec(6)
Vec7 = _vec(7)
Vec9 = _vec(9)  # 3x3 row-major
Vec12 = _vec(12)  # FRI frame: top 3 rows of a 4x4 homogeneous matrix, row-major
Vec16 = _vec(16)  # 4x4 homogeneous matrix, row-major
Vec49 = _vec(49)  # 7x7 row-major
Pose7 = _vec(7)  # position (m) + unit quaternion w x y z
Link = Annotated[int, msgspec.Meta(ge=0, le=7)]  # 0 = none / base, 1..7 = link after joint k
NonNeg = Annotated[int, msgspec.Meta(ge=0)]
#: a robot instance, service or producer name (a key segment)
Name = Annotated[str, msgspec.Meta(max_length=64)]
#: a short human-readable text (a status message, an error)
Text = Annotated[str, msgspec.Meta(max_length=512)]
#: the largest depth image accepted: 640 x 480 x 2 bytes (a Kinect), with room for 1280 x 1024
MAX_DEPTH_BYTES = 1280 * 1024 * 2


def _zeros(n: int) -> Any:
    return msgspec.field(default_factory=lambda: [0.0] * n)


class Stamps(msgspec.Struct, kw_only=True):
    """Monotonic-clock stamps [ns] of each hop of one control cycle; 0 = hop not (yet) passed.

    Filled along the chain robot -> estimator -> controller -> robot; each service copies the
    stamps it received and adds its own.
    """

    meas_recv: NonNeg = 0  # robot: FRI measurement received (Measurement.recv_ns)
    state_pub: NonNeg = 0  # robot: robot state published
    est_recv: NonNeg = 0  # estimator: robot state received
    est_pub: NonNeg = 0  # estimator: contact estimate published
    ctrl_recv: NonNeg = 0  # controller: estimate (or state) received
    cmd_pub: NonNeg = 0  # controller: torque command published
    cmd_recv: NonNeg = 0  # robot: torque command received
    cmd_sent: NonNeg = 0  # robot: FRI command complete, handed to backend.send


class FriStats(msgspec.Struct, kw_only=True):
    """The KRC's link statistics (averages over the last 100 packets; miss_counter absolute)."""

    answer_rate: Finite = 0.0  # 0..1
    latency: Finite = 0.0  # [s]
    jitter: Finite = 0.0  # [s]
    miss_rate: Finite = 0.0  # 0..1
    miss_counter: NonNeg = 0


class RobotState(msgspec.Struct, kw_only=True):
    """Published by the robot service at once on every FRI measurement.

    ``qd`` is estimated (FRI measures positions only): backward difference of ``q`` over the
    nominal sample period times the number of periods since the previous measurement, then a
    first-order low-pass ``qd += a (qd_raw - qd)``, ``a = dt / (dt + 1/(2π fc))`` with the cut-off
    ``fc = qd_cutoff_hz`` reported here (filter state reset on the first sample and after a gap
    longer than 10 periods). ``qd_cutoff_hz = 0`` means no low-pass.
    """

    v: int = SCHEMA_VERSION
    robot: Name = ""
    seq: NonNeg = 0
    fri_seq: NonNeg = 0
    #: the robot service session this state belongs to (its start, wall clock [ns]; 0 = unknown):
    #: a new epoch = a restarted robot service; commands must echo it (:class:`TorqueCommand`)
    epoch: NonNeg = 0
    stamps: Stamps = msgspec.field(default_factory=Stamps)
    krc_time: Finite = 0.0  # [s] KRC clock (intf.timestamp)
    period: Finite = 0.0  # [s] desired measurement sample time
    q: Vec7 = _zeros(7)  # [rad] msrJntPos
    qd: Vec7 = _zeros(7)  # [rad/s] estimated, see above
    qd_cutoff_hz: Finite = 0.0
    tau_J: Vec7 = _zeros(7)  # [Nm] msrJntTrq, link-side torque sensors (gravity included)
    tau_ext_krc: Vec7 = _zeros(7)  # [Nm] estExtJntTrq, the KRC's own external torque estimate
    ft_ext_krc: Vec6 = _zeros(6)  # estExtTcpFT: Fx Fy Fz [N] Tz Ty Tx [Nm]
    gravity: Vec7 = _zeros(7)  # [Nm] the KRC's gravity torque
    mass_matrix: Vec49 = _zeros(49)  # [kg m^2] the KRC's M(q), row-major 7x7
    q_cmd: Vec7 = _zeros(7)  # [rad] cmdJntPos + cmdJntPosFriOffset (what to mirror)
    cart_pos: Vec12 = _zeros(12)  # msrCartPos, FRI frame (3x4 row-major, m)
    fri_state: int = 0  # anycontact.hal.interface.FriState
    fri_quality: int = 0  # anycontact.hal.interface.FriQuality
    fri_stats: FriStats = msgspec.field(default_factory=FriStats)
    control: int = 0  # anycontact.hal.interface.RobotControl (robot.control)
    strategy: int = 0  # active $stiffness.strategy reported by the KRL program (0 = unknown)
    power: NonNeg = 0  # drive power bits (0 = drives off)
    error: int = 0
    warning: int = 0
    in_torque_mode: bool = False  # command mode, strategy 30, drives on: added torques are applied


class StateEcho(msgspec.Struct, kw_only=True):
    """The part of a :class:`RobotState` that a :class:`ContactEstimate` carries to the controller
    (the whole state is on the robot's own stream). Field meanings as in :class:`RobotState`."""

    seq: NonNeg = 0
    fri_seq: NonNeg = 0
    epoch: NonNeg = 0  # RobotState.epoch
    krc_time: Finite = 0.0  # [s]
    period: Finite = 0.0  # [s]
    q: Vec7 = _zeros(7)  # [rad]
    qd: Vec7 = _zeros(7)  # [rad/s]
    in_torque_mode: bool = False

    @classmethod
    def of(cls, state: Any) -> StateEcho:
        """The echo of a :class:`RobotState` (or a view of one): what an estimate carries of it. A
        :class:`ContactEstimate` must hold this, not the whole state (its payload bound is the echo's)."""
        return cls(seq=state.seq, fri_seq=state.fri_seq, epoch=state.epoch, krc_time=state.krc_time,
                   period=state.period, q=state.q, qd=state.qd, in_torque_mode=state.in_torque_mode)


class RobotStateView(msgspec.Struct, kw_only=True):
    """What the estimator and a state-driven controller read of a :class:`RobotState` payload:
    decoding into this view skips the other fields (half the decode time). Same wire format."""

    v: int = SCHEMA_VERSION
    seq: NonNeg = 0
    fri_seq: NonNeg = 0
    epoch: NonNeg = 0  # RobotState.epoch
    stamps: Stamps = msgspec.field(default_factory=Stamps)
    krc_time: Finite = 0.0  # [s]
    period: Finite = 0.0  # [s]
    q: Vec7 = _zeros(7)  # [rad]
    qd: Vec7 = _zeros(7)  # [rad/s]
    tau_J: Vec7 = _zeros(7)  # [Nm]
    gravity: Vec7 = _zeros(7)  # [Nm]
    in_torque_mode: bool = False


class RobotStateClock(msgspec.Struct, kw_only=True):
    """What the depth camera reads of a :class:`RobotState` payload: which state it is and when it
    was measured (kinect-sim stamps its frames with it). Same wire format; decoding into this view
    skips the rest (m.Decoder, 1 428-byte state: 1.8 against 5.0 µs on the project's host)."""

    v: int = SCHEMA_VERSION
    seq: NonNeg = 0
    fri_seq: NonNeg = 0
    stamps: Stamps = msgspec.field(default_factory=Stamps)
    krc_time: Finite = 0.0  # [s]


class ContactPoint(msgspec.Struct, kw_only=True):
    """One localised contact on the robot surface (perception)."""

    link: Link  # 1..7
    point_link: Vec3  # [m] in link frame ``link``
    point_world: Vec3  # [m] world (robot base) frame
    distance: Finite = 0.0  # [m] distance of the nearest foreign point to the surface
    confidence: Finite = 0.0  # 0..1
    n_points: NonNeg = 0  # depth points that support this contact


class ContactLocation(msgspec.Struct, kw_only=True):
    """Published by perception per depth frame; ``contacts == []`` means "no contact seen"."""

    v: int = SCHEMA_VERSION
    robot: Name = ""
    frame_seq: NonNeg = 0  # DepthFrame.seq this result comes from
    frame_stamp: NonNeg = 0  # [ns] DepthFrame.stamp (capture)
    pub_stamp: NonNeg = 0  # [ns] when this was published
    robot_seq: NonNeg = 0  # robot state seq whose q was used for the link poses (0 = unknown)
    contacts: Annotated[list[ContactPoint], msgspec.Meta(max_length=8)] = msgspec.field(default_factory=list)
    #: perception's own publication counter (+1 per message, contiguous) for loss accounting;
    #: frame_seq skips the frames perception did not process. -1 = not given (older senders).
    pub_seq: Annotated[int, msgspec.Meta(ge=-1)] = -1


#: ContactEstimate.point_status: the contact point the force estimate used
POINT_OK, POINT_MISSING, POINT_STALE, POINT_INVALID = 0, 1, 2, 3


class ContactEstimate(msgspec.Struct, kw_only=True):
    """Estimator -> controller, one per robot state. Carries the robot state it answers (what the
    controller uses of it, :class:`StateEcho`), so the controller reads one stream only.

    ``r`` is the momentum residual (paper eq. 5) [Nm]; ``F_hat`` the contact force estimate at the
    contact point [N, world frame]: ``F_hat = J_c^T# r`` restricted to the observable directions.
    ``observable`` is a 3x3 row-major matrix whose first ``rank`` rows are an orthonormal basis
    (world frame) of the force directions observable at that point (row space of J_c); rows beyond
    ``rank`` are zero. ``link == 0`` means no contact point is known.
    """

    v: int = SCHEMA_VERSION
    seq: NonNeg = 0  # = state.seq
    stamps: Stamps = msgspec.field(default_factory=Stamps)
    state: StateEcho = msgspec.field(default_factory=StateEcho)
    r: Vec7 = _zeros(7)
    detected: bool = False  # |r| above the detection threshold
    link: Link = 0
    point_link: Vec3 = _zeros(3)
    point_world: Vec3 = _zeros(3)
    F_hat: Vec3 = _zeros(3)
    observable: Vec9 = _zeros(9)
    rank: Annotated[int, msgspec.Meta(ge=0, le=3)] = 0
    point_age: Finite = 0.0  # [s] since the contact location was measured (capture time)
    point_stale: bool = True  # no location, or older than the estimator's configured limit
    # the estimator's own diagnostics (added in schema 1 with defaults: older senders still decode)
    point_status: Annotated[int, msgspec.Meta(ge=0, le=3)] = POINT_MISSING  # POINT_* below
    force_valid: bool = False  # F_hat may be acted on: contact detected and a usable point
    isolated_link: Link = 0  # lowest link the residual's structure admits as contact link (0: none)
    link_consistent: bool = True  # perception's link >= isolated_link (False: they contradict)
    fit_error: Finite = 0.0  # [Nm] |r - sum_k J_k^T F_hat_k| over every known point
    fit_consistent: bool = True  # fit_error within the estimator's tolerance (False: point contradicts r)
    detection_ratio: Finite = 0.0  # the detector's statistic (> 1: above the onset threshold)
    threshold: Vec7 = _zeros(7)  # [Nm] per-joint onset threshold of the detection
    n_contacts: Annotated[int, msgspec.Meta(ge=0, le=8)] = 0  # contact points used (link/point: the first)
    #: [m] singular values s1 >= s2 >= s3 of J_c^T, the conditioning of F_hat: the first ``rank``
    #: belong to the rows of ``observable`` (the others are below the estimator's sigma_min); along
    #: row i a residual error e [Nm] becomes a force error e / s_i [N]. Zeros: no usable point.
    sigma: Vec3 = _zeros(3)



class ContactEstimateView(msgspec.Struct, kw_only=True):
    """What the controller reads of a :class:`ContactEstimate` payload (the state it answers and the
    contact the law may act on): decoding into this view skips the estimator's diagnostics (r, the
    thresholds, the basis, σ, ...: about 40 % of the decode time). Same wire format."""

    v: int = SCHEMA_VERSION
    seq: NonNeg = 0
    stamps: Stamps = msgspec.field(default_factory=Stamps)
    state: StateEcho = msgspec.field(default_factory=StateEcho)
    detected: bool = False
    link: Link = 0
    point_link: Vec3 = _zeros(3)
    F_hat: Vec3 = _zeros(3)
    force_valid: bool = False

#: command modes the robot service understands
MODE_TORQUE = "torque"  # add_jnt_trq on top of the KRC's gravity compensation, stiffness 0


class TorqueCommand(msgspec.Struct, kw_only=True):
    """Controller -> robot: the added joint torques answering robot cycle ``seq`` of robot session
    ``epoch`` (both copied from the state answered; the robot uses a command only for its own
    current seq and epoch, so an old command replayed after a robot restart is never used)."""

    v: int = SCHEMA_VERSION
    seq: NonNeg = 0
    epoch: NonNeg = 0  # RobotState.epoch of the state answered
    stamps: Stamps = msgspec.field(default_factory=Stamps)
    tau: Vec7 = _zeros(7)  # [Nm] added torque (FRI addJntTrq)
    mode: Annotated[str, msgspec.Meta(max_length=16)] = MODE_TORQUE
    producer: Name = ""  # service name of the producer (its liveliness is watched)
    law: Name = ""  # which control law made it (diagnostic)


#: why a cycle used the fallback instead of the controller's command ("" = it did not)
FALLBACK_REASONS = ("", "late", "missing", "invalid", "producer_gone", "mode", "not_commanding")


class CycleTiming(msgspec.Struct, kw_only=True):
    """Robot service, every cycle after the FRI command left: the cycle's full timing.

    ``latency`` = ``stamps.cmd_sent - stamps.meas_recv`` (end to end, ns). ``deadline_met`` is
    False when the controller's command for this seq was not there (valid) by the deadline.
    """

    v: int = SCHEMA_VERSION
    robot: Name = ""
    seq: NonNeg = 0
    fri_seq: NonNeg = 0
    stamps: Stamps = msgspec.field(default_factory=Stamps)
    latency: NonNeg = 0  # [ns]
    deadline: NonNeg = 0  # [ns] after meas_recv
    deadline_met: bool = True
    commanding: bool = False  # the robot was in torque mode, a command was expected
    fallback: bool = False
    fallback_reason: Annotated[str, msgspec.Meta(max_length=32)] = ""
    fallback_level: Annotated[int, msgspec.Meta(ge=0, le=2)] = 0  # 0 none, 1 damping, 2 impedance hold
    misses: NonNeg = 0  # since start: cycles where a command was expected and not used
    consecutive_misses: NonNeg = 0
    late: NonNeg = 0  # commands that arrived after their deadline (never sent)
    invalid: NonNeg = 0  # commands rejected (limits, non-finite, mode, undecodable)
    fri_state: int = 0
    fri_quality: int = 0
    fri_stats: FriStats = msgspec.field(default_factory=FriStats)


class DepthFrame(msgspec.Struct, kw_only=True):
    """A depth image from a camera (simulated or real).

    ``depth``: uint16 little-endian millimetres, row-major, 0 = no return. Pinhole intrinsics in
    pixels; ``T_world_camera``: 4x4 row-major pose of the camera (optical frame: x right, y down,
    z forward) in the world frame, i.e. p_world = T @ p_camera.
    """

    v: int = SCHEMA_VERSION
    source: Name = ""
    seq: NonNeg = 0
    stamp: NonNeg = 0  # [ns] capture
    width: Annotated[int, msgspec.Meta(ge=0, le=4096)] = 0
    height: Annotated[int, msgspec.Meta(ge=0, le=4096)] = 0
    depth: Annotated[bytes, msgspec.Meta(max_length=MAX_DEPTH_BYTES)] = b""
    fx: Finite = 0.0
    fy: Finite = 0.0
    cx: Finite = 0.0
    cy: Finite = 0.0
    T_world_camera: Vec16 = msgspec.field(default_factory=lambda: list(np.eye(4).ravel()))

    def image(self) -> np.ndarray:
        """The depth image as a (height, width) uint16 array [mm] (a view on ``depth``)."""
        return np.frombuffer(self.depth, dtype="<u2").reshape(self.height, self.width)


class DepthFrameView(DepthFrame, kw_only=True):
    """A :class:`DepthFrame` whose ``depth`` is a view into the received payload (msgspec decodes
    msgpack binary into a ``memoryview`` without copying it): what the recorder and perception
    decode, so the 614 kB of a 640x480 frame are not copied once more into a ``bytes`` object."""

    depth: Annotated[memoryview, msgspec.Meta(max_length=MAX_DEPTH_BYTES)] = memoryview(b"")


class GroundTruthContact(msgspec.Struct, kw_only=True):
    link: Link
    point_link: Vec3  # [m] link frame
    point_world: Vec3  # [m] world
    force_world: Vec3  # [N] force applied TO the robot, world frame


class GroundTruth(msgspec.Struct, kw_only=True):
    """Simulation only: what really happened at emulator time ``time`` (for evaluation, never
    for control). ``tau_ext = Σ J_cᵀ F`` over ``contacts``."""

    v: int = SCHEMA_VERSION
    robot: Name = ""
    seq: NonNeg = 0  # robot cycle seq when known (0 otherwise)
    fri_seq: NonNeg = 0  # the emulator's measurement sendSeqCount
    #: the publisher sends one message every ``every`` emulator periods (sim bridge ``ground_truth_every``,
    #: robot ``publish_ground_truth``): seq / fri_seq advance by ``every`` from one message to the next
    every: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 1
    time: Finite = 0.0  # [s] emulator (KRC) clock
    stamp: NonNeg = 0  # [ns] host monotonic when published
    q: Vec7 = _zeros(7)
    qd: Vec7 = _zeros(7)
    theta: Vec7 = _zeros(7)  # [rad] motor positions (elastic joints)
    tau_J: Vec7 = _zeros(7)  # [Nm] true joint (spring) torque
    tau_ext: Vec7 = _zeros(7)
    contacts: Annotated[list[GroundTruthContact], msgspec.Meta(max_length=8)] = msgspec.field(default_factory=list)
    hand_pose: Pose7 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    forearm_pose: Pose7 = msgspec.field(default_factory=lambda: [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])


#: ServiceStatus.state values
SERVICE_STATES = ("starting", "running", "degraded", "stopping", "stopped", "error")


#: at most this many counters in one ServiceStatus (a longer one would be refused by every reader)
MAX_STATUS_COUNTERS = 256


class ServiceStatus(msgspec.Struct, kw_only=True):
    """Every service, about once per second (and on state changes)."""

    v: int = SCHEMA_VERSION
    robot: Name = ""
    name: Name = ""
    pid: NonNeg = 0
    state: Annotated[str, msgspec.Meta(max_length=16)] = "starting"
    stamp: NonNeg = 0  # [ns]
    uptime: Finite = 0.0  # [s]
    #: decode_errors, cycles, ...
    counters: Annotated[dict[Name, int], msgspec.Meta(max_length=MAX_STATUS_COUNTERS)] = msgspec.field(
        default_factory=dict)
    message: Text = ""


# --------------------------------------------------------------------------- encode / decode

def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.ravel().tolist()
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, tuple):
        return list(obj)
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_enc_hook)


def encode(msg: msgspec.Struct) -> bytes:
    """msgpack bytes of ``msg``; numpy arrays/scalars in fields are converted (ravelled row-major)."""
    return _ENCODER.encode(msg)


T = TypeVar("T", bound=msgspec.Struct)


class Decoder(Generic[T]):
    """Decode payloads of one message type; never raises: bad payloads are counted and dropped.

    ``max_bytes`` (default :func:`max_payload_bytes` of the type): a sample whose payload is larger
    is dropped by :meth:`payload_of` / :meth:`decode_sample` before it is copied or decoded
    (``oversized``), so one huge message costs a length check, not a 10 MB decode.

    >>> dec = Decoder(TorqueCommand)
    >>> dec.decode(b"garbage") is None, dec.errors
    (True, 1)
    """

    __slots__ = ("_dec", "errors", "last_error", "max_bytes", "ok", "oversized", "type", "unauthenticated")

    def __init__(self, msg_type: type[T], max_bytes: int | None = None) -> None:
        self.type = msg_type
        self._dec = msgspec.msgpack.Decoder(msg_type)
        self.max_bytes = int(max_bytes) if max_bytes is not None else max_payload_bytes(msg_type)
        self.errors = 0  # undecodable, invalid or wrong version, since start
        self.ok = 0
        self.oversized = 0  # payloads above max_bytes, dropped undecoded
        self.unauthenticated = 0  # dropped for a missing or wrong tag (counted by the subscriber)
        self.last_error = ""

    def decode(self, payload: bytes | bytearray | memoryview) -> T | None:
        if len(payload) > self.max_bytes:
            self.oversized += 1
            self.last_error = f"payload of {len(payload)} bytes > {self.max_bytes}"
            return None
        try:
            msg = self._dec.decode(payload)
        except Exception as exc:  # msgspec.DecodeError/ValidationError, or anything odd
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"[:200]
            return None
        if msg.v not in READABLE_VERSIONS:
            self.errors += 1
            self.last_error = f"schema version {msg.v} not in {sorted(READABLE_VERSIONS)}"
            return None
        self.ok += 1
        return msg

    def payload_of(self, sample: Any) -> bytes | None:
        """The payload of a ``zenoh.Sample`` as bytes, or None (counted) when it is larger than
        ``max_bytes`` (checked on the Zenoh buffer's length, before the copy) or unreadable."""
        try:
            zb = sample.payload
            n = len(zb)
            if n > self.max_bytes:
                self.oversized += 1
                self.last_error = f"payload of {n} bytes > {self.max_bytes}"
                return None
            return zb.to_bytes()
        except Exception as exc:
            self.errors += 1
            self.last_error = f"payload: {exc}"[:200]
            return None

    def decode_sample(self, sample: Any) -> T | None:
        """Decode a ``zenoh.Sample`` (its payload, size-checked first); also never raises."""
        payload = self.payload_of(sample)
        return None if payload is None else self.decode(payload)


# --------------------------------------------------------------------------- payload bounds

def _str_header(nbytes: int) -> int:
    """msgpack str header size: fixstr (< 32 bytes), str8, str16, str32."""
    return 1 if nbytes < 32 else 2 if nbytes < 256 else 3 if nbytes < 65536 else 5


def _container_header(n: int) -> int:
    """msgpack array/map header size: fix (<= 15 items), 16-bit, 32-bit count."""
    return 1 if n <= 15 else 3 if n <= 0xFFFF else 5


def _bound(t: Any) -> int | None:
    """Upper bound of the msgpack size of a value of msgspec type ``t`` (None: unbounded)."""
    ti = msgspec.inspect
    if isinstance(t, ti.StructType):
        total = _container_header(len(t.fields))
        for f in t.fields:
            b = _bound(f.type)
            if b is None:
                return None
            name = len(f.encode_name.encode())
            total += _str_header(name) + name + b
        return total
    if isinstance(t, ti.IntType | ti.FloatType):
        return 9  # float64 / (u)int64 with its marker
    if isinstance(t, ti.BoolType | ti.NoneType):
        return 1
    if isinstance(t, ti.StrType):  # UTF-8: at most 4 bytes a character
        return None if t.max_length is None else _str_header(4 * t.max_length) + 4 * t.max_length
    if isinstance(t, ti.BytesType):
        return None if t.max_length is None else 5 + t.max_length
    if isinstance(t, ti.ListType):
        item = _bound(t.item_type)
        return None if t.max_length is None or item is None else _container_header(t.max_length) + t.max_length * item
    if isinstance(t, ti.DictType):
        k, v = _bound(t.key_type), _bound(t.value_type)
        if t.max_length is None or k is None or v is None:
            return None
        return _container_header(t.max_length) + t.max_length * (k + v)
    if isinstance(t, ti.UnionType):
        parts = [_bound(x) for x in t.types]
        return None if any(b is None for b in parts) else max(parts)
    return None


def encoded_size_bound(msg_type: type[msgspec.Struct]) -> int | None:
    """The largest msgpack encoding any valid ``msg_type`` can have [bytes], from its field bounds
    (strings, lists, maps and bytes with ``max_length``); None if a field is unbounded."""
    return _bound(msgspec.inspect.type_info(msg_type))


#: a type that decodes another type's payloads (a view): its payload bound is that type's
WIRE_TYPE: dict[type[msgspec.Struct], type[msgspec.Struct]] = {}
#: room above the computed bound for fields a newer producer may add [bytes]
PAYLOAD_SLACK = 512


def max_payload_bytes(msg_type: type[msgspec.Struct]) -> int:
    """The largest payload a subscriber of ``msg_type`` accepts: the bound of its wire type plus
    :data:`PAYLOAD_SLACK`. Raises TypeError for a type with an unbounded field."""
    wire = WIRE_TYPE.get(msg_type, msg_type)
    b = encoded_size_bound(wire)
    if b is None:
        raise TypeError(f"{wire.__name__} has an unbounded field: give every str/list/dict/bytes a max_length")
    return b + PAYLOAD_SLACK


def stream_types() -> dict[str, type[msgspec.Struct]]:
    """Stream segment of a key (:mod:`anycontact.common.topics`) -> the message type it carries."""
    from anycontact.common import topics as tp

    return {tp.STATE: RobotState, tp.TIMING: CycleTiming, tp.ESTIMATE: ContactEstimate, tp.COMMAND: TorqueCommand,
            tp.CONTACTS: ContactLocation, tp.DEPTH: DepthFrame, tp.GROUND_TRUTH: GroundTruth, tp.STATUS: ServiceStatus}


ALL_TYPES: tuple[type[msgspec.Struct], ...] = (
    RobotState,
    ContactLocation,
    ContactEstimate,
    TorqueCommand,
    CycleTiming,
    DepthFrame,
    GroundTruth,
    ServiceStatus,
)
WIRE_TYPE.update({RobotStateView: RobotState, RobotStateClock: RobotState, StateEcho: RobotState,
                  ContactEstimateView: ContactEstimate,
                  DepthFrameView: DepthFrame})
