"""Joint velocity estimates from FRI positions (FRI measures positions only).

Two estimators, measured against the emulator's true q̇ (``anycontact bench estimator --accuracy``):

:class:`VelocityFilter` — the robot service's q̇ (published in every RobotState, used by the
controller): backward difference over the elapsed sample periods, then a first-order low-pass::

    qd_raw = (q_k - q_{k-1}) / (n * T)          n = periods since the previous measurement
    qd_k   = qd_{k-1} + a (qd_raw - qd_{k-1}),  a = T / (T + 1 / (2π fc))

``T`` is the nominal sample period (the KRC's float32 timestamp is too coarse to difference),
``fc`` the cut-off [Hz] (0 = no low-pass, a = 1). The estimate lags by about (1 - a)/a · T + T/2
(6.5 ms at 40 Hz and 5 ms). The state resets (qd = 0) on the first sample and after a gap of more
than ``max_gap`` periods.

:class:`QuadraticVelocity` — the estimator's own q̇ and q̈ for the momentum residual and the
detection bounds: the parabola through the last three positions, differentiated at the newest
sample (the second-order backward difference, BDF2)::

    q̇_k = (3 q_k - 4 q_{k-1} + q_{k-2}) / (2 T)        q̈ = (q_k - 2 q_{k-1} + q_{k-2}) / T²

(the general formulas for unequal intervals n₁T, n₂T are used after a lost sample). Exact for
motions up to quadratic in time: no lag, error T² q⃛ / 3 (8e-6 rad/s for q⃛ = 1 rad/s³). q̈ is the
parabola's curvature, i.e. the acceleration at the middle sample (T late). Noise: a position
noise σ_q (quantisation: 1 µrad steps give σ_q = 0.29 µrad) becomes √26/2 · σ_q / T in q̇
(1.5e-4 rad/s) and √6 σ_q / T² in q̈ (0.03 rad/s²) — 1.8x the noise of the plain difference and
2.9x that of the 40 Hz low-pass, the price of removing their 2.5 ms / 6.5 ms lag. Why the lag
matters: the residual compares the momentum p = M q̇ with the measured τ_J of the same instant; a
q̇ late by δ leaves about δ · d(τ_J + Cᵀq̇ - g)/dt in r, which at 1.5 rad/s is 0.3-0.5 Nm on the
shoulder (the issue-20 false detections). Measured in free motion at 1.5 rad/s on every joint
(emulator, rms of q̇ - q̇_true): 40 Hz low-pass 0.016 rad/s, plain difference 0.0065 rad/s, this
0.0019 rad/s. It needs a quiet encoder: with a position noise of 10 µrad the q̇ noise would reach
5e-3 rad/s and r about K_I M · that (0.5 Nm on A2); keep the low-pass (``velocity = "input"``) there.

:attr:`QuadraticVelocity.ready` is False until three positions have arrived since the start or
since a gap of more than ``max_gap`` periods (then q̇ is 0 or a plain difference and q̈ is 0).
All arrays are preallocated; ``update`` allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np

from anycontact.common.estimation import kernels as kern


class VelocityFilter:
    def __init__(self, period_s: float, cutoff_hz: float = 40.0, n: int = 7, max_gap: int = 10) -> None:
        self.period_s = float(period_s)
        self.cutoff_hz = float(cutoff_hz)
        self.alpha = 1.0 if cutoff_hz <= 0 else self.period_s / (self.period_s + 1.0 / (2.0 * math.pi * cutoff_hz))
        self.max_gap = max_gap
        self.qd = np.zeros(n)
        self._q_prev = np.zeros(n)
        self._started = np.zeros(1, dtype=np.int64)  # 0 until the first sample (and after a reset)
        # load (or compile) the kernel now, at setup, on scratch arrays: never in a service's first cycle
        kern.lowpass_velocity(np.zeros(n), 1, self.period_s, self.alpha, max_gap, np.zeros(1, dtype=np.int64),
                              np.zeros(n), np.zeros(n))

    def reset(self) -> None:
        self._started[0] = 0
        self.qd[:] = 0.0

    def update(self, q: np.ndarray, periods: int = 1) -> np.ndarray:
        """Feed the position measured ``periods`` sample periods after the previous one (one compiled
        call: :func:`~anycontact.common.estimation.kernels.lowpass_velocity`)."""
        kern.lowpass_velocity(np.asarray(q, dtype=float), int(periods), self.period_s, self.alpha, self.max_gap,
                              self._started, self._q_prev, self.qd)
        return self.qd


class QuadraticVelocity:
    """q̇ [rad/s] and q̈ [rad/s²] at the newest position (module docstring), one compiled call per sample.

    ``period_s``: the nominal sample period T [s]; the interval to the previous sample is
    ``periods`` · T (the number of periods since the previous measurement).
    """

    def __init__(self, period_s: float, n: int = 7, max_gap: int = 10) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = float(period_s)
        self.max_gap = int(max_gap)
        self.qd = np.zeros(n)
        self.qdd = np.zeros(n)
        self._hist = np.zeros((2, n))
        self._state_f = np.array([self.period_s])  # [h_prev: the previous interval, s]
        self._state_i = np.zeros(1, dtype=np.int64)  # [positions since the (re)start]

    @property
    def ready(self) -> bool:
        """Three positions in a row without a long gap: q̇ and q̈ are the parabola's."""
        return bool(self._state_i[0] >= 3)

    def reset(self) -> None:
        self._state_i[0] = 0
        self.qd[:] = 0.0
        self.qdd[:] = 0.0

    def update(self, q: np.ndarray, periods: int = 1) -> np.ndarray:
        """Feed the position measured ``periods`` sample periods after the previous one; returns q̇ (view)."""
        kern.velocity_advance(np.asarray(q, dtype=float), int(periods), self.period_s, self.max_gap, self._hist,
                              self.qd, self.qdd, self._state_f, self._state_i)
        return self.qd
