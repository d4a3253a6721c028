"""``kind = "sunrise"``: a KUKA LBR iiwa / Med behind Sunrise FRI, as a :class:`~anycontact.hal.interface.RobotBackend`.

The HAL's types follow FRI 1.x; this backend translates (facts in docs/sunrise_fri.md):

Monitoring message -> :class:`~anycontact.hal.interface.Measurement`
    ``state``: IDLE -> OFF, MONITORING_WAIT / MONITORING_READY / COMMANDING_WAIT -> MON, COMMANDING_ACTIVE ->
    CMD; ``quality``: POOR/FAIR/GOOD/EXCELLENT -> UNACCEPTABLE/BAD/OK/PERFECT; ``msr_jnt_pos``,
    ``msr_jnt_trq``, ``est_ext_jnt_trq`` <- measured position, measured torque, external torque; ``cmd_jnt_pos``
    <- the interpolator's position (``ipoData``; else 1.x ``commandedJointPosition``; else the measured one), with
    a zero FRI offset, so ``mirrored_jnt_pos`` is what Sunrise wants echoed; ``timestamp`` <- the controller's
    Unix time; ``desired_msr_sample_time`` <- ``sendPeriod``, ``desired_cmd_sample_time`` <- ``sendPeriod`` x
    ``receiveMultiplier``; ``control`` <- the application's control mode; ``power`` bit i <- drive i ACTIVE;
    ``send_seq`` / ``refl_seq`` <- the message's counters (their low 16 bits: the HAL's counters are FRI
    1.x's uint16); ``krl.int`` ACT_STRATEGY / ACT_PHASE (the KRL program's status words of FRI 1.x, which
    the stack's mode logic reads) <- the running overlay's command mode (POSITION -> 10, WRENCH -> 20,
    TORQUE -> 30, none -> 0) and the session (COMMANDING_ACTIVE -> COMMAND, COMMANDING_WAIT -> STARTING,
    monitoring -> MONITOR, IDLE -> IDLE). Sunrise sends no Jacobian, mass matrix, gravity,
    Cartesian pose or temperatures: those stay zero (the stack computes its own model).

:class:`~anycontact.hal.interface.Command` -> command message
    ``JNTPOS`` -> ``jointPosition``, ``JNTTRQ`` -> ``jointTorque`` (TORQUE mode), ``TCPFT`` -> the TCP wrench
    (WRENCH mode; FRI 1.x's order Fx Fy Fz Tz Ty Tx is taken as Sunrise's F_x F_y F_z tau_A tau_B tau_C, A/B/C
    being KUKA's rotations about z/y/x: not verified on a cabinet). What the state allows is sent
    (:class:`~anycontact.hal.sunrise.client.SunriseSession`): nothing in IDLE, the header while monitoring,
    the interpolator's position in COMMANDING_WAIT.
    Stiffness and damping are not per-cycle values in Sunrise (the robot application's control mode
    sets them). In TORQUE mode a commanded joint stiffness K (the robot service's fallback hold, JNTSTIFF)
    is rendered as a superposed spring torque K (q_cmd - q_msr) on the last measured position, on top of
    the application's impedance; the normalised damping cannot be rendered without the mass matrix and is
    ignored (the fallback's damping is a torque already). A Cartesian pose command (``CARTPOS``) cannot
    be expressed: counted in ``faults["unsupported_command"]`` and not sent.

Mode requests
    In Sunrise the robot application on the cabinet starts and ends commanding (an overlay motion with
    ``ClientCommandMode`` POSITION, WRENCH or TORQUE); a client cannot. ``request_command_mode`` /
    ``request_monitor_mode`` record the wish (``requested_strategy``) and the backend counts, in
    ``faults["command_mode_mismatch"]``, commanding cycles whose command mode does not fit it (strategy 10 ->
    POSITION, 20 -> WRENCH, 30 -> TORQUE). How the wish reaches the application (an FRI IO value, or an
    emulated cabinet application) is not decided yet.
"""

from __future__ import annotations

import socket
import time

import numpy as np

from anycontact.hal.interface import (
    CmdFlags,
    Command,
    FriQuality,
    FriState,
    Measurement,
    RobotBackend,
    RobotControl,
    Strategy,
)
from anycontact.hal.krl_channel import ACT_PHASE, ACT_STRATEGY, KrlPhase
from anycontact.hal.sunrise import kernel as decode_kernel
from anycontact.hal.sunrise import messages as mm
from anycontact.hal.sunrise.client import SunriseSession
from anycontact.hal.sunrise.messages import MonitoringMessage
from anycontact.hal.sunrise.schema import (
    DEFAULT_PORT,
    MAX_MESSAGE_SIZE,
    ClientCommandMode,
    ControlMode,
    DriveState,
    SessionState,
)

