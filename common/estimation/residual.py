"""The generalized-momentum residual of the seed paper, eq. (5), in discrete time.

Continuous form (De Luca et al.; seed paper eq. 5), link-side model of :mod:`anycontact.common.lwr_model`::

    r(t) = K_I ( p(t) - p(0) - ∫_0^t (τ + Cᵀ(q, q̇) q̇ - g(q) + r) ds ),   p = M(q) q̇

Because ṗ = M q̈ + Ṁ q̇ and Ṁ = C + Cᵀ, the link dynamics M q̈ + C q̇ + g = τ + τ_ext give
ṗ = τ + Cᵀ q̇ - g + τ_ext, hence ṙ = K_I (τ_ext - r): r is τ_ext through a first-order low-pass
filter of bandwidth K_I [1/s] per joint. τ is the measured joint torque τ_J of the LWR's torque
sensors (the paper's choice; the link side of an elastic joint sees exactly τ_J), or optionally
the commanded torque.

Discretisation (sample k at time t_k, Δt_k = t_k - t_{k-1}, per joint)
-----------------------------------------------------------------------
Let ν = Cᵀq̇ - g. The momentum the model cannot explain over one sample interval is

    δ_k = (p_k - p_{k-1}) - Δt_k [(ν_k + ν_{k-1}) / 2 + τ̄_k]     (trapezoidal quadrature of ∫ν)

with τ̄_k the interval's mean joint torque: (τ_k + τ_{k-1}) / 2 for a sampled continuous signal
(the measured τ_J, ``torque_quadrature="trapezoid"``); τ_{k-1} for a command held by the robot
over the interval that follows it (``"hold"``); or τ_k itself when the caller already passes the
torque that acted over the interval ending at sample k (``"interval"``: the commanded-torque
option of the service, which learns the command answering sample k-1 only after it).
τ̂_k = δ_k / Δt_k is the interval's mean external torque (exact when τ_ext is constant over the
interval and ν, τ are affine in time). Then r follows ṙ = K_I (τ̂ - r) over the interval:

* ``"exponential"`` (default, zero-order-hold exact):  r_k = a r_{k-1} + (1 - a) τ̂_k,
  a = exp(-K_I Δt_k). The pole a ∈ (0, 1) for every K_I Δt > 0, so the filter is stable for any
  gain and any (also irregular, after a lost packet) sample interval; its DC gain is exactly 1, so
  a constant τ_ext gives r → τ_ext with no bias; a step gives r_k = τ_ext (1 - e^{-K_I t_k}), the
  continuous filter's response at the samples.
* ``"backward_euler"`` (the implicit DIAG form): r_k = (r_{k-1} + K_I Δt_k τ̂_k) / (1 + K_I Δt_k).
  Summing the recursion gives the cumulative (momentum-integral) form,
  r_k = (I + K_I Δt)^-1 K_I [(p_k - p_0) - Δt Σ_{j≤k} β_j - Δt Σ_{j<k} r_j] with β_j the
  interval means of τ + Cᵀq̇ - g as above (a test checks the equality); pole 1/(1 + K_I Δt) ∈
  (0, 1), DC gain 1: also stable and unbiased for every K_I Δt, but slower than the continuous
  filter when K_I Δt is not small.

The recursive form is used instead of the cumulative sums: same numbers, constant memory, no
running sums of growing magnitude. Forward Euler (unstable for K_I Δt > 2) is not offered.

Start-up and reset: the first sample after construction or :meth:`MomentumResidual.reset` only
stores p_0 = M(q_0) q̇_0, ν_0 and τ_0 and returns r = 0 — the p(0) of eq. (5): starting while the
robot moves gives no transient. Optionally (``initial_residual="static"``) the first residual is
g(q_0) - τ_0 when the robot is at rest, the static balance, so a contact already present at
start-up is seen at once instead of after the filter's rise time.

Gaps: an interval longer than ``max_gap_s`` (lost samples) holds r and re-anchors p, ν and τ at the
new sample (the quadrature over a long gap would not be trustworthy); it is counted.

Gain choice (documented default K_I = 50 1/s on every joint; the paper's value is not published):
time constant 20 ms = 4 FRI cycles, 95 % rise in 3/K_I = 60 ms, well above the bandwidth of the
paper's contact impedance loops (ω_n = sqrt(K_p/M_d) ≈ 5-13 rad/s for K_p = 500, M_d = 3-20);
torque-sensor noise of σ reaches r attenuated to about σ sqrt(K_I Δt / 2) = 0.35 σ. K_I Δt = 0.25.

q̇: the residual uses it only through p = M q̇ and Cᵀq̇, but p must be the momentum of the same
instant as τ_J: a q̇ late by δ leaves about δ · d(τ_J + Cᵀq̇ − g)/dt in τ̂ — 0.3-0.5 Nm on the
shoulder at 1.5 rad/s with the robot service's 40 Hz low-pass (δ = 6.5 ms), the false detections
of issue 20. The estimator therefore differentiates q itself without lag
(:class:`~anycontact.common.estimation.velocity.QuadraticVelocity`, ``EstimatorConfig.velocity``).
Noise δq̇ of the differenced q̇ enters r as about K_I M δq̇ (r differentiates p and low-passes
at K_I): 1 µrad encoder steps give δq̇ ≈ 1.5e-4 rad/s with the parabola, ≈ 0.015 Nm on A2. A test
runs the residual on 5e-6 rad steps through the robot's velocity path.

No I/O, no allocation in :meth:`MomentumResidual.update`.
"""

