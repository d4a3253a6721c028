"""The emulated KUKA LWR 4 behind FRI 1.x: the KRC side, one sample period at a time.

:class:`LwrEmulator` plays the robot controller. Each call of :meth:`LwrEmulator.step` is one FRI
sample period [t_k, t_k+1]: the given ``command`` answers the current measurement MSR_k (the one
in :attr:`LwrEmulator.measurement`) and is applied during the whole period; the method returns
MSR_k+1. ``command=None`` means the answer was lost (or arrived later than one period): the KRC
bridges the period with the previous command (held, not extrapolated) and counts a miss.
``answer_latency_s`` is the time from sending MSR_k to receiving the answer; > period = miss.

Per period, in this order:
1. FRI statistics/quality (:mod:`anycontact.hal.sim.fri_timing`) from the answer's latency;
2. quality UNACCEPTABLE in command mode → fall back to monitor mode, controlled stop;
3. in command mode, a bad command (non-finite, out of range, flags changed) → monitor mode,
   controlled stop, ``robot.error`` |= ERR_BAD_COMMAND;
4. the KRL program (:mod:`anycontact.hal.sim.krl_program`) reads the command's ``krl.int`` (mode requests);
5. the joint or Cartesian controller (:mod:`anycontact.hal.sim.setpoints`,
   :mod:`anycontact.hal.sim.torque_loop`) gets the period's targets, the virtual human
   (:mod:`anycontact.hal.sim.human`) its contacts, and the integrator
   (:mod:`anycontact.hal.sim.integrators`: compiled by default, or the MuJoCo reference loop)
   advances ``period/physics_dt`` physics steps with the torque loop at its rate (every step by
   default) and the human's forces re-evaluated at ``human_rate_hz``;
6. safety (:mod:`anycontact.hal.sim.safety`): a measured position / velocity / joint-torque limit
   violation → brake stop;
7. MSR_k+1 is assembled (:mod:`anycontact.hal.sim.krc_measurement`).

With the compiled integrator, a period in command mode with a joint strategy (10, 30) runs steps 1-7
in one compiled call (:mod:`anycontact.hal.sim.command_period`: same kernels, same order, bit-identical
results) and returns to the step-by-step code above only where something must be decided (a missed
answer, quality fall back, a refused command, a KRL request, a limit violation): every Python-level call
costs several times its warm cost right after a real-time sleep. The virtual human's contacts are updated
at the period's start (they read only the arm's state and the time).

Stops (documented behaviour of the emulator, modelled on the real arm's STOP categories):
* controlled stop (quality fall back, bad command, friStop): monitor mode, the arm holds its
  current position with the stiff joint position controller (drives stay on), ``cmdJntPos`` :=
  current msrJntPos, offset := 0, so a remote that mirrors stays consistent.
* brake stop (limit violation): monitor mode, drives off (``power`` = 0), τ_m = 0 and the rotor
  brakes closed (:meth:`ElasticArm.set_brake`): the links settle on the joint springs. Command
  mode can be requested again only after :meth:`LwrEmulator.acknowledge_errors` (the operator's
  acknowledgement on the KCP).

State OFF: after the KRL program's friClose the emulator keeps integrating and still returns
measurements (state OFF, quality as last computed) so that an in-process caller can go on; a real
KRC sends nothing then (``hal/sim/krc_udp.py`` sends them on as they are).
:meth:`reset` restarts the program (friOpen).

Strategies: 10 (joint position), 20 (Cartesian impedance) and 30 (joint impedance), switched
only in monitor mode through the KRL program; the measurement's fields are documented in
:mod:`anycontact.hal.sim.krc_measurement`, the parts of this class in the modules named above.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from anycontact.common.array_table import AddressTable
from anycontact.common.robot_params import RobotParams, load_robot_params
from anycontact.hal.interface import (
    IDENTITY_FRAME,
    STRATEGY_CONTROL,
    Command,
    FriQuality,
    FriState,
    Measurement,
    RobotControl,
    Strategy,
)
from anycontact.hal.krl_channel import KrlPhase
from anycontact.hal.sim import command_period as cp
from anycontact.hal.sim.command_check import CommandCheck
from anycontact.hal.sim.config import EmulatorConfig
from anycontact.hal.sim.fri_timing import FriLinkStatistics
from anycontact.hal.sim.human import PLACED_NEW_DIRECTION, ActiveContact, Scenario, VirtualHuman, load_scenario
from anycontact.hal.sim.integrators import CompiledIntegrator, ReferenceIntegrator
from anycontact.hal.sim.krc_measurement import MeasurementBuilder
from anycontact.hal.sim.krl_program import KrlProgram
from anycontact.hal.sim.physics import ElasticArm, physics_params
from anycontact.hal.sim.safety import (
    ERR_BAD_COMMAND,
    ERR_POSITION_LIMIT,
    ERR_QUALITY,
    ERR_TORQUE_LIMIT,
    ERR_VELOCITY_LIMIT,
    LimitMonitor,
)
from anycontact.hal.sim.setpoints import KrcSetpoints
from anycontact.hal.sim.torque_loop import KrcTorqueControl
from anycontact.hal.sim.truth import ContactTruth, GroundTruth, GroundTruthProbe

__all__ = [
    "ERR_BAD_COMMAND",
    "ERR_POSITION_LIMIT",
    "ERR_QUALITY",
    "ERR_TORQUE_LIMIT",
    "ERR_VELOCITY_LIMIT",
    "POWER_ALL",
    "ContactTruth",
    "EmulatorConfig",
    "GroundTruth",
    "LwrEmulator",
]

POWER_ALL = 0x7F
_CARTESIAN = int(Strategy.CARTESIAN_IMPEDANCE)
_POSITION = int(Strategy.JOINT_POSITION)
_CONTROL = {int(s): c for s, c in STRATEGY_CONTROL.items()}
# enum members as module constants: an Enum class attribute lookup costs ~0.3 us, several per period
_CMD, _UNACCEPTABLE, _OK, _OTHER = FriState.CMD, FriQuality.UNACCEPTABLE, FriQuality.OK, RobotControl.OTHER
_PHASE_COMMAND = KrlPhase.COMMAND
_PHASE_COMMAND_INT = int(KrlPhase.COMMAND)
_NOT_RUN = -1  # LwrEmulator.step: the compiled command period was not called (or returned before recording)


class LwrEmulator:
    """The emulated KRC + arm. Not thread-safe: one owner calls :meth:`step`."""

    def __init__(self, config: EmulatorConfig | None = None, params: RobotParams | None = None) -> None:
        self.config = cfg = config or EmulatorConfig()
        cfg.validate()
        self.params = p = params or load_robot_params(cfg.robot)
        cfg.validate(p.n)
        self.n = n = p.n
        self.period = float(cfg.period_s)
        # the KRC clock in whole ns when the period is a whole number of ns: N / 1e9 is the double
        # round(t + period, 9) gives (checked for 1e6-4e6 periods of 1..100 ms) without the
        # string-based round() (~9 µs right after a real-time sleep, 1 µs warm)
        self._period_ns = round(self.period * 1e9)
        self._whole_ns = abs(self.period * 1e9 - self._period_ns) < 1e-6
        self.n_sub = round(cfg.period_s / cfg.physics_dt)
        loop_hz = p.torque_loop_rate_hz if cfg.torque_loop_hz is None else cfg.torque_loop_hz
        self.loop_decimation = max(1, round(1.0 / (loop_hz * cfg.physics_dt)))  # physics steps per tick
        if self.n_sub % self.loop_decimation or loop_hz < 1000.0 - 1e-9:
            raise ValueError("torque_loop_hz must be >= 1 kHz and divide the period into whole physics steps")
        self.mass_scale = self._mass_scale(cfg, n)
        observer_hz = p.friction_observer_hz if cfg.friction_observer_hz is None else cfg.friction_observer_hz
        self.arm = ElasticArm(
            p,
            physics_params(p, self.mass_scale, cfg.friction_scale),
            dt=cfg.physics_dt,
            friction_observer_hz=observer_hz,
            torque_derivative_gain=cfg.torque_derivative_gain,
            human=True,
        )
        self.controller = KrcTorqueControl(self.arm)
        self.controller.tick_dt = cfg.physics_dt * self.loop_decimation
        self._n_ticks = self.n_sub // self.loop_decimation
        tick_dt = cfg.physics_dt * self.loop_decimation
        self.human_decimation = max(1, min(self._n_ticks, round(1.0 / (cfg.human_rate_hz * tick_dt))))
        self.link = FriLinkStatistics(self.period, cfg.quality)
        self.program = KrlProgram(
            self.period, cfg.start_quality_hold_s, cfg.krl_wait_timeout_s, initial_strategy=cfg.initial_strategy
        )
        self.scenario: Scenario | None = load_scenario(cfg.scenario) if cfg.scenario else None
        self.human = VirtualHuman(self.scenario, p, self.arm, visual=cfg.human_visual)
        kind = CompiledIntegrator if cfg.integrator == "compiled" else ReferenceIntegrator
        self.integrator = kind(self.arm, self.controller, self.human, self.loop_decimation, self.human_decimation)
        self.truth = GroundTruthProbe(self.arm, self.human, self.mass_scale)
        self.checker = CommandCheck(p, self.period)
        self.limits = LimitMonitor(p)
        self.setpoints = KrcSetpoints(p, cfg, self.controller, self._n_ticks)
        # sensors
        enc_res = p.encoder_resolution if cfg.encoder_resolution is None else cfg.encoder_resolution
        enc_noise = p.encoder_noise_std if cfg.encoder_noise_std is None else cfg.encoder_noise_std
        trq_noise = p.torque_noise_std if cfg.torque_noise_std is None else cfg.torque_noise_std
        trq_bias = np.array(p.torque_bias if cfg.torque_bias is None else cfg.torque_bias, dtype=float)
        self.controller.set_sensor_bias(trq_bias)
        self.builder = MeasurementBuilder(p, self.period, cfg.est_ext_gain, (enc_res, enc_noise, trq_noise, trq_bias))
        self._msr = Measurement()
        self._spare: Measurement | None = None  # the back buffer (double_buffer_measurements)
        # the compiled command period (hal/sim/command_period.py): with the compiled integrator only; the
        # address tables of the measurement objects written (swapped with them) and of the last answer
        self._compiled_period = isinstance(self.integrator, CompiledIntegrator)
        self._msr_tab: np.ndarray | None = cp.message_table(self._msr).table
        self._spare_tab: np.ndarray | None = None
        self._src: tuple | None = None  # (answer's float block, KRL ints, KRL reals, its table)
        self._identity = IDENTITY_FRAME.copy()
        self._main_tab: AddressTable | None = None  # built by reset (the last command is new there)
        # the compiled call's hand-placement arguments when it places no hand: (place, table, point, body, ids)
        self._no_touching = (False, np.zeros((8, 5), dtype=np.int64), np.zeros(3), 0)
        # the compiled call's constants, in CI_* order (ticks, FRI window, COMMAND phase, hand, forearm)
        self._period_consts_i = np.array([self._n_ticks, self.link.window, _PHASE_COMMAND_INT, *self.human.mocap_ids],
                                         dtype=np.int64)  # fmt: skip
        self._period_consts_f = np.array([self.period])
        self._last_cmd = Command()
        self.builder.set_limits(self.limits.lo, self.limits.hi)
        self._m_diag = np.zeros(n)
        arm, sp = self.arm, self.setpoints
        self.builder.bind(arm.q, arm.qd, arm.tau_J, arm.tau_m_applied, sp.cmd_jnt_pos, self._m_diag, sp.cmd_jnt_pos,
                          sp.offset)  # fmt: skip
        self.reset()
        if self._compiled_period:  # load it now (numba's cache), not in the first command-mode period
            self._load_command_period()

    # -- construction helpers ------------------------------------------------------------------
    @staticmethod
    def _mass_scale(cfg: EmulatorConfig, n: int) -> np.ndarray | None:
        if cfg.mass_scale is not None:
            return np.asarray(cfg.mass_scale, dtype=float)
        if cfg.mass_mismatch_std > 0.0:
            rng = np.random.default_rng([int(cfg.seed), 0x6D617373])  # own stream: "mass"
            return np.clip(rng.normal(1.0, cfg.mass_mismatch_std, n), 0.5, 1.5)
        return None

    # -- public API ----------------------------------------------------------------------------
    def reset(self) -> Measurement:
        """Back to t = 0: arm at rest at q0 (springs preloaded), KRL program started (MON)."""
        cfg = self.config
        self.rng = np.random.default_rng([int(cfg.seed), 0x6E6F6973])  # "nois"
        q0 = np.array(self.params.home_q if cfg.q0 is None else cfg.q0, dtype=float)
        self.arm.set_state(q0)
        self._external_on = True  # whether xfrc_applied may hold human forces (cleared after the first period)
        self.integrator.reset()
        self.controller.reset_observer()
        self.human.reset()
        self.time = 0.0
        self._time_ns = 0
        self._seq = 0
        self._refl = 0
        self.state = FriState.OFF
        self.strategy = int(cfg.initial_strategy)
        self.power = POWER_ALL
        self.error = 0
        self.checker.start()
        self._pending_stop = ""  # a bad command adopted after its period's physics (record_answer)
        self._adopted = False  # _last_cmd came through record_answer and was not ticked yet
        self.setpoints.reset(q0)
        self._last_cmd = Command()
        self._last_cmd.jnt_pos[:] = q0
        # the per-period command kernels read the last command through address tables (one array argument)
        self.setpoints.bind(self._last_cmd.floats, self._m_diag)
        self.checker.bind(self._last_cmd.floats, self.setpoints.q_target)
        last, link = self._last_cmd, self.link
        self._main_tab = cp.main_table((self.checker.table, self.setpoints.table, self.builder.end_table, last.floats,
                                        last.krl.int, last.krl.real, self._identity, self.builder.bank_row,
                                        link.state_f, link.state_i, link.bounds, self._period_consts_i,
                                        self._period_consts_f))
        self.link.reset()
        self.program.reset()
        self.counters = {"misses": 0, "late": 0, "bad_commands": 0, "quality_fallbacks": 0, "limit_stops": 0}
        self.last_stop_reason = ""
        if cfg.auto_open:
            self.program.start(self)
        self.builder.reset()
        self._fill_measurement()
        return self._msr

    @property
    def measurement(self) -> Measurement:
        """The current measurement MSR_k (reused object: copy it to keep it; with
        :meth:`double_buffer_measurements` it stays intact during the next :meth:`step`)."""
        return self._msr

    def double_buffer_measurements(self) -> None:
        """From now on each period's measurement is written into the other of two objects, so the one
        handed out last (MSR_k) stays intact while :meth:`step` computes MSR_k+1 and is overwritten
        only by the step after: a caller that reads MSR_k while the next period is computed needs
        no copy of it (the real-time :class:`~anycontact.hal.sim.backend.SimBackend`). Every field is
        written every period, so both objects are complete measurements."""
        if self._spare is None:
            self._spare = Measurement()
            self._spare.copy_from(self._msr)
            self._spare_tab = cp.message_table(self._spare).table

    def step(self, command: Command | None, answer_latency_s: float | None, record: bool = True) -> Measurement:
        """One sample period: apply ``command`` (the answer to MSR_k) and return MSR_k+1.

        ``record=False`` (with ``command=None``): the period is bridged but the answer's fate is
        not known yet: the caller reports it with :meth:`record_answer` before sending MSR_k+1
        (the UDP KRC, whose physics had to start before an answer that may still arrive in time)."""
        if not record and command is not None:
            raise ValueError("step(record=False) bridges the period: command must be None")
        # the virtual human's contacts and visuals for the period: they read only the arm's state and the
        # time, which nothing before the physics changes, so they come first (the compiled command
        # period needs them before its physics; it also places the hand when it stays on its contact)
        touching = self.human.update(self.time, self._compiled_period)
        code = _NOT_RUN
        if (record and command is not None and self._compiled_period and self.state == _CMD
                and self.strategy != _CARTESIAN and self.program.phase == _PHASE_COMMAND
                and not self._pending_stop):  # fmt: skip
            code = self._command_period(command, answer_latency_s, touching)
            if code == cp.DONE or code == cp.LIMIT:
                return self._msr
        if code != _NOT_RUN:  # the compiled call recorded the answer (and copied it if it was in time)
            in_time = code != cp.MISSED
        elif record:
            in_time = self.link.record(None if command is None else answer_latency_s)
        else:
            in_time = False
        if not in_time and record:
            self.counters["misses"] += 1
            if command is not None:
                self.counters["late"] += 1
        cmd = self._last_cmd
        if in_time:
            self._refl = int(command.send_seq) & 0xFFFF
            if code == _NOT_RUN:
                cmd.copy_from(command)
        if touching is not None:  # the compiled command period did not get to its physics
            self.human.place_touching(touching)
        # 2. quality fall back (and a bad command that came after its period's physics had started)
        if self._pending_stop:
            reason, self._pending_stop = self._pending_stop, ""
            if self.state == _CMD:
                self._controlled_stop(ERR_BAD_COMMAND, reason)
        if self.state == _CMD and self.link.quality == _UNACCEPTABLE:
            self.counters["quality_fallbacks"] += 1
            self._controlled_stop(ERR_QUALITY, "quality unacceptable")
        # 3. bad command
        if self.state == _CMD and in_time:
            reason = self._check(cmd)
            if reason:
                self.counters["bad_commands"] += 1
                self._controlled_stop(ERR_BAD_COMMAND, reason)
        # 4. KRL program (a command adopted by record_answer counts as received, once)
        state_before = self.state
        received = in_time or self._adopted
        self._adopted = False
        self.program.tick(self, cmd.krl.int if received else None)
        # 5. targets and physics
        if self.state == _CMD and state_before == _CMD:
            self.setpoints.from_command(cmd, self.strategy, self._m_diag, self._msr.msr_jnt_pos)
        else:
            self.setpoints.hold(self._m_diag)
        self._integrate()
        self._advance_clock()
        # 6. safety (in the measurement's compiled call) and 7. MSR_k+1
        self._fill_measurement(check_limits=not self.arm.braked)
        return self._msr

    def record_answer(self, answer_latency_s: float | None, command: Command | None = None) -> bool:
        """Account the answer of a period stepped with ``record=False``.

        Its latency (``None`` = none came within the period) enters FRI's statistics and quality,
        and MSR_k+1's quality/statistics fields are refreshed. An answer in time here arrived
        within the period but after its physics had started: like a real KRC, which takes a
        command at its next internal tick, the emulator adopts it (if it passes the bad-command
        check) as the command that bridges the next period should that period's own answer be
        missing too; a newer answer in time replaces it. Quality consequences (fall back) and a
        bad late command's controlled stop act at the next :meth:`step`."""
        in_time = self.link.record(answer_latency_s)
        if not in_time:
            self.counters["misses"] += 1
        elif command is not None:
            reason = self._check(command) if self.state == _CMD else ""
            if reason:
                self.counters["bad_commands"] += 1
                self._pending_stop = reason
            else:
                self._last_cmd.copy_from(command)
                self._refl = int(command.send_seq) & 0xFFFF
                self._adopted = True  # its KRL ints reach the program at the next step
        m = self._msr
        m.quality = self.link.quality
        m.stats.copy_from(self.link.stats)
        m.warning = 1 if self.link.quality < _OK else 0
        return in_time

    def ground_truth(self) -> GroundTruth:
        """The true state and contacts at the end of the last period (fresh copies; never changes the run)."""
        return self.truth.read(self.time, self.state)

    def acknowledge_errors(self) -> None:
        """The operator acknowledges a brake stop: drives on, hold at the current position."""
        if self.arm.braked:
            self.arm.set_brake(False)
            self.controller.reset_observer()
        self.power = POWER_ALL
        self.error = 0
        self._hold_here()

    def clamp_links(self, on: bool) -> None:
        """Test-bench clamp: hold every link rigidly where it is (True) or release it (False).

        Models the arm fixed in a rigid fixture; the drives, torque loop and sensors keep working,
        so e.g. the torque loop's tracking at rest can be measured. The clamp's reaction torques
        are not part of ``GroundTruth.tau_ext``.
        """
        self.arm.clamp_links(on)

    def set_scenario(self, scenario: Scenario | str | None) -> None:
        """Replace the virtual human's scenario (times are KRC times)."""
        sc = load_scenario(scenario) if isinstance(scenario, (str, Path)) else scenario
        self.scenario = sc
        self.human.scenario = sc or Scenario(name="none")
        self.human.reset()

    # -- FriInterface for the KRL program --------------------------------------------------------
    @property
    def fri_state(self) -> FriState:
        return self.state

    @property
    def fri_quality(self) -> FriQuality:
        return self.link.quality

    def fri_open(self) -> None:
        if self.state == FriState.OFF:
            self.link.reset()
            self.state = FriState.MON

    def fri_start(self) -> None:
        """MON → CMD; refused with drives off or quality below BAD (FRI's rule)."""
        if self.state != FriState.MON or self.power == 0 or self.link.quality < FriQuality.BAD:
            return
        self.state = FriState.CMD
        self.error = 0
        self.checker.start()
        # the setpoint starts where the arm is held (the remote mirrors cmdJntPos + offset)
        self.setpoints.start()

    def fri_stop(self) -> None:
        if self.state == FriState.CMD:
            self.state = FriState.MON
            self._hold_here()

    def fri_close(self) -> None:
        self.fri_stop()
        self.state = FriState.OFF

    def set_strategy(self, strategy: int) -> None:
        if self.state == FriState.CMD:
            raise RuntimeError("strategy changes are only allowed in monitor mode")
        self.strategy = int(strategy)

    # -- internals -------------------------------------------------------------------------------
    def _check(self, cmd: Command) -> str:
        sp = self.setpoints
        return self.checker.check(cmd, self.strategy, sp.q_target, sp.cart_target)

    def _hold_here(self) -> None:
        """Controlled stop: hold the current measured position (cmdJntPos := q, offset := 0)."""
        self.setpoints.hold_at(self.arm.q)
        self._last_cmd.jnt_pos[:] = self.arm.q

    def _controlled_stop(self, err: int, reason: str) -> None:
        self.error |= err
        self.last_stop_reason = reason
        if self.state == FriState.CMD:
            self.state = FriState.MON
        self._hold_here()

    def _brake_stop(self, err: int, reason: str) -> None:
        self.error |= err
        self.last_stop_reason = reason
        self.counters["limit_stops"] += 1
        if self.state == FriState.CMD:
            self.state = FriState.MON
        self.power = 0
        self.arm.set_brake(True)
        self._hold_here()

    def _integrate(self) -> None:
        """One period of physics, torque loop and human forces (:mod:`anycontact.hal.sim.integrators`; the
        human's contacts were updated at the step's start)."""
        self.integrator.integrate(self.time, self._n_ticks)  # leaves arm.tau_J at the period's end
        self._external_forces_done()

    def _external_forces_done(self) -> None:
        if self.human.active:
            self._external_on = True
        elif self._external_on:  # the last contact retired: clear its forces once, not every period
            self.arm.clear_external()
            self._external_on = False

    def _advance_clock(self) -> None:
        if self._whole_ns:
            self._time_ns += self._period_ns
            self.time = self._time_ns / 1e9
        else:
            self.time = round(self.time + self.period, 9)
        self._seq = (self._seq + 1) & 0xFFFF

    def _load_command_period(self) -> None:
        """Call :func:`~anycontact.hal.sim.command_period.command_period_at` once with the argument types of
        the real calls and the emulator's own command as the answer, missed: it records the miss and stops,
        and the FRI statistics' state is put back as it was."""
        link = self.link
        saved = link.state_f.copy(), link.state_i.copy()
        last = cp.message_table(self._last_cmd).table
        cp.command_period_at(self._main_tab.table, self.integrator.prepare()[0], last, self._msr_tab, True, 0, -1, 0, 0,
                             0.0, 0.0, False, False, False, *self._no_touching, math.nan)  # fmt: skip
        link.state_f[:], link.state_i[:] = saved
        link.sync()

    def _command_period(self, command: Command, latency: float | None, touching: ActiveContact | None) -> int:
        """Steps 1-7 of the period in one compiled call (:mod:`anycontact.hal.sim.command_period`); the
        caller has checked the rest of the fast path's conditions (command mode, a joint strategy, the
        program in COMMAND, no pending stop). Returns DONE or LIMIT when the period is complete; otherwise
        :meth:`step` goes on from where the call stopped: _NOT_RUN (nothing done), MISSED (recorded, not
        in time), FALLBACK / REFUSED / NEW_REQUEST (recorded and copied; the hand not placed on
        ``touching``, the contact whose placement the human deferred)."""
        flags = int(command.flags)
        krl = command.krl
        src = self._src
        if src is None or command.floats is not src[0] or krl.int is not src[1] or krl.real is not src[2]:
            try:
                src = self._src = (command.floats, krl.int, krl.real, cp.message_table(command).table)
            except ValueError:  # not the interface's arrays: the step-by-step path copies what it can
                self._src = None
                return _NOT_RUN
        if flags != self.checker.latched or self.rng is not self.builder.bank_rng:
            return _NOT_RUN
        arm = self.arm
        period_tab, contact = self.integrator.prepare()
        if self._whole_ns:
            t_next = (self._time_ns + self._period_ns) / 1e9
        else:
            t_next = round(self.time + self.period, 9)
        dst = self._msr_tab if self._spare is None else self._spare_tab
        prog = self.program
        if touching is None:
            place, vis, point, body = self._no_touching
        else:
            place, vis, point, body = True, touching.visual_table, touching.point_world, touching.body
        args = (self._main_tab.table, period_tab, src[3], dst, self.strategy == _POSITION, flags, prog.ack_counter,
                prog.strategy, int(prog.error), self.time, t_next, arm.braked, arm.clamped, contact, place, vis, point,
                body, math.nan if latency is None else float(latency))  # fmt: skip
        code, moved, view = cp.command_period_at(*args)
        if code == cp.NEED_NOISE:
            self.builder.refill(self.rng)
            code, moved, view = cp.command_period_at(*args)
        self.link.adopt(view)
        if code == cp.MISSED:
            return code
        cmd = self._last_cmd
        cmd.send_seq, cmd.refl_seq, cmd.flags, cmd.krl.bool_bits = (command.send_seq, command.refl_seq, command.flags,
                                                                   krl.bool_bits)  # fmt: skip
        if code != cp.DONE and code != cp.LIMIT:
            return code
        self._refl = int(command.send_seq) & 0xFFFF
        if moved == PLACED_NEW_DIRECTION:
            self.human.touching_placed(touching, moved)
        self.controller.joint_targets_written(self._n_ticks)
        if touching is not None or self.human.active:  # _external_forces_done, inline
            self._external_on = True
        elif self._external_on:
            self._external_forces_done()
        if self._whole_ns:  # the clock to MSR_k+1 (_advance_clock with the time computed above)
            self._time_ns += self._period_ns
        self.time = t_next
        self._seq = (self._seq + 1) & 0xFFFF
        if self._spare is not None:
            self._msr, self._spare = self._spare, self._msr
            self._msr_tab, self._spare_tab = self._spare_tab, self._msr_tab
        if code == cp.LIMIT:
            self._complete_measurement(True)
        else:
            self._interface_fields(self._msr)  # the KRL outputs were written by the compiled call
        return code

    def _fill_measurement(self, check_limits: bool = False) -> None:
        """MSR_k+1; with ``check_limits`` the limit monitor checks the true state first (in the same
        compiled call) and a violation brake-stops the arm before the measurement is taken."""
        if self._spare is not None:  # write MSR_k+1 into the back buffer; MSR_k stays as it was handed out
            self._msr, self._spare = self._spare, self._msr
            self._msr_tab, self._spare_tab = self._spare_tab, self._msr_tab
        self._complete_measurement(check_limits)

    def _complete_measurement(self, check_limits: bool) -> None:
        """:meth:`_fill_measurement` after the buffer swap."""
        m = self._msr
        if not self._measure(m, check_limits):
            arm = self.arm
            err, reason = self.limits.check(arm.q, arm.qd, arm.tau_J)  # which limit (the slow path)
            self._brake_stop(err, reason)
            self._measure(m, False)
        self._interface_fields(m)
        self.program.write_outputs(m.krl.int)  # the ints and reals were zeroed by _measure

    def _interface_fields(self, m: Measurement) -> None:
        """The measurement's interface fields (FRI state, quality, statistics, ...) but the KRL outputs."""
        link = self.link
        m.send_seq = self._seq
        m.refl_seq = self._refl
        m.timestamp = self.time
        m.state = self.state
        m.quality = link.quality
        m.desired_msr_sample_time = self.period
        m.desired_cmd_sample_time = self.period
        m.safety_limits = 0.0
        m.stats.copy_from(link.stats)
        m.power = self.power
        m.control = _CONTROL.get(self.strategy, _OTHER) if self.power else _OTHER
        m.error = self.error
        m.warning = 1 if link.quality < _OK else 0
        m.krl.bool_bits = 0
        m.recv_ns = 0

    def _measure(self, m: Measurement, check_limits: bool) -> bool:
        """The measurement's physical and commanded fields (:meth:`MeasurementBuilder.measure`); False
        (nothing measured) when ``check_limits`` and the true state violates a limit."""
        cart = self.setpoints.cart_offset if self.state == _CMD and self.strategy == _CARTESIAN else None
        return self.builder.measure(m, self.time, self.rng, cart, check_limits)


