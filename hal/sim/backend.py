"""``SimBackend``: the emulator in-process behind the HAL interface (:class:`anycontact.hal.interface.RobotBackend`).

Two pacings:

* ``"lockstep"`` — deterministic and as fast as the caller: :meth:`receive` returns the next
  measurement at once, computing the period with the answer given to :meth:`send` since the
  previous receive (none → a miss, bridged by the emulator). Every answer counts with the fixed
  nominal latency ``answer_latency_s``. Bit-identical for a given seed.
* ``"realtime"`` — the KRC's timing: measurement k+1 is due at the absolute deadline
  t_0 + (k+1)·T on ``time.monotonic_ns``; :meth:`receive` waits for it (sleep, then a short spin
  for the last ``SPIN_NS``, timer slack 1 µs) and returns it on time whatever the remote did. An answer's latency
  is measured from the release of its measurement to :meth:`send`; an answer later than one
  period, or none, is a miss the emulator bridges. The physics of a period is computed as soon
  as the answer arrives (or at the deadline if none came), so the release itself is only
  a clock wait. A caller that falls behind by whole periods loses those measurements (each
  such period is stepped with no answer), exactly as a remote that does not read its socket.

Mode requests (:meth:`request_command_mode` / :meth:`request_monitor_mode`) go through the KRL
integer channel (:class:`anycontact.hal.krl_channel.KrlRequester`), stamped into every command sent.
"""

from __future__ import annotations

import contextlib
import dataclasses
import time

import numpy as np

from anycontact.common import rt
from anycontact.common.robot_params import RobotParams
from anycontact.hal.interface import Command, Measurement, RobotBackend, Strategy
from anycontact.hal.krl_channel import MODE_COMMAND, MODE_MONITOR, KrlRequester
from anycontact.hal.sim.command_period import copy_stamped_at, message_table
from anycontact.hal.sim.emulator import EmulatorConfig, GroundTruth, LwrEmulator
from anycontact.hal.sim.scenario_clock import ScenarioClock

PACINGS = ("lockstep", "realtime")
#: when the virtual human's scenario starts: at the emulator's start, or when the launcher asks
SCENARIO_STARTS = ("immediate", "on_request")
#: busy-wait the last 50 µs before a deadline; the thread's timer slack is 1 µs in real-time pacing,
#: so the sleep before wakes up within tens of µs (a longer spin only burns CPU every period)
SPIN_NS = 20_000
TIMER_SLACK_NS = 1_000
TIMING_RING = 1 << 16
TIMING_MASK = TIMING_RING - 1


