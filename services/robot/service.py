"""The robot service: owns the HAL backend and is the clock of the whole stack.

One cycle, driven by the robot's measurements (``backend.receive``), :meth:`RobotService.cycle`:

1. measurement received (stamp ``meas_recv`` = ``Measurement.recv_ns``); ``seq += 1``; the joint
   velocity estimate updated (:mod:`anycontact.common.estimation.velocity`);
2. the command slot armed for ``seq`` (:mod:`.command_slot`), then the :class:`RobotState`
   published at once (``state_pub``, :mod:`.messages`);
3. wait for the controller's :class:`TorqueCommand` answering **this** ``seq`` until
   ``meas_recv + deadline`` (returns as soon as it arrives). Commands are validated as they
   arrive (Zenoh thread, :meth:`CommandGuard.reject_reason`): invalid ones are counted and never
   take the slot;
4. a valid command → sent; otherwise (late, missing, producer's liveliness gone, joint speed above
   the limit) → the fallback of :mod:`anycontact.common.control.command_guard` for this cycle,
   counted as a miss (:func:`.outgoing.fallback_reason`). Once the deadline has passed the slot is
   closed: a command arriving later is counted ``late`` and dropped, never sent;
5. :meth:`CommandGuard.clamp` (finite, inside every limit), ``backend.send`` (``cmd_sent``,
   :mod:`.outgoing`). With ``send_in_callback`` (default when the backend's ``send`` is cheap:
   FRI over UDP, the lock-step emulator) a valid, in-time command is clamped and sent by the Zenoh
   callback that received it, under the slot's lock, and the loop only does the bookkeeping;
6. :class:`CycleTiming` published with every hop's stamp, then mode requests (:mod:`.mode_control`)
   and, in-process simulation only, the ground truth.

Outside torque command mode (monitor mode, other strategy, drives off) the service answers at
once with the mirrored position (``cmdJntPos + cmdJntPosFriOffset``) and no torque, without
waiting for the controller (a command that happens to be there is timed, none is not a miss).
Monitor mode is requested at stop and the loop keeps answering (with the fallback) until the KRC
reports monitor mode or ``stop_timeout_s`` passes.

Configuration: :class:`anycontact.services.robot.config.RobotConfig`.
"""

from __future__ import annotations

import contextlib
import logging
import time
from typing import Any

import numpy as np
import zenoh

from anycontact.common import messages as m
from anycontact.common.control.command_guard import CommandGuard
from anycontact.common.estimation.velocity import VelocityFilter
from anycontact.common.zenoh_session import QOS_TELEMETRY
from anycontact.hal.backends import make_backend
from anycontact.hal.interface import FriState, Measurement, RobotBackend
from anycontact.services.robot.command_slot import CommandSlot
from anycontact.services.robot.config import RobotConfig
from anycontact.services.robot.messages import fri_stats_message, ground_truth_message, robot_state_message
from anycontact.services.robot.mode_control import ModeRequester, active_strategy, in_torque_mode
from anycontact.services.robot.outgoing import NOT_COMMANDING, OutgoingCommand, fallback_reason
from anycontact.services.robot.state_wire import StateWriter
from anycontact.services.robot.state_wire import warm_up as state_writer_warm_up
from anycontact.services.runtime import Service, ServiceContext

log = logging.getLogger("anycontact.robot")

_SEQ_MOD = 1 << 16  # FRI sequence counters are uint16


