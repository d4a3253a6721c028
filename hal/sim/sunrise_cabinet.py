"""The emulated KUKA Sunrise cabinet: FRI session, robot application and arm, one send period at a time.

:class:`SunriseCabinet` plays the controller side of Sunrise FRI (facts in docs/sunrise_fri.md) around the
project's emulator core (:class:`anycontact.hal.sim.emulator.LwrEmulator`, built for the robot named in its
:class:`~anycontact.hal.sim.config.EmulatorConfig`, e.g. ``robot = "iiwa7"``: the iiwa's kinematics, inertia,
joint elasticity and torque loop come from ``common/robots/iiwa7.toml``). It does what the Sunrise application
and the FRI session do on a cabinet, the way :mod:`anycontact.hal.sim.krl_program` does the KRL program's part
for FRI 1.x (whose request channel is not used here: the KRL program stays idle in monitor mode):

Timing
    One monitoring message per ``sendPeriod`` (the emulator's period, whole milliseconds, 1..100 ms);
    ``receiveMultiplier`` is 1 (every monitoring message is answered). The answer's latency (monitoring sent ->
    command received) enters the FRI statistics of the core (:mod:`anycontact.hal.sim.fri_timing`: window of
    100 messages, an answer later than one period is a miss).

Quality from latency
    The core's levels mapped one to one: PERFECT/OK/BAD/UNACCEPTABLE -> EXCELLENT/GOOD/FAIR/POOR (KUKA does
    not publish Sunrise's thresholds; ours are relative to the period, see fri_timing).

Session state machine (``connectionInfo.sessionState``)
    * IDLE: no FRI session (before :meth:`open_session`, after :meth:`close_session`): nothing is sent;
    * MONITORING_WAIT: the session is open, quality below GOOD;
    * MONITORING_READY: quality GOOD or EXCELLENT;
    * COMMANDING_WAIT: the application has started its overlay motion (command mode ``app.command_mode``);
      the controller waits until the client's commands have carried that mode's fields with quality >= GOOD
      for ``app.start_hold_s``, then switches to COMMANDING_ACTIVE (no such answers within
      ``app.wait_timeout_s``: the overlay ends with an error). The interpolator holds the arm meanwhile;
    * COMMANDING_ACTIVE: the client's commands drive the arm (``jointPosition`` always; ``jointTorque`` in
      TORQUE mode, superposed on the application's joint impedance ``app.joint_stiffness`` /
      ``app.joint_damping``). It ends when quality becomes POOR, a command is invalid (a missing mode field,
      non-finite or out-of-range values), a limit is violated (brake stop, drives off) or the application
      ends the overlay: the overlay motion ends with an error, the arm holds where it is (controlled stop)
      and the session goes back to MONITORING_WAIT / _READY by quality.

The application (``app``: :class:`SunriseAppConfig`)
    Like KUKA's FRI samples: open the session, wait for MONITORING_READY, then start the overlay (a
    ``positionHold`` with the configured control mode and ``addMotionOverlay``). With ``restart_overlay``
    (default) it catches the overlay's error and starts it again once the session has been READY for
    ``restart_delay_s`` with the drives on, as a robust application does; a brake stop needs
    :meth:`acknowledge_errors` (the operator).

Mapping of a command onto the core's FRI 1.x command (one preallocated :class:`~anycontact.hal.interface.Command`):
TORQUE -> strategy 30 (joint impedance) with ``jnt_pos`` = ``jointPosition``, ``add_jnt_trq`` = ``jointTorque``,
stiffness/damping = the application's; POSITION -> strategy 10, ``jnt_pos`` = ``jointPosition``. WRENCH mode
is not emulated (:class:`SunriseAppConfig` refuses it).

Per period (:meth:`step`): the answer to the last monitoring message (or ``None``: missed) is checked and
mapped, the core integrates one period, then the session and application advance;
:meth:`monitoring_message` fills the next monitoring message (``sequenceCounter`` given by the link,
``reflectedSequenceCounter`` = the last in-time command's ``sequenceCounter``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from anycontact.hal.interface import TORQUE_MODE_FLAGS, CmdFlags, Command, FriQuality, FriState, Measurement, Strategy
from anycontact.hal.sim.emulator import LwrEmulator
from anycontact.hal.sunrise import messages as mm
from anycontact.hal.sunrise.messages import CommandMessage, MonitoringMessage
from anycontact.hal.sunrise.schema import (
    N_JOINTS,
    SEQUENCE_MODULO,
    ClientCommandMode,
    ConnectionQuality,
    ControlMode,
    DriveState,
    OperationMode,
    OverlayType,
    SafetyState,
    SessionState,
)

#: the application's command modes the emulator runs, and the core's strategy for each
COMMAND_MODES = {"position": ClientCommandMode.POSITION, "torque": ClientCommandMode.TORQUE}
_STRATEGY = {ClientCommandMode.POSITION: int(Strategy.JOINT_POSITION),
             ClientCommandMode.TORQUE: int(Strategy.JOINT_IMPEDANCE)}
_CONTROL = {ClientCommandMode.POSITION: ControlMode.POSITION_CONTROLMODE,
            ClientCommandMode.TORQUE: ControlMode.JOINT_IMPEDANCE_CONTROLMODE}
#: core quality -> Sunrise quality
_QUALITY = {FriQuality.PERFECT: ConnectionQuality.EXCELLENT, FriQuality.OK: ConnectionQuality.GOOD,
            FriQuality.BAD: ConnectionQuality.FAIR, FriQuality.UNACCEPTABLE: ConnectionQuality.POOR}
_DRIVES_ON = bytes([DriveState.ACTIVE] * N_JOINTS)
_DRIVES_OFF = bytes([DriveState.OFF] * N_JOINTS)
_MONITOR_FIELDS = (mm.M_NUMBER_OF_JOINTS | mm.M_SAFETY_STATE | mm.M_DRIVE_STATE | mm.M_OPERATION_MODE
                   | mm.M_CONTROL_MODE | mm.M_MEASURED_JOINT_POSITION | mm.M_MEASURED_TORQUE
                   | mm.M_COMMANDED_JOINT_POSITION | mm.M_COMMANDED_TORQUE | mm.M_EXTERNAL_TORQUE | mm.M_TIMESTAMP
                   | mm.M_CONNECTION_INFO | mm.M_SEND_PERIOD | mm.M_RECEIVE_MULTIPLIER)
_OVERLAY_FIELDS = mm.M_IPO_JOINT_POSITION | mm.M_CLIENT_COMMAND_MODE | mm.M_OVERLAY_TYPE | mm.M_TRACKING_PERFORMANCE
_CMD_STATE = FriState.CMD


@dataclass
class SunriseAppConfig:
    """The emulated Sunrise robot application (what a real ``RoboticsAPIApplication`` would be written with).

    Units: Nm/rad, normalised damping (Sunrise's damping ratio), s."""

    command_mode: str = "torque"  # the overlay's ClientCommandMode: "torque" or "position"
    #: the overlay's JointImpedanceControlMode (TORQUE mode): per-joint stiffness [Nm/rad] and damping ratio.
    #: 0 / 0 is the paper's pure torque mode (the client's torque alone, on top of gravity compensation)
    joint_stiffness: tuple[float, ...] = (0.0,) * N_JOINTS
    joint_damping: tuple[float, ...] = (0.0,) * N_JOINTS
    start_hold_s: float = 0.1  # COMMANDING_WAIT -> _ACTIVE after this long of valid answers at quality >= GOOD
    wait_timeout_s: float = 5.0  # COMMANDING_WAIT without that: the overlay ends with an error
    start_delay_s: float = 0.0  # MONITORING_READY this long before the application starts its overlay
    restart_overlay: bool = True  # start the overlay again after it ended with an error
    restart_delay_s: float = 0.5  # ... once the session has been MONITORING_READY this long again
    #: [s] the cabinet clock (monitoring timestamps) at emulator time 0. A real cabinet sends Unix time; the
    #: emulated one counts from its start by default (0), like the emulated KRC, so that the robot's
    #: measurements and the emulator's ground truth share one time base; None = the wall clock at start
    epoch_s: float | None = 0.0

    @classmethod
    def from_dict(cls, d: dict) -> SunriseAppConfig:
        names = set(cls.__dataclass_fields__)
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"SunriseAppConfig: unknown keys {sorted(unknown)}")
        d = dict(d)
        for k in ("joint_stiffness", "joint_damping"):
            if k in d:
                v = d[k]
                d[k] = tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else (float(v),) * N_JOINTS
        cfg = cls(**d)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.command_mode not in COMMAND_MODES:
            raise ValueError(f"command_mode must be one of {sorted(COMMAND_MODES)} (WRENCH is not emulated), "
                             f"got {self.command_mode!r}")
        for k in ("joint_stiffness", "joint_damping"):
            v = np.asarray(getattr(self, k), dtype=float)
            if v.shape != (N_JOINTS,) or not np.all(np.isfinite(v)) or np.any(v < 0):
                raise ValueError(f"{k} needs {N_JOINTS} finite values >= 0")
        if np.any(np.asarray(self.joint_damping) > 1.0):
            raise ValueError("joint_damping is a damping ratio within 0..1")
        for k in ("start_hold_s", "wait_timeout_s", "start_delay_s", "restart_delay_s"):
            if not getattr(self, k) >= 0.0:
                raise ValueError(f"{k} must be >= 0")