_STATE = {SessionState.IDLE: FriState.OFF, SessionState.MONITORING_WAIT: FriState.MON,
          SessionState.MONITORING_READY: FriState.MON, SessionState.COMMANDING_WAIT: FriState.MON,
          SessionState.COMMANDING_ACTIVE: FriState.CMD}
_QUALITY = (FriQuality.UNACCEPTABLE, FriQuality.BAD, FriQuality.OK, FriQuality.PERFECT)
_CONTROL = {ControlMode.POSITION_CONTROLMODE: RobotControl.POSITION,
            ControlMode.CARTESIAN_IMPEDANCE_CONTROLMODE: RobotControl.CART_IMP,
            ControlMode.JOINT_IMPEDANCE_CONTROLMODE: RobotControl.JNT_IMP,
            ControlMode.NO_CONTROLMODE: RobotControl.OTHER}
#: the command mode the Sunrise application must run for each FRI 1.x strategy the stack asks for
STRATEGY_COMMAND_MODE = {Strategy.JOINT_POSITION: ClientCommandMode.POSITION,
                         Strategy.CARTESIAN_IMPEDANCE: ClientCommandMode.WRENCH,
                         Strategy.JOINT_IMPEDANCE: ClientCommandMode.TORQUE}
#: the FRI 1.x strategy a running overlay's command mode corresponds to (0: none)
COMMAND_MODE_STRATEGY = {int(v): int(k) for k, v in STRATEGY_COMMAND_MODE.items()}
_PHASE = {SessionState.IDLE: KrlPhase.IDLE, SessionState.MONITORING_WAIT: KrlPhase.MONITOR,
          SessionState.MONITORING_READY: KrlPhase.MONITOR, SessionState.COMMANDING_WAIT: KrlPhase.STARTING,
          SessionState.COMMANDING_ACTIVE: KrlPhase.COMMAND}


def fill_measurement(m: MonitoringMessage, state: SessionState, out: Measurement) -> None:
    """Write a monitoring message into the HAL's measurement (see the module docstring for the mapping)."""
    out.send_seq, out.refl_seq = m.sequence_counter & 0xFFFF, m.reflected_sequence_counter & 0xFFFF  # HAL: uint16
    p = m.present
    out.state = _STATE[state]
    out.quality = _QUALITY[m.quality] if p & mm.M_CONNECTION_INFO else FriQuality.UNACCEPTABLE
    if p & mm.M_SEND_PERIOD:
        out.desired_msr_sample_time = m.send_period_ms * 1e-3
        multiplier = m.receive_multiplier if p & mm.M_RECEIVE_MULTIPLIER and m.receive_multiplier > 0 else 1
        out.desired_cmd_sample_time = out.desired_msr_sample_time * multiplier
    if p & mm.M_TIMESTAMP:
        out.timestamp = m.timestamp_sec + m.timestamp_nanosec * 1e-9
    if p & mm.M_CONTROL_MODE:
        out.control = _CONTROL[ControlMode(m.control_mode)]
    if p & mm.M_DRIVE_STATE:
        out.power = sum(1 << i for i, d in enumerate(m.drive_state) if d == DriveState.ACTIVE)
    if p & mm.M_MEASURED_JOINT_POSITION:
        out.msr_jnt_pos[:] = m.measured_joint_position
    if p & mm.M_MEASURED_TORQUE:
        out.msr_jnt_trq[:] = m.measured_torque
    if p & mm.M_EXTERNAL_TORQUE:
        out.est_ext_jnt_trq[:] = m.external_torque
    if p & mm.M_IPO_JOINT_POSITION:
        out.cmd_jnt_pos[:] = m.ipo_joint_position
    elif p & mm.M_COMMANDED_JOINT_POSITION:
        out.cmd_jnt_pos[:] = m.commanded_joint_position
    else:
        out.cmd_jnt_pos[:] = out.msr_jnt_pos
    out.cmd_jnt_pos_fri_offset[:] = 0.0
    ki = out.krl.int
    commanding = state >= SessionState.COMMANDING_WAIT and p & mm.M_CLIENT_COMMAND_MODE
    ki[ACT_STRATEGY] = COMMAND_MODE_STRATEGY.get(m.client_command_mode, 0) if commanding else 0
    ki[ACT_PHASE] = int(_PHASE[state])


