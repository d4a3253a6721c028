"""The KRC-side KRL program of :mod:`anycontact.hal.krl_channel`, as the emulator runs it.

The same logic as ``deploy/krl/anycontact_fri.src`` (helper fri): the program opens FRI (monitor
mode) when it starts, then once per FRI period reads the remote's request from the command's
``krl.int`` (REQ_STRATEGY, REQ_MODE, REQ_COUNTER) and acts on a NEW request (REQ_COUNTER differs
from the last one it acted on):

* MODE_COMMAND with strategy s: s must be 10, 20 or 30 (else ACT_ERROR = BAD_STRATEGY). In command
  mode with another strategy: friStop first (strategy changes are only allowed in monitor mode).
  Set the strategy, then wait (phase STARTING) until quality has been ≥ PERFECT for
  ``START_QUALITY_HOLD_S`` → friStart (phase COMMAND). Timeout ``WAIT_TIMEOUT_S`` →
  ACT_ERROR = QUALITY_TIMEOUT, back to MONITOR.
* MODE_MONITOR: friStop (if in command mode), phase MONITOR.
* MODE_CLOSE: friStop, friClose, phase IDLE: the program has ended (the emulator stays OFF until
  :meth:`LwrEmulator.reset`).

If the KRC leaves command mode by itself (quality, limits, bad command) the program notices it,
sets ACT_ERROR = FELL_BACK and returns to MONITOR; a new request is needed to start again.
Outputs every period: ACT_STRATEGY, ACT_PHASE, ACT_COUNTER (last request acted on), ACT_ERROR.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from anycontact.hal import krl_channel as kc
from anycontact.hal.interface import FriQuality, FriState, Strategy

#: the phases and the states :meth:`KrlProgram.tick` compares with every period, looked up once
#: (an enum member's attribute lookup costs ~1 us right after a real-time sleep)
_IDLE, _COMMAND, _STARTING = kc.KrlPhase.IDLE, kc.KrlPhase.COMMAND, kc.KrlPhase.STARTING
_CMD = FriState.CMD
_REQ_COUNTER = kc.REQ_COUNTER
SUPPORTED_STRATEGIES = (int(Strategy.JOINT_POSITION), int(Strategy.CARTESIAN_IMPEDANCE), int(Strategy.JOINT_IMPEDANCE))


class FriInterface(Protocol):
    """What the KRL program can do to the KRC's FRI (implemented by the emulator)."""

    @property
    def fri_state(self) -> FriState: ...

    @property
    def fri_quality(self) -> FriQuality: ...

    def fri_open(self) -> None: ...

    def fri_start(self) -> None: ...

    def fri_stop(self) -> None: ...

    def fri_close(self) -> None: ...

    def set_strategy(self, strategy: int) -> None: ...


class KrlProgram:
    """State of the KRL program; call :meth:`tick` once per FRI period."""

    def __init__(
        self,
        period_s: float,
        start_quality_hold_s: float = kc.START_QUALITY_HOLD_S,
        wait_timeout_s: float = kc.WAIT_TIMEOUT_S,
        initial_strategy: int = int(Strategy.JOINT_POSITION),
    ) -> None:
        self.period = float(period_s)
        self.hold_s = float(start_quality_hold_s)
        self.timeout_s = float(wait_timeout_s)
        self.initial_strategy = int(initial_strategy)
        self.reset()

    def reset(self) -> None:
        self.phase = kc.KrlPhase.IDLE
        self.strategy = self.initial_strategy
        self.ack_counter = 0
        self.error = kc.KrlError.NONE
        self._quality_time = 0.0
        self._wait_time = 0.0

    def start(self, fri: FriInterface) -> None:
        """Program start: set the strategy, friOpen → monitor mode."""
        fri.set_strategy(self.strategy)
        fri.fri_open()
        self.phase = kc.KrlPhase.MONITOR

    def tick(self, fri: FriInterface, req: np.ndarray | None) -> None:
        """One period: ``req`` is the answered command's ``krl.int`` (None when it was missing)."""
        phase = self.phase
        if phase == _IDLE:
            return
        if phase == _COMMAND and fri.fri_state != _CMD:
            self.error = kc.KrlError.FELL_BACK
            self.phase = kc.KrlPhase.MONITOR
        if req is not None and int(req[_REQ_COUNTER]) != self.ack_counter:
            self._new_request(fri, int(req[kc.REQ_MODE]), int(req[kc.REQ_STRATEGY]), int(req[kc.REQ_COUNTER]))
        if self.phase == _STARTING:
            self._wait_for_quality(fri)

    def _new_request(self, fri: FriInterface, mode: int, strategy: int, counter: int) -> None:
        self.ack_counter = counter
        if mode == kc.MODE_CLOSE:
            if fri.fri_state == FriState.CMD:
                fri.fri_stop()
            fri.fri_close()
            self.phase = kc.KrlPhase.IDLE
            self.error = kc.KrlError.NONE
            return
        if mode == kc.MODE_MONITOR:
            if fri.fri_state == FriState.CMD:
                fri.fri_stop()
            self.phase = kc.KrlPhase.MONITOR
            self.error = kc.KrlError.NONE
            return
        if mode != kc.MODE_COMMAND:
            self.error = kc.KrlError.BAD_STRATEGY
            return
        s = strategy or self.strategy
        if s not in SUPPORTED_STRATEGIES:
            self.error = kc.KrlError.BAD_STRATEGY
            return
        self.error = kc.KrlError.NONE
        if fri.fri_state == FriState.CMD:
            if s == self.strategy:
                self.phase = kc.KrlPhase.COMMAND
                return
            fri.fri_stop()  # strategy changes only in monitor mode
        self.strategy = s
        fri.set_strategy(s)
        self.phase = kc.KrlPhase.STARTING
        self._quality_time = 0.0
        self._wait_time = 0.0

    def _wait_for_quality(self, fri: FriInterface) -> None:
        self._wait_time += self.period
        if fri.fri_quality >= FriQuality.PERFECT:
            self._quality_time += self.period
        else:
            self._quality_time = 0.0
        if self._quality_time >= self.hold_s - 1e-9:
            fri.fri_start()
            if fri.fri_state == FriState.CMD:
                self.phase = kc.KrlPhase.COMMAND
                return
        if self._wait_time >= self.timeout_s - 1e-9:
            self.error = kc.KrlError.QUALITY_TIMEOUT
            self.phase = kc.KrlPhase.MONITOR

    def write_outputs(self, msr_int: np.ndarray) -> None:
        """Fill the measurement's ``krl.int`` (ACT_* fields)."""
        msr_int[kc.ACT_STRATEGY] = self.strategy
        msr_int[kc.ACT_PHASE] = int(self.phase)
        msr_int[kc.ACT_COUNTER] = self.ack_counter
        msr_int[kc.ACT_ERROR] = int(self.error)
