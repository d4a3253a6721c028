"""Contact force from the residual, seed paper eq. (7): F̂_c = (J_cᵀ)^# r.

J_c is the 3 x n positional Jacobian of the contact point (:meth:`LwrModel.point_jacobian`: world
frame = robot base frame, columns in FRI joint order; a point fixed on link k has zero columns
k+1..n). F̂_c is a force in world coordinates [N] acting on the robot at that point; r ≃ J_cᵀ F_c.
Several simultaneous contacts stack: A = [J_1ᵀ … J_mᵀ] (n x 3m), F = [F_1; …; F_m], r ≃ A F.

The pseudoinverse is computed from the SVD A = U Σ Vᵀ (σ in metres: the lever arm with which a
force along the corresponding direction v_i turns the joints). Directions v_i with
σ_i > ``sigma_min`` are *observable*; the estimate lives in their span only:

* ``method="svd"`` (default): truncated pseudoinverse, F̂ = Σ_{σ_i > σ_min} v_i (u_iᵀ r) / σ_i.
  Unobservable components are reported as exactly zero (minimum-norm solution), never guessed.
* ``method="damped"``: damped least squares, F̂ = Σ_i v_i σ_i (u_iᵀ r) / (σ_i² + λ²) with
  λ = ``damping`` [m]; continuous through singular poses but biased towards zero by
  σ²/(σ² + λ²) in every direction (about 1 - (λ/σ)² for σ ≫ λ).

Why σ_min = 7 cm by default (the rank rule): a residual error δr [Nm] becomes a force error
δr / σ along v_i. The residual's per-cycle noise is c_r ≈ 0.02 Nm (0.05 Nm torque-sensor noise
through K_I = 50 1/s, measured on the emulator) plus a slowly varying error of 0.01-0.02 Nm while
the arm moves, so a direction with σ = 5 cm carries 0.4 N of noise per cycle and a 0.2-0.4 N bias;
no smoothing that still lets a push settle within ~0.3 s brings that below the issue's 0.3 N
(p95): such directions are reported unobservable rather than noisy. Measured on the generated
pushes of ``anycontact bench estimator --accuracy`` (48 moving, 48 static): σ_min = 5 / 6 / 7 cm
pass 39 / 41 / 45 moving and 46 / 47 / 48 static pushes, with 8 / 10 / 13 and 15 / 17 / 19 of
them at rank < 3 (with the smoothing gate's earlier exponent 4; 7 cm passes 46 moving with 16).
Points close to a joint axis (a link-4 point near the elbow, σ_3 = 0.5-6 cm)
therefore give rank 2 (rank 1 very close to a stretched elbow): F̂ has no component along the
direction that would turn A4 with a lever arm under 7 cm, the estimate says so (``rank``,
``basis``, ``sigma``), and the controller acts only on what is observable. Contacts on links 1-3
keep the directions they really have (a point on link 1 at radius ≥ 0.07 m from the A1 axis has
σ ≥ 0.07 m for the tangential direction); contacts on link 4 and beyond give rank 3 away from
singular poses and axes. (The estimator before issue 20 used 3 cm, its first pass 5 cm.)

Rank hysteresis (``sigma_hysteresis``, one contact): a direction that was observable stays so
while σ > σ_min, one that was not needs σ > σ_min (1 + 0.2). Without it a σ hovering at σ_min
while the arm moves flips the rank every few cycles, and each flip restarts that direction's
estimate (p95 up to 0.64 N on such pushes, 0.35 N with it).

The caller (:class:`~anycontact.common.estimation.estimator.ContactEstimator`) adds two things
on top of eq. (7), both for the single-contact case that the controller acts on:

* *lag compensation* (``lag_compensation``): r is τ_ext through the residual's first-order filter,
  so while the arm moves r lags J_cᵀF by 1/K_I = 20 ms and (J_cᵀ)^# r has an error of about
  J̇_cᵀF / (K_I σ) — 1-2 N for 20 N at 0.6 rad/s along a weak direction. The estimator solves
  with J_f instead, the contact Jacobian through the same filter (the residual's discretisation,
  on the interval means, :func:`~anycontact.common.estimation.kernels.filter_link_jacobians`):
  for a force constant in the world, r = J_fᵀF exactly, so F̂ = (J_fᵀ)^# r has no lag error.
  J_f is kept for every link (J[:, j] = A[l, j] + B[l, j] p is affine in the point p of link l),
  so a point that changes or appears later still gets its whole filtered history.
* *conditioning-matched smoothing* (``smoothing_sigma`` σ_ref > 0): along each observable
  direction with σ_i < σ_ref, F̂ is low-passed with τ_i = min(τ_max, (1/K_I)((σ_ref/σ_i)² − 1)),
  the time constant that brings its noise c_r/σ_i down to c_r/σ_ref (a direction as well
  conditioned as σ_ref); a change of the raw estimate larger than ``smoothing_gate`` times that
  direction's noise c_r/σ_i (``smoothing_noise`` = c_r) passes at once, so a push still arrives
  with the residual's own rise time; the gate opens as (step / (gate · noise))¹⁶, i.e. it stays
  shut for noise excursions (an exponent of 4 opened it by 20 % at 2× the noise, and the smoothed
  noise of an 8 cm direction in motion was 0.10-0.15 N instead of 0.07-0.09 N). Its state is
  the whole force in the world frame, so at rank 3 it tracks a constant force exactly while the
  basis turns. At rank < 3 the observable span itself turns while the arm moves, and the part of
  the force along the unobservable direction turns into it: the observable part V Vᵀ F of a
  constant F changes although nothing pushes differently. So the directions beyond the rank
  whose σ exceeds ``smoothing_hidden_sigma`` (2 cm) are smoothed in the state too (the same rule;
  their raw estimate is each direction's own least-squares coefficient) and never output; those
  below it keep what the state held. Without them (``smoothing_hidden_sigma`` = 0, the state cut
  to the observable span every cycle) the turned-in part entered from zero through the
  smoothing: a 20 N link-4 push at rank 2 with 19 N along the unobservable direction lagged
  0.2 N on average, up to 0.5 N, along a 10-13 cm direction (docs/estimator.md). Defaults σ_ref = 0.2 m,
  τ_max = 0.15 s, gate 3: stronger settings quiet more but slow the force loop of the
  experiments on weak directions (force-compatible's regulation on link 5 failed its 0.5 N check
  at σ_ref = 0.25 m, τ_max = 0.2 s).

Also returned: the fit error e = r - A F̂ [Nm], the part of the residual the contact model does
not explain (large when the point or link is wrong, or a second contact is missing).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from anycontact.common.config import ConfigStruct

FORCE_METHODS = ("svd", "damped")


class ForceConfig(ConfigStruct, frozen=True):
    """Pseudoinverse parameters (see the module docstring)."""

    method: str = "svd"
    sigma_min: float = 0.07  # [m] observability threshold on the singular values of J_cᵀ
    damping: float = 0.02  # [m] λ of the damped least squares
    #: rank hysteresis (one contact): a direction that was not observable last cycle needs
    #: σ > sigma_min (1 + sigma_hysteresis) to become observable; one that was stays while σ > sigma_min
    sigma_hysteresis: float = 0.2
    #: F̂ from the Jacobian filtered like the residual (no lag error for a steady force while the arm moves)
    lag_compensation: bool = True
    #: [m] σ_ref of the conditioning-matched smoothing (directions with σ < σ_ref); 0 = off
    smoothing_sigma: float = 0.2
    #: [s] its longest time constant
    smoothing_max_s: float = 0.15
    #: [Nm] the residual's expected per-cycle noise c_r (a direction with σ_i sees c_r/σ_i [N])
    smoothing_noise: float = 0.02
    #: steps larger than ``smoothing_gate`` x that noise pass unsmoothed (0 = never)
    smoothing_gate: float = 3.0
    #: [m] directions beyond the rank with σ above this are smoothed too and carried in the
    #: smoothing's state (never output), so a constant force does not lag when the observable span
    #: turns with the arm; 0 = off (the state keeps only the observable span, as before)
    smoothing_hidden_sigma: float = 0.02

    def __post_init__(self) -> None:
        if self.method not in FORCE_METHODS:
            raise ValueError(f"force method must be one of {FORCE_METHODS}, got {self.method!r}")
        if not self.sigma_min > 0.0 or not self.damping > 0.0:
            raise ValueError("sigma_min and damping must be > 0")
        if not 0.0 <= self.sigma_hysteresis <= 1.0:
            raise ValueError("sigma_hysteresis must be in [0, 1]")
        if min(self.smoothing_sigma, self.smoothing_max_s, self.smoothing_noise, self.smoothing_gate,
               self.smoothing_hidden_sigma) < 0.0:
            raise ValueError("smoothing_sigma, smoothing_max_s, smoothing_noise, smoothing_gate and "
                             "smoothing_hidden_sigma must be >= 0")


@dataclass
class ForceEstimate:
    """Result for m stacked contacts (world frame).

    ``force`` (m, 3) [N]; ``basis`` (3m, 3m): column i is the unit direction v_i of the stacked
    force (for one contact: a world direction), ordered by decreasing σ; the first ``rank``
    columns are observable. ``sigma`` (3m,) [m]; ``fit_error`` (n,) [Nm] = r - Σ J_kᵀ F̂_k.
    """

    force: np.ndarray
    basis: np.ndarray
    sigma: np.ndarray
    rank: int
    fit_error: np.ndarray

    @property
    def observable(self) -> np.ndarray:
        """(3m, rank) observable directions."""
        return self.basis[:, : self.rank]


def estimate_contact_forces(
    r: np.ndarray, jacobians: Sequence[np.ndarray], config: ForceConfig | None = None
) -> ForceEstimate:
    """F̂ for contacts with positional Jacobians ``jacobians`` (each 3 x n, world) from r (n,) [Nm]."""
    cfg = config or ForceConfig()
    m = len(jacobians)
    if m == 0:
        raise ValueError("estimate_contact_forces needs at least one contact Jacobian")
    n = r.shape[0]
    A = np.empty((n, 3 * m))
    for k, J in enumerate(jacobians):
        A[:, 3 * k : 3 * k + 3] = J.T
    U, s, Vt = np.linalg.svd(A, full_matrices=False)  # U (n, p), s (p,), Vt (p, 3m), p = min(n, 3m)
    coeff = U.T @ r
    if cfg.method == "svd":
        keep = s > cfg.sigma_min
        w = np.zeros_like(s)
        np.divide(1.0, s, out=w, where=keep)
    else:
        w = s / (s * s + cfg.damping**2)
    stacked = Vt.T @ (w * coeff)
    rank = int(np.count_nonzero(s > cfg.sigma_min))
    basis = np.zeros((3 * m, 3 * m))
    basis[:, : s.shape[0]] = Vt.T
    sigma = np.zeros(3 * m)
    sigma[: s.shape[0]] = s
    if s.shape[0] < 3 * m:  # more unknowns than joints: complete the basis with the null space
        _, _, vt_full = np.linalg.svd(A, full_matrices=True)
        basis[:] = vt_full.T
    fit = r - A @ stacked
    return ForceEstimate(stacked.reshape(m, 3), basis, sigma, rank, fit)