class SimBackend(RobotBackend):
    """The emulated LWR in this process (see the module docstring for the two pacings)."""

    kind = "sim"

    def __init__(
        self,
        config: EmulatorConfig | dict | None = None,
        *,
        pacing: str = "lockstep",
        answer_latency_s: float = 2e-4,
        params: RobotParams | None = None,
        scenario_start: str = "immediate",
    ) -> None:
        if pacing not in PACINGS:
            raise ValueError(f"pacing must be one of {PACINGS}, got {pacing!r}")
        if isinstance(config, dict):
            config = EmulatorConfig.from_dict(config)
        if scenario_start not in SCENARIO_STARTS:
            raise ValueError(f"scenario_start must be one of {SCENARIO_STARTS}, got {scenario_start!r}")
        self.config = config or EmulatorConfig()
        # on_request: the emulator runs without its scenario until the launcher's barrier asks for it
        # (the robot service answers the scenario queryable with scenario_clock.on_query)
        self._held_name = self.config.scenario if scenario_start == "on_request" else None
        if self._held_name:
            self.config = dataclasses.replace(self.config, scenario=None)
        self.scenario_clock: ScenarioClock | None = None
        self.pacing = pacing
        self._realtime = pacing == "realtime"
        self.answer_latency_s = float(answer_latency_s)
        self._params = params
        self.emulator: LwrEmulator | None = None
        self.requester = KrlRequester()
        self._out = Measurement()
        self._answer = Command()
        self._answer_tab = message_table(self._answer).table
        self._src: tuple | None = None  # the last sender's arrays and their table (_source_table)
        self._has_answer = False
        self._answer_latency: float | None = None
        self._send_seq = 0
        self._open = False
        self._delivered = False  # the current measurement was handed to the caller
        self._stepped = False  # realtime: the current period's physics is done
        self._period_ns = round(self.config.period_s * 1e9)
        self._period_s = self.config.period_s
        self._t0_ns = 0
        self._k = 0  # index of the measurement currently out
        self._released_ns = 0
        self.lateness_ns = np.zeros(TIMING_RING, dtype=np.int64)  # release − deadline, realtime
        self.n_released = 0
        self._faults = {"duplicate_sends": 0, "late_answers": 0, "missed_answers": 0, "skipped_periods": 0}

    @classmethod
    def from_config(cls, d: dict) -> SimBackend:
        """From a plain dict (TOML): ``pacing`` (or ``realtime = true/false``), ``answer_latency_s``
        and the emulator's keys, either flat or in an ``emulator`` sub-table
        (:meth:`EmulatorConfig.from_dict`)."""
        d = dict(d)
        realtime = d.pop("realtime", None)  # alias used by the deploy profiles: realtime = true
        pacing = str(d.pop("pacing", "realtime" if realtime else "lockstep"))
        if realtime is not None and (pacing == "realtime") != bool(realtime):
            raise ValueError(f"SimBackend config: realtime = {realtime} contradicts pacing = {pacing!r}")
        latency = float(d.pop("answer_latency_s", 2e-4))
        start = str(d.pop("scenario_start", "immediate"))
        d.pop("kind", None)
        emu = d.pop("emulator", None)
        if emu is not None and d:
            raise ValueError(f"SimBackend config: keys {sorted(d)} next to an [emulator] table")
        return cls(EmulatorConfig.from_dict(emu if emu is not None else d), pacing=pacing, answer_latency_s=latency,
                   scenario_start=start)

    # -- RobotBackend -----------------------------------------------------------------------------
    def open(self) -> None:
        if self._open:
            return
        if self.emulator is None:
            self.emulator = LwrEmulator(self.config, self._params)
            self.scenario_clock = ScenarioClock.for_emulator(self.emulator, self._held_name)
        else:
            self.emulator.reset()
        if self.pacing == "realtime":
            self.emulator.double_buffer_measurements()
        spare = message_table(Command()).table  # load the answer's compiled copy before the first period
        copy_stamped_at(spare, spare, 0, 0, 0)
        self.requester = KrlRequester()
        self._has_answer = False
        self._delivered = False
        self._stepped = False
        self._k = 0
        self._send_seq = 0
        self.n_released = 0
        if self.pacing == "realtime":
            rt.set_timer_slack(TIMER_SLACK_NS)
        self._t0_ns = time.monotonic_ns()
        self._released_ns = self._t0_ns
        self._open = True

    def close(self) -> None:
        self._open = False

    def receive(self, timeout_s: float) -> Measurement | None:
        if not self._open:
            return None
        if self._realtime:
            return self._receive_realtime(timeout_s)
        if self._delivered:
            self._step_with_answer()
        self._deliver(time.monotonic_ns())
        return self._out

    @property
    def send_is_cheap(self) -> bool:
        """Lock-step: ``send`` only stores the answer; realtime: it steps one period of physics."""
        return self.pacing == "lockstep"

    def send(self, command: Command) -> None:
        if not self._open:
            return
        if self._has_answer:
            self._faults["duplicate_sends"] += 1
            return
        now = time.monotonic_ns()
        a = self._answer
        krl = command.krl
        src = self._src
        if src is None or command.floats is not src[0] or krl.int is not src[1] or krl.real is not src[2]:
            src = self._src = self._source_table(command)
        r = self.requester
        if src[3] is not None:  # Command.copy_from and stamp in one compiled call (the scalars below)
            copy_stamped_at(src[3], self._answer_tab, r.strategy, r.mode, r.counter)
            a.krl.bool_bits = krl.bool_bits
            a.flags = command.flags
        else:
            a.copy_from(command)
            r.stamp(a.krl.int)
        self._send_seq = seq = (self._send_seq + 1) & 0xFFFF
        a.send_seq = seq
        a.refl_seq = self._out.send_seq
        self._has_answer = True
        if not self._realtime:
            self._answer_latency = self.answer_latency_s
            return
        self._answer_latency = latency = (now - self._released_ns) * 1e-9
        if latency > self._period_s:
            self._faults["late_answers"] += 1
        # compute the period now (released at the deadline): _step_with_answer, inline
        if self._stepped:
            return
        clock = self.scenario_clock
        if clock is not None and clock.pending:
            clock.on_period()  # a requested start is installed between two periods
        self.emulator.step(a, latency)
        self._has_answer = False
        self._stepped = True

    def request_command_mode(self, strategy: Strategy) -> None:
        self.requester.request(MODE_COMMAND, int(strategy))

    def request_monitor_mode(self) -> None:
        self.requester.request(MODE_MONITOR)

    @property
    def connected(self) -> bool:
        return self._open

    @property
    def faults(self) -> dict[str, int]:
        return dict(self._faults)

    # -- emulator access (ground truth for tests and the sim bridge) --------------------------------
    def ground_truth(self) -> GroundTruth:
        if self.emulator is None:
            raise RuntimeError("SimBackend not open")
        return self.emulator.ground_truth()

    # -- internals --------------------------------------------------------------------------------
    def _step_with_answer(self) -> None:
        if self._stepped:
            return
        emu = self.emulator
        clock = self.scenario_clock
        if clock is not None and clock.pending:
            clock.on_period()  # a requested start is installed between two periods
        if self._has_answer:
            emu.step(self._answer, self._answer_latency)
        else:
            self._faults["missed_answers"] += 1
            emu.step(None, None)
        self._has_answer = False
        self._stepped = True

    def _source_table(self, command: Command) -> tuple:
        """``command``'s arrays and their address table (:func:`~anycontact.hal.sim.command_period.message_table`),
        None when they are not the interface's (then :meth:`send` copies with ``Command.copy_from``)."""
        a = self._answer
        tab = None
        if (command.floats.shape == a.floats.shape and command.krl.int.shape == a.krl.int.shape
                and command.krl.real.shape == a.krl.real.shape):  # fmt: skip
            with contextlib.suppress(ValueError):
                tab = message_table(command).table
        return command.floats, command.krl.int, command.krl.real, tab

    def _deliver(self, now_ns: int) -> None:
        # lock-step: the emulator only overwrites its measurement in the next receive(); realtime
        # computes the next period inside send(), into the emulator's other measurement buffer
        # (LwrEmulator.double_buffer_measurements): either way the object can be handed out as is
        self._out = self.emulator.measurement
        self._out.recv_ns = now_ns
        self._released_ns = now_ns
        self._delivered = True
        self._stepped = False
        self._k += 1

    def _receive_realtime(self, timeout_s: float) -> Measurement | None:
        # one Python call per period: the step (when the remote did not answer), the skips, the wait
        # and the release are inline (after the sleep every call costs several times its warm cost)
        now = time.monotonic_ns()
        if not self._delivered:  # MSR_0 goes out at open
            self._deliver(now)
            return self._out
        period_ns = self._period_ns
        deadline = self._t0_ns + self._k * period_ns
        if deadline - now > timeout_s * 1e9:
            time.sleep(max(timeout_s, 0.0))
            return None
        if not self._stepped:  # the period's physics, if the remote did not answer (yet)
            self._step_with_answer()
            now = time.monotonic_ns()
        # a caller that fell behind by whole periods: those measurements went out unanswered
        while now - deadline >= period_ns:
            self._faults["skipped_periods"] += 1
            self._k += 1
            deadline += period_ns
            self._stepped = False
            self._step_with_answer()
            now = time.monotonic_ns()
        # sleep to SPIN_NS before the deadline, spin the rest (_sleep_until, inline)
        rest = deadline - now
        if rest > SPIN_NS:
            time.sleep((rest - SPIN_NS) * 1e-9)
        released = time.monotonic_ns()
        while released < deadline:
            released = time.monotonic_ns()
        n = self.n_released
        self.lateness_ns[n & TIMING_MASK] = released - deadline
        self.n_released = n + 1
        # _deliver, inline
        self._out = out = self.emulator.measurement
        out.recv_ns = released
        self._released_ns = released
        self._delivered = True
        self._stepped = False
        self._k += 1
        return out

    @staticmethod
    def _sleep_until(deadline_ns: int) -> None:
        """Sleep to ``SPIN_NS`` before ``deadline_ns`` (monotonic), then spin to it (what a real-time
        release waits; inline in :meth:`_receive_realtime`)."""
        rest = deadline_ns - time.monotonic_ns()
        if rest > SPIN_NS:
            time.sleep((rest - SPIN_NS) * 1e-9)
        while time.monotonic_ns() < deadline_ns:
            pass