def compile_kernels() -> None:
    """Compile (or load from numba's cache) every compiled function the emulator uses, e.g. at setup:
    a first compilation takes about a minute on a 2-core machine."""
    global _KERNELS_LOADED
    if _KERNELS_LOADED:
        return
    emu = LwrEmulator(EmulatorConfig(scenario=None))
    emu.step(None, None)
    cmd = Command()
    cmd.jnt_pos[:] = emu.setpoints.q_target
    q_msr = emu.setpoints.q_target.copy()
    for strategy in (int(Strategy.JOINT_IMPEDANCE), int(Strategy.JOINT_POSITION), int(Strategy.CARTESIAN_IMPEDANCE)):
        emu.checker.start()
        emu.checker.check(cmd, strategy, emu.setpoints.q_target, emu.setpoints.cart_target)
        # the command path's own kernels (joint_command_targets -> joint_targets, the Cartesian law)
        emu.setpoints.from_command(cmd, strategy, np.ones(emu.n), q_msr)
    tab = cp.message_table(cmd).table  # the in-process backend's answer copy
    cp.copy_stamped_at(tab, tab, 0, 0, 0)
    _KERNELS_LOADED = True


#: set once :func:`compile_kernels` ran in this process (a real-time link calls it before its first MSR)
_KERNELS_LOADED = False