@dataclass
class _AppState:
    armed: bool = True  # the application will start (again) an overlay once READY
    delay_s: float = 0.0  # [s] READY this long before it does
    ready_time: float = 0.0  # [s] spent READY while armed
    wait_time: float = 0.0  # [s] in COMMANDING_WAIT
    good_time: float = 0.0  # [s] of valid answers at quality >= GOOD in COMMANDING_WAIT
    errors: list[str] = field(default_factory=list)  # why overlays ended (last 20)


class SunriseCabinet:
    """The emulated cabinet around one :class:`LwrEmulator` (``emulator.config.robot`` is the arm). Not
    thread-safe: one owner calls :meth:`step` and :meth:`monitoring_message`."""

    def __init__(self, emulator: LwrEmulator, app: SunriseAppConfig | None = None) -> None:
        self.emulator = emu = emulator
        self.app = app or SunriseAppConfig()
        self.app.validate()
        if emu.n != N_JOINTS:
            raise ValueError(f"Sunrise FRI arms have {N_JOINTS} joints, robot {emu.params.name!r} has {emu.n}")
        ms = emu.period * 1e3
        if abs(ms - round(ms)) > 1e-9 or not 1 <= round(ms) <= 100:
            raise ValueError(f"Sunrise's sendPeriod is whole milliseconds within 1..100, got {ms:g} ms")
        self.period = emu.period
        self.send_period_ms = round(ms)
        self.mode = COMMAND_MODES[self.app.command_mode]
        self.strategy = _STRATEGY[self.mode]
        self._hal = Command()  # the core's command, rewritten every period
        self._stiffness = np.asarray(self.app.joint_stiffness, dtype=float)
        self._damping = np.asarray(self.app.joint_damping, dtype=float)
        self.message = MonitoringMessage()
        self.reset()

    # -- lifecycle -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to t = 0 (the core reset), the application started: session MONITORING_WAIT."""
        import time

        self.emulator.reset()
        self.epoch_s = time.time() if self.app.epoch_s is None else float(self.app.epoch_s)
        self.state = SessionState.IDLE
        self.reflected = 0  # the last in-time command's sequenceCounter
        self._answer_ok = False  # the last in-time answer carried the mode's fields
        self._app = _AppState(delay_s=self.app.start_delay_s)
        self.counters = {"overlays_started": 0, "overlays_active": 0, "overlay_errors": 0, "missing_mode_fields": 0,
                         "session_transitions": 0}
        self.open_session()

    def open_session(self) -> None:
        """The application opens the FRI session (``FRISession``): monitoring starts."""
        emu = self.emulator
        if emu.state == FriState.OFF:
            emu.fri_open()
        self._set_state(SessionState.MONITORING_WAIT)

    def close_session(self) -> None:
        """The application closes the session: the overlay (if any) ends, then IDLE (nothing sent)."""
        self._end_overlay("session closed")
        self.emulator.fri_close()
        self._set_state(SessionState.IDLE)

    def acknowledge_errors(self) -> None:
        """The operator acknowledges a brake stop on the smartPAD (drives on, the arm held where it is)."""
        self.emulator.acknowledge_errors()

    # -- what the link asks --------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return self.emulator.time

    @property
    def measurement(self) -> Measurement:
        """The core's FRI 1.x-shaped measurement (its report fields)."""
        return self.emulator.measurement

    @property
    def quality(self) -> ConnectionQuality:
        return _QUALITY[self.emulator.link.quality]

    @property
    def last_stop_reason(self) -> str:
        return self.emulator.last_stop_reason

    def step(self, command: CommandMessage | None, answer_latency_s: float | None, record: bool = True) -> None:
        """One send period: ``command`` answers the last monitoring message (``None``: no answer in time)."""
        emu = self.emulator
        if not record:  # the UDP link's realtime path: the answer's fate is reported by record_answer
            emu.step(None, None, record=False)
            self._advance()
            return
        hal = self._map(command) if command is not None else None
        emu.step(hal, answer_latency_s if hal is not None else None)
        if hal is not None and emu.link.consecutive_misses == 0:
            self.reflected = command.sequence_counter
        self._advance()

    def record_answer(self, answer_latency_s: float | None, command: CommandMessage | None = None) -> bool:
        """The realtime link's late answer (arrived within the period, after its physics had started)."""
        hal = self._map(command) if command is not None else None
        in_time = self.emulator.record_answer(answer_latency_s, hal)
        if in_time and command is not None:
            self.reflected = command.sequence_counter
        return in_time

    def monitoring_message(self, sequence_counter: int) -> MonitoringMessage:
        """The monitoring message of the current state (the one object, rewritten)."""
        m, emu = self.message, self.emulator
        msr = emu.measurement
        m.sequence_counter = sequence_counter % SEQUENCE_MODULO
        m.reflected_sequence_counter = self.reflected
        powered = emu.power != 0
        commanding = self.state >= SessionState.COMMANDING_WAIT
        present = _MONITOR_FIELDS | (_OVERLAY_FIELDS if commanding else 0)
        m.present = mm.with_parents(present)
        m.number_of_joints = N_JOINTS
        m.safety_state = SafetyState.NORMAL_OPERATION if powered else SafetyState.SAFETY_STOP_LEVEL_0
        m.drive_state = _DRIVES_ON if powered else _DRIVES_OFF
        m.operation_mode = OperationMode.AUTOMATIC_MODE
        m.control_mode = _CONTROL[self.mode] if commanding else ControlMode.POSITION_CONTROLMODE
        m.measured_joint_position[:] = msr.msr_jnt_pos
        m.measured_torque[:] = msr.msr_jnt_trq
        ipo = msr.mirrored_jnt_pos(m.ipo_joint_position)  # the interpolator's set-point
        m.commanded_joint_position[:] = ipo
        if self.state == SessionState.COMMANDING_ACTIVE and self.mode == ClientCommandMode.TORQUE:
            m.commanded_torque[:] = self._hal.add_jnt_trq
        else:
            m.commanded_torque[:] = 0.0
        m.external_torque[:] = msr.est_ext_jnt_trq
        t_ns = round((self.epoch_s + emu.time) * 1e9)
        m.timestamp_sec, m.timestamp_nanosec = divmod(t_ns, 1_000_000_000)
        m.session_state = int(self.state)
        m.quality = int(self.quality)
        m.send_period_ms = self.send_period_ms
        m.receive_multiplier = 1
        m.client_command_mode = int(self.mode)
        m.overlay_type = OverlayType.JOINT
        m.tracking_performance = 1.0 if self.state == SessionState.COMMANDING_ACTIVE else 0.0
        return m

    def report(self) -> dict:
        return {"session_state": self.state.name, "quality": self.quality.name, "command_mode": self.mode.name,
                "counters": dict(self.counters), "overlay_errors": list(self._app.errors)}

    # -- internals ------------------------------------------------------------------------------------
    def _has_mode_fields(self, c: CommandMessage) -> bool:
        need = mm.C_JOINT_POSITION | (mm.C_JOINT_TORQUE if self.mode == ClientCommandMode.TORQUE else 0)
        return c.present & need == need

    def _map(self, c: CommandMessage) -> Command:
        """The core's command for the client's answer (checked against the session state it answers)."""
        hal, state = self._hal, self.state
        ok = self._has_mode_fields(c)
        if state >= SessionState.COMMANDING_WAIT:
            self._answer_ok = ok
            if not ok:
                self.counters["missing_mode_fields"] += 1
        if state == SessionState.COMMANDING_ACTIVE:
            if not ok:  # the controller refuses the command: the overlay ends (before the period's physics)
                self._end_overlay("command without the fields of " + self.mode.name)
                self._hal_hold(hal)
                return hal
            hal.jnt_pos[:] = c.joint_position
            if self.mode == ClientCommandMode.TORQUE:
                hal.flags = TORQUE_MODE_FLAGS
                hal.add_jnt_trq[:] = c.joint_torque
                hal.jnt_stiffness[:] = self._stiffness
                hal.jnt_damping[:] = self._damping
            else:
                hal.flags = CmdFlags.JNTPOS
                hal.add_jnt_trq[:] = 0.0
        else:
            self._hal_hold(hal)
        hal.send_seq = c.sequence_counter & 0xFFFF
        return hal

    def _hal_hold(self, hal: Command) -> None:
        """Outside commanding the core ignores the values (monitor mode holds); keep them harmless."""
        hal.flags = CmdFlags.JNTPOS
        self.emulator.measurement.mirrored_jnt_pos(hal.jnt_pos)
        hal.add_jnt_trq[:] = 0.0

    def _set_state(self, s: SessionState) -> None:
        if s != self.state:
            self.state = s
            self.counters["session_transitions"] += 1

    def _monitoring_state(self) -> SessionState:
        return SessionState.MONITORING_READY if self.quality >= ConnectionQuality.GOOD else SessionState.MONITORING_WAIT

    def _end_overlay(self, reason: str) -> None:
        """The overlay motion ends (with ``reason`` as its error): the core leaves command mode (hold)."""
        if self.state < SessionState.COMMANDING_WAIT:
            return
        self.counters["overlay_errors"] += 1
        errors = self._app.errors
        errors.append(f"t={self.emulator.time:.3f}s: {reason}")
        del errors[:-20]
        self.emulator.fri_stop()
        self._app.armed = self.app.restart_overlay
        self._app.delay_s = self.app.restart_delay_s
        self._app.ready_time = 0.0
        self._set_state(self._monitoring_state())

    def _advance(self) -> None:
        """After the period's physics: the session and the application move on."""
        emu, app, st = self.emulator, self.app, self._app
        T = self.period
        if self.state == SessionState.IDLE:
            return
        if self.state == SessionState.COMMANDING_ACTIVE:
            if emu.state != _CMD_STATE:  # the core stopped by itself: quality, bad command, limit
                self._end_overlay(emu.last_stop_reason or "left command mode")
            elif self.quality == ConnectionQuality.POOR:
                self._end_overlay("quality POOR")
            return
        if self.state == SessionState.COMMANDING_WAIT:
            st.wait_time += T
            if self.quality >= ConnectionQuality.GOOD and self._answer_ok and emu.link.consecutive_misses == 0:
                st.good_time += T
            else:
                st.good_time = 0.0
            if st.good_time >= app.start_hold_s - 1e-9:
                emu.set_strategy(self.strategy)
                emu.fri_start()
                if emu.state == _CMD_STATE:
                    self.counters["overlays_active"] += 1
                    self._set_state(SessionState.COMMANDING_ACTIVE)
                    return
            if st.wait_time >= app.wait_timeout_s - 1e-9:
                self._end_overlay("COMMANDING_WAIT timed out")
            return
        self._set_state(self._monitoring_state())
        if self.state == SessionState.MONITORING_READY and st.armed and emu.power != 0:
            st.ready_time += T
            if st.ready_time >= st.delay_s - 1e-9:  # the application starts its overlay motion
                st.armed = False
                st.wait_time = st.good_time = 0.0
                self._answer_ok = False
                self.counters["overlays_started"] += 1
                self._set_state(SessionState.COMMANDING_WAIT)
        else:
            st.ready_time = 0.0