class RobotService(Service):
    def __init__(self, ctx: ServiceContext, backend: RobotBackend | None = None) -> None:
        super().__init__(ctx)
        self.params = ctx.robot_params()
        cfg: RobotConfig = ctx.typed_config(self.params)
        self.cfg = cfg
        self.period_s = ctx.period_s
        self.deadline_ns = cfg.deadline_ns(self.period_s)
        self.producer = cfg.producer
        self.stop_timeout_s = cfg.stop_timeout_s
        self.gt_every = cfg.publish_ground_truth
        damping, hold = cfg.joint_arrays(self.params, ctx.profile.where(self.name))
        self.guard = CommandGuard(
            self.params, self.period_s, self.producer, damping=damping, hold_stiffness=hold,
            hold_damping=cfg.hold_damping, hold_after=cfg.hold_after, hold_ramp_s=cfg.hold_ramp_s,
        )
        #: this robot session (wall clock at start [ns]): in every state, and every command must echo it
        self.epoch = time.time_ns()
        self.guard.epoch = self.epoch
        self.vel = VelocityFilter(self.period_s, cfg.qd_cutoff_hz, n=self.params.n)
        self.slot = CommandSlot(self.guard, send=self._send_from_callback)
        self.out = OutgoingCommand(self.guard, self.params.n)
        self.modes = ModeRequester(cfg.auto_command, cfg.start_guard, cfg.mode_retry_s)
        self.send_in_callback = False
        self._q_now = np.zeros(self.params.n)  # this cycle's q and qd, for a command sent from the callback
        self._qd_now = np.zeros(self.params.n)
        self._mirror = np.zeros(self.params.n)
        #: the state's payload, written from the measurement by one compiled call
        self.state_writer = StateWriter(ctx.robot, self.params.n)
        state_writer_warm_up(self.params.n)  # no cycle waits for its compilation
        #: wall and thread-CPU time of measurement -> state published (status ``span.robot_publish.*``)
        self._publish_span = self.span("robot_publish")
        self.backend = backend
        self.producer_alive = False
        self.seq = 0
        self._last_fri_seq = -1
        # counters
        self.misses = 0
        self.consecutive = 0
        self.cycles = 0
        self.commanding_cycles = 0
        self.sent_from_callback = 0
        self.receive_timeouts = 0
        self.reasons: dict[str, int] = {r: 0 for r in m.FALLBACK_REASONS if r}

    # ------------------------------------------------------------------ setup
    def setup(self) -> None:
        t = self.topics
        assert self.zs is not None
        self.pub_state = self.publisher(t.state)
        self.pub_timing = self.publisher(t.timing)
        # from inside the cycle: never block (DROP), unlike the sim bridge's ground truth (BLOCK)
        self.pub_gt = self.zs.publisher(t.ground_truth, QOS_TELEMETRY) if self.gt_every > 0 else None
        self.subscribe(t.command(self.producer), m.TorqueCommand, self.slot.offer, span="robot_command",
                       control_from=self.producer)
        self._live_sub = self.zs.liveliness_subscriber(t.alive(self.producer), self._on_liveliness, history=True)
        if self.backend is None:
            self.backend = make_backend(self.cfg.backend, self.period_s, self.ctx.profile.robot_params)
        self.backend.open()
        # the in-process emulator's held scenario: started by the launcher's barrier like the sim bridge's
        clock = getattr(self.backend, "scenario_clock", None)
        self._scenario_q = (self.zs.session.declare_queryable(t.scenario, clock.on_query)
                            if clock is not None and clock.held is not None else None)
        want = self.cfg.send_in_callback
        self.send_in_callback = bool(self.backend.send_is_cheap) if want == "auto" else bool(want)
        log.info("controller commands sent from the %s", "command callback" if self.send_in_callback else "robot loop")

    def _on_liveliness(self, sample: Any) -> None:
        self.producer_alive = sample.kind == zenoh.SampleKind.PUT

    def teardown(self) -> None:
        with contextlib.suppress(Exception):
            self._live_sub.undeclare()
        if getattr(self, "_scenario_q", None) is not None:
            with contextlib.suppress(Exception):
                self._scenario_q.undeclare()
        if self.backend is not None:
            self.backend.close()

    def extra_counters(self) -> dict[str, int]:
        out = {
            "cycles": self.cycles,
            "commanding_cycles": self.commanding_cycles,
            "sent_from_callback": self.sent_from_callback,
            "misses": self.misses,
            "late": self.slot.late,
            "invalid": self.slot.invalid,
            "future": self.slot.future,
            "duplicate": self.slot.duplicate,
            "send_errors": self.slot.send_errors,
            "receive_timeouts": self.receive_timeouts,
            "producer_alive": int(self.producer_alive),
            "mode_requests": self.modes.requests,
        }
        out.update({f"fallback_{k}": v for k, v in self.reasons.items()})
        out.update({f"reject_{k}": v for k, v in self.slot.reject_reasons.items()})
        if self.backend is not None:
            with contextlib.suppress(Exception):
                out.update({f"backend_{k}": int(v) for k, v in self.backend.faults.items()})
        return out

    # ------------------------------------------------------------------ the loop
    def loop(self) -> None:
        assert self.backend is not None
        be = self.backend
        timeout = max(0.05, 20 * self.period_s)
        stopping_since = None
        while True:
            if self.stop.is_set() and stopping_since is None:
                stopping_since = time.monotonic()
                with contextlib.suppress(Exception):
                    be.request_monitor_mode()
                log.info("stop requested: asking the KRC for monitor mode")
            meas = be.receive(timeout)
            if meas is None:
                self.receive_timeouts += 1
                if stopping_since is not None:
                    break
                continue
            self.cycle(meas, stopping=stopping_since is not None)
            if stopping_since is not None and (
                meas.state != FriState.CMD or time.monotonic() - stopping_since > self.stop_timeout_s
            ):
                log.info("stop: KRC in %s after %.0f ms%s", meas.state.name, 1e3 * (time.monotonic() - stopping_since),
                         "" if meas.state != FriState.CMD else " (still commanding: stop_timeout_s passed)")
                break

    def _periods_since_last(self, fri_seq: int) -> int:
        n = 0 if self._last_fri_seq < 0 else (fri_seq - self._last_fri_seq) % _SEQ_MOD
        self._last_fri_seq = fri_seq
        return n

    def cycle(self, meas: Measurement, stopping: bool = False) -> None:
        """One robot cycle (see the module docstring). ``meas`` is the backend's reused object."""
        w0, c0 = time.monotonic_ns(), self._publish_span.cpu_start()
        t_meas = meas.recv_ns or w0
        self.seq += 1
        self.cycles += 1
        q = meas.msr_jnt_pos
        qd = self.vel.update(q, self._periods_since_last(meas.send_seq))
        commanding = in_torque_mode(meas)
        strategy = active_strategy(meas)
        deadline = t_meas + self.deadline_ns if commanding else 0
        self._q_now[:] = q
        self._qd_now[:] = qd
        self.slot.arm(self.seq, expected=commanding, deadline_ns=deadline,
                      direct=self.send_in_callback and commanding and not stopping)
        t_pub = time.monotonic_ns()
        payload = self.state_writer.encode(meas, self.seq, self.epoch, t_meas, t_pub, qd, self.vel.cutoff_hz,
                                           self.period_s, commanding, strategy, self._mirror)
        if payload is None:  # an integer beyond int64 (never from FRI): the message Struct's encoding
            st = robot_state_message(meas, self.ctx.robot, self.seq, qd, self.vel.cutoff_hz, self.period_s,
                                     commanding, strategy, self._mirror)
            st.epoch = self.epoch
            st.stamps.meas_recv, st.stamps.state_pub = t_meas, t_pub
            payload = m.encode(st)
        self.pub_state.put(payload)
        self._publish_span.record(w0, c0)
        cmd_msg, t_cmd_recv, t_sent = self.slot.take(deadline)
        reason, level = self._compose(meas, cmd_msg, t_sent, commanding, stopping, strategy)
        if not t_sent:
            assert self.backend is not None
            t_sent = self.out.clamp_and_send(self.backend)
        self._publish_timing(m.Stamps(meas_recv=t_meas, state_pub=t_pub), meas, cmd_msg, t_cmd_recv, t_sent,
                             commanding and not stopping, reason, level)
        assert self.backend is not None
        self.modes.maybe_request(self.backend, meas, self.producer_alive, stopping)
        if self.pub_gt is not None and self.seq % self.gt_every == 0:
            self._publish_ground_truth(self.seq, meas.send_seq)

    def _compose(self, meas: Measurement, cmd_msg: m.TorqueCommand | None, t_sent: int, commanding: bool,
                 stopping: bool, strategy: int) -> tuple[str, int]:
        """Fill this cycle's command (unless the callback sent it); returns (fallback reason, level)."""
        q, qd = meas.msr_jnt_pos, self.vel.qd
        if not commanding:
            self.consecutive = 0
            self.out.mirror(strategy, self._mirror)
            return "", 0
        if stopping:  # leaving command mode: brake and hold whatever the controller says, not a miss
            self.consecutive = max(self.consecutive, 1)
            return NOT_COMMANDING, self.out.fallback(self.consecutive, q, qd)
        self.commanding_cycles += 1
        reason = fallback_reason(cmd_msg is not None, self.producer_alive, bool(t_sent), self.guard.velocity_ok(qd))
        if reason:
            self.misses += 1
            self.consecutive += 1
            self.reasons[reason] += 1
            return reason, self.out.fallback(self.consecutive, q, qd)
        if self.consecutive:
            self.guard.recovered()
        self.consecutive = 0
        assert cmd_msg is not None
        if t_sent:
            self.sent_from_callback += 1
        else:
            self.out.from_controller(cmd_msg.tau, q)
        return "", 0

    def _publish_timing(self, stamps: m.Stamps, meas: Measurement, cmd_msg: m.TorqueCommand | None,
                        t_cmd_recv: int, t_sent: int, commanding: bool, reason: str, level: int) -> None:
        """The cycle's :class:`CycleTiming` (after the send: never delays the robot); ``stamps``
        the state's (measurement received, state published)."""
        if cmd_msg is not None:
            cs = cmd_msg.stamps
            stamps.est_recv, stamps.est_pub = cs.est_recv, cs.est_pub
            stamps.ctrl_recv, stamps.cmd_pub = cs.ctrl_recv, cs.cmd_pub
            stamps.cmd_recv = t_cmd_recv
        stamps.cmd_sent = t_sent
        used_fallback = (commanding and bool(reason)) or reason == NOT_COMMANDING
        timing = m.CycleTiming(
            robot=self.ctx.robot, seq=self.seq, fri_seq=meas.send_seq, stamps=stamps,
            latency=t_sent - stamps.meas_recv, deadline=self.deadline_ns,
            deadline_met=not (commanding and bool(reason)), commanding=commanding, fallback=used_fallback,
            fallback_reason=reason if used_fallback else "", fallback_level=level, misses=self.misses,
            consecutive_misses=self.consecutive, late=self.slot.late, invalid=self.slot.invalid,
            fri_state=int(meas.state), fri_quality=int(meas.quality),
            fri_stats=fri_stats_message(meas),
        )
        with contextlib.suppress(Exception):
            self.pub_timing.put(m.encode(timing))

    def _send_from_callback(self, cmd_msg: m.TorqueCommand) -> int:
        """Called by :class:`CommandSlot` from the command's Zenoh callback, slot lock held, while
        the loop waits in ``take`` of a commanding cycle: the same checks, clamp and send as the
        loop's path, one thread wake-up earlier. 0 = not sent (the loop then uses the fallback)."""
        if not self.guard.velocity_ok(self._qd_now):
            return 0
        self.out.from_controller(cmd_msg.tau, self._q_now)
        assert self.backend is not None
        return self.out.clamp_and_send(self.backend)

    def _publish_ground_truth(self, seq: int, fri_seq: int = 0) -> None:
        """In-process sim only: the emulator's ground truth, after the send."""
        assert self.backend is not None and self.pub_gt is not None
        with contextlib.suppress(Exception):
            gt = self.backend.ground_truth()
            if gt is None:
                return
            msg = ground_truth_message(gt, self.ctx.robot, seq)
            msg.fri_seq = int(fri_seq) & 0xFFFF  # the recorder's gap accounting unwraps it
            msg.every = self.gt_every  # published every gt_every-th cycle: seq advances by it
            self.pub_gt.put(m.encode(msg))


def run(ctx: ServiceContext) -> int:
    return RobotService(ctx).run()