from __future__ import annotations

import numpy as np

from anycontact.common.config import ConfigStruct
from anycontact.common.estimation import kernels as kern
from anycontact.common.lwr_model import LwrModel

DISCRETISATIONS = ("exponential", "backward_euler")
INITIAL_RESIDUALS = ("zero", "static")
TORQUE_QUADRATURES = ("trapezoid", "hold", "interval")


class ResidualConfig(ConfigStruct, frozen=True):
    """Residual parameters. ``gain`` K_I [1/s] is one value for every joint or a (7,) sequence."""

    gain: float | tuple[float, ...] = 50.0
    discretisation: str = "exponential"
    #: "trapezoid" for a sampled continuous torque (τ_J sensors), "hold" for a held command,
    #: "interval" when τ_k passed at sample k is the mean over (t_{k-1}, t_k]
    torque_quadrature: str = "trapezoid"
    initial_residual: str = "zero"
    #: |q̇| below which the robot counts as at rest for ``initial_residual="static"`` [rad/s]
    rest_velocity: float = 1e-3
    #: sample intervals longer than this are gaps: hold r, re-anchor [s]
    max_gap_s: float = 0.05

    def gains(self, n: int) -> np.ndarray:
        k = np.broadcast_to(np.asarray(self.gain, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(k)) or np.any(k <= 0.0):
            raise ValueError(f"residual gain K_I must be finite and > 0, got {self.gain}")
        return k

    def __post_init__(self) -> None:
        if self.discretisation not in DISCRETISATIONS:
            raise ValueError(f"discretisation must be one of {DISCRETISATIONS}, got {self.discretisation!r}")
        if self.torque_quadrature not in TORQUE_QUADRATURES:
            raise ValueError(f"torque_quadrature must be one of {TORQUE_QUADRATURES}, got {self.torque_quadrature!r}")
        if self.initial_residual not in INITIAL_RESIDUALS:
            raise ValueError(f"initial_residual must be one of {INITIAL_RESIDUALS}, got {self.initial_residual!r}")
        if not self.max_gap_s > 0.0:
            raise ValueError("max_gap_s must be > 0")


class MomentumResidual:
    """State: r (7,) [Nm], previous momentum p_{k-1} [Nm s], ν_{k-1} and τ_{k-1} [Nm].

    Input per sample: time t [s] (the robot's clock), q [rad], q̇ [rad/s], τ [Nm]; the model must
    already be updated with (q, q̇) (:meth:`LwrModel.update`) — the estimator shares one update per
    cycle among residual, thresholds and Jacobians. Output: :attr:`r` (read-only view, in place).
    """

    def __init__(self, model: LwrModel, config: ResidualConfig | None = None) -> None:
        self.model = model
        self.config = config or ResidualConfig()
        n = model.M.shape[0]
        self.n = n
        self.K = self.config.gains(n)
        cfg = self.config
        self._exponential = cfg.discretisation == "exponential"
        #: the state, one row each (kernels.RS_*): p, p_prev, ν, ν_prev, τ, τ_prev, τ̂, r; the
        #: attributes below are views on it
        self._S = np.zeros((kern.RS_ROWS, n))
        self._r = self._S[kern.RS_R]
        self.r = self._r.view()
        self.r.setflags(write=False)
        self.tau_ext_interval = self._S[kern.RS_TAU_HAT]  # τ̂_k, the last interval's mean unexplained torque [Nm]
        self.p = self._S[kern.RS_P]
        self._disc = kern.EXPONENTIAL if self._exponential else kern.BACKWARD_EULER
        self._quad = {"trapezoid": kern.TRAPEZOID, "hold": kern.HOLD, "interval": kern.INTERVAL}[cfg.torque_quadrature]
        self._cfg_f = np.array([cfg.max_gap_s, cfg.rest_velocity])
        self._cfg_i = np.array([self._disc, self._quad, cfg.initial_residual == "static"], dtype=np.int64)
        self._state_f = np.zeros(2)  # [t_prev, last_dt] (kernels.RF_*)
        self._state_i = np.array([0, 0, 0, -1], dtype=np.int64)  # [initialised, samples, gaps, last_step] (RI_*)

    @property
    def initialised(self) -> bool:
        """p(0) was taken: the residual runs."""
        return bool(self._state_i[kern.RI_INIT])

    @property
    def samples(self) -> int:
        return int(self._state_i[kern.RI_SAMPLES])

    @property
    def gaps(self) -> int:
        """Intervals longer than ``max_gap_s`` (r held, re-anchored), since the start."""
        return int(self._state_i[kern.RI_GAPS])

    @property
    def last_step(self) -> int:
        """What the last update did (see :meth:`update`)."""
        return int(self._state_i[kern.RI_LAST_STEP])

    @property
    def last_dt(self) -> float:
        """[s] the interval the last update advanced over."""
        return float(self._state_f[kern.RF_LAST_DT])

    def reset(self) -> None:
        """Forget everything: the next sample is a new start (r = 0, new p_0)."""
        self._r[:] = 0.0
        self.tau_ext_interval[:] = 0.0
        si = self._state_i
        si[kern.RI_INIT] = si[kern.RI_SAMPLES] = 0
        si[kern.RI_LAST_STEP] = -1

    def kernel_arrays(self) -> tuple:
        """(K, cfg_f, cfg_i, S, state_f, state_i): the arrays that
        :func:`~anycontact.common.estimation.kernels.residual_advance_ct` advances, for a caller that
        runs the update inside its own compiled code (the emulator's KRC measurement). They live as
        long as this residual and are updated in place."""
        return self.K, self._cfg_f, self._cfg_i, self._S, self._state_f, self._state_i

    def update(self, t: float, qd: np.ndarray, tau: np.ndarray, velocity_valid: bool = True) -> np.ndarray:
        """Advance to sample time ``t`` [s] with q̇ [rad/s] and τ [Nm]; returns r [Nm] (view).

        ``self.model`` must hold (q, q̇) of this sample. One compiled call
        (:func:`anycontact.common.estimation.kernels.residual_advance`, the estimator's cycle calls
        the same): p = M q̇, ν = Cᵀ q̇ − g and, inside an interval, τ̂ and the discrete filter of
        the module docstring (:func:`~anycontact.common.estimation.kernels.residual_step`).

        ``velocity_valid`` False (the velocity estimator is restarting, e.g. the first two
        samples of :class:`~anycontact.common.estimation.velocity.QuadraticVelocity`): before the
        start nothing happens (r stays 0, p(0) is taken at the first valid sample); afterwards r
        is held and the interval re-anchored here, like a gap. :attr:`last_step` says what this
        sample did: ``kernels.JF_START`` (a new start), ``JF_ADVANCE`` (one interval of the
        filter) or ``JF_HOLD`` (held); -1 = not started."""
        m = self.model
        kern.residual_advance(m.M, m.C, m.g, np.asarray(qd, dtype=float), np.asarray(tau, dtype=float), float(t),
                              bool(velocity_valid), self.K, self._cfg_f, self._cfg_i, self._S, self._state_f,
                              self._state_i)
        return self.r