class SunriseBackend(RobotBackend):
    """The client of one Sunrise FRI session on UDP (``bind``:``port``, KUKA's default port 30200)."""

    kind = "sunrise"

    def __init__(self, bind: str = "0.0.0.0", port: int = DEFAULT_PORT, period_s: float = 0.005,
                 disconnect_periods: int = 20, controller_address: str | None = None,
                 torque_limit: np.ndarray | None = None) -> None:
        """``torque_limit`` [Nm] per joint (the robot's ``tau_max``): a superposed torque with a rendered spring
        (see the module docstring) is clamped into it, as the robot service's guard clamps what it sends."""
        self.bind, self.port = bind, int(port)
        self.period_s = float(period_s)
        self.disconnect_periods = int(disconnect_periods)
        self.controller_address = controller_address  # datagrams from any other host are dropped
        self.session = SunriseSession()
        self.measurement = Measurement()
        self.requested_strategy: Strategy | None = None
        self._sock: socket.socket | None = None
        self._peer: tuple[str, int] | None = None
        self._last_rx = 0.0
        self._spring = np.zeros(7)  # [Nm] a commanded stiffness rendered as torque (TORQUE mode)
        self._torque_limit = None if torque_limit is None else np.asarray(torque_limit, dtype=float).copy()
        self._faults = {"timeouts": 0, "foreign_sender": 0, "unsupported_command": 0, "command_mode_mismatch": 0}

    def open(self) -> None:
        """Bind the socket; the compiled decoder is loaded here, not on the first message's cycle."""
        if self._sock is None:
            decode_kernel.warm_up()
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((self.bind, self.port))
            self._sock = s
            self.port = s.getsockname()[1]

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def receive(self, timeout_s: float) -> Measurement | None:
        assert self._sock is not None, "open() first"
        deadline = time.monotonic() + timeout_s
        buf = self.session.monitoring.recv_buffer
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._faults["timeouts"] += 1
                return None
            self._sock.settimeout(remaining)
            try:
                nbytes, peer = self._sock.recvfrom_into(buf, MAX_MESSAGE_SIZE + 1)
            except TimeoutError:
                self._faults["timeouts"] += 1
                return None
            if self.controller_address is not None and peer[0] != self.controller_address:
                self._faults["foreign_sender"] += 1
                continue
            m = self.session.receive(buf, nbytes)
            if m is None:
                continue  # counted by the codec; never answered
            self._peer = peer
            self._last_rx = time.monotonic()
            fill_measurement(m, self.session.state, self.measurement)
            self.measurement.recv_ns = time.monotonic_ns()
            if self.session.state == SessionState.COMMANDING_ACTIVE and self.requested_strategy is not None \
                    and self.session.command_mode != STRATEGY_COMMAND_MODE[self.requested_strategy]:
                self._faults["command_mode_mismatch"] += 1
            return self.measurement

    def send(self, command: Command) -> None:
        if self._sock is None or self._peer is None:
            return
        flags = command.flags
        if flags & CmdFlags.CARTPOS:
            self._faults["unsupported_command"] += 1
            return
        if flags & CmdFlags.JNTPOS:
            self.session.set_joint_position(command.jnt_pos)
        if flags & CmdFlags.JNTTRQ:
            tau = command.add_jnt_trq
            if flags & CmdFlags.JNTSTIFF and command.jnt_stiffness.any():
                spring = self._spring
                np.subtract(command.jnt_pos, self.measurement.msr_jnt_pos, out=spring)
                np.multiply(spring, command.jnt_stiffness, out=spring)
                np.add(spring, tau, out=spring)
                if self._torque_limit is not None:
                    np.clip(spring, -self._torque_limit, self._torque_limit, out=spring)
                tau = spring
            self.session.set_torque(tau)
        if flags & CmdFlags.TCPFT:
            self.session.set_wrench(command.add_tcp_ft)
        reply = self.session.answer()
        if reply is not None:
            self._sock.sendto(reply, self._peer)

    def request_command_mode(self, strategy: Strategy) -> None:
        self.requested_strategy = Strategy(strategy)

    def request_monitor_mode(self) -> None:
        self.requested_strategy = None

    @property
    def connected(self) -> bool:
        return self._last_rx > 0 and time.monotonic() - self._last_rx < self.disconnect_periods * self.period_s

    @property
    def send_is_cheap(self) -> bool:
        return True  # encode and sendto

    @property
    def faults(self) -> dict[str, int]:
        out = dict(self._faults)
        out.update({f"rejected_{k}": v for k, v in self.session.monitoring.rejected.as_dict().items() if v})
        return out
