"""The per-cycle contact estimator: residual → detection/isolation → contact point → F̂_c.

Inputs per robot cycle (:meth:`ContactEstimator.step`): robot time t [s], q [rad], q̇ [rad/s],
τ [Nm] (measured joint torque τ_J by default), and the cycle's monotonic stamp ``now_ns`` used to
age the contact point.

Joint velocity (``velocity``): by default the estimator differentiates q itself with the parabola
through the last three positions (:class:`~anycontact.common.estimation.velocity.QuadraticVelocity`:
no lag, and q̈ for the detection bounds); the robot service's q̇ (40 Hz low-pass, 6.5 ms late)
is used only with ``velocity = "input"``. Why: the residual balances p = M q̇ against τ_J of the
same instant, and a late q̇ leaves 0.3-0.5 Nm in r at 1.5 rad/s — the false detections of issue
20. The residual starts (p(0)) at the first sample whose q̇ is the parabola's and holds r while
the velocity estimate restarts after a gap.

Acceleration torque (``acceleration_torque_gain`` β): the residual uses τ + β ⊙ diag(M) ⊙ q̈
(``acceleration_torque = "diagonal"``; ``"row"``: τ + β ⊙ (M q̈), the first form). On the
emulator's arm under 5 ms joint-position set points the sampled τ_J misses a fixed share of each
joint's own inertial torque M_ii q̈_i (commanding at 1-2 ms removes it, so it is the sampled
response to the set-point steps, not the model). Identified with one joint moving at a time
(exact model, true q̇, no sensor noise, 0.3 rad/s, two poses): the error is on the moving joint
only, 2.1-2.7 % of M_ii q̈_i on A1-A4 (γ = 0.036-0.040, 0.049-0.055, 0.0072, 0.0094-0.0096 kg m²),
≤ 0.002 kg m² on A5-A7; the coupling torques M_ij q̈_j of the other joints carry none of it, which
is why the row form's gains varied between motions (β_A4 −0.06 … +0.01). Free motion at 1.5 rad/s
(table pose): rms r on A1/A2 0.081 Nm with β = 0, 0.035 with the row form, 0.025 with this.
A real arm needs its own identification (the same fit on a free motion; β = 0 turns it off).

The contact location arrives asynchronously (perception, ~30 Hz) through
:meth:`ContactEstimator.set_contact_points`: link (1..7) and point in that link's frame [m], with
the monotonic stamp of the observation.

Output: :class:`ContactEstimate`, overwritten in place every cycle (copy what you keep).

Contact-point policy: a point older than ``max_point_age_s`` is STALE, no point at all is
MISSING, a non-finite point or a link outside 1..7 is INVALID. In each of these cases F̂_c is not
computed (zeros, ``force_valid`` False) and the status says why: the estimator never silently
uses a stale point. With ``force_only_when_detected`` (default) F̂_c is also zero (and
``force_valid`` False) while no contact is detected, so a controller never acts on noise.
With ``compensate_bias`` F̂_c comes from r minus the detector's baseline frozen at the contact
onset (removes a slowly varying model error, e.g. a payload or mass error, if the robot does not
move far during the contact); off by default: the exact-model accuracy is better without it.

Force (single contact): F̂ from the residual-filtered contact Jacobian (no lag error while the arm
moves) with the conditioning-matched smoothing of weakly observable directions; ``sigma`` holds
the singular values (the conditioning) — see :mod:`~anycontact.common.estimation.contact_force`.

Cross-checks: ``link_consistent`` is False when the residual has significant components beyond
the reported link (contact link ≥ isolated link is violated); ``fit_consistent`` is False when
the reported point cannot explain the residual (‖r - J_cᵀF̂‖ above ``fit_tolerance_abs`` +
``fit_tolerance_rel``·‖r‖), e.g. a wrong point or a second contact.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import msgspec
import numpy as np

from anycontact.common.array_table import table_of
from anycontact.common.config import ConfigStruct, NonNegFloat, PosFloat, convert_config
from anycontact.common.estimation import kernels as kern
from anycontact.common.estimation.contact_force import ForceConfig, estimate_contact_forces
from anycontact.common.estimation.detection import ContactDetector, DetectionConfig
from anycontact.common.estimation.residual import MomentumResidual, ResidualConfig
from anycontact.common.estimation.velocity import QuadraticVelocity
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams


class PointStatus(IntEnum):
    """Why the contact point was (not) used this cycle."""

    OK = 0
    MISSING = 1
    STALE = 2
    INVALID = 3


VELOCITY_SOURCES = ("quadratic", "input")


class EstimatorConfig(ConfigStruct, frozen=True):
    """The estimator algorithm's configuration (``[services.estimator.config]`` and its sub-tables
    ``residual``, ``detection``, ``force``)."""

    #: q̇ (and q̈) for the residual and the detector: "quadratic" = the estimator's own lag-free
    #: estimate from q (:class:`~anycontact.common.estimation.velocity.QuadraticVelocity`),
    #: "input" = the q̇ passed to :meth:`ContactEstimator.step` (the robot service's filtered one; q̈ = 0)
    velocity: str = "quadratic"
    residual: ResidualConfig = msgspec.field(default_factory=ResidualConfig)
    detection: DetectionConfig = msgspec.field(default_factory=DetectionConfig)
    force: ForceConfig = msgspec.field(default_factory=ForceConfig)
    max_point_age_s: PosFloat = 0.15  # [s] 4.5 perception frames at 30 Hz plus transport
    force_only_when_detected: bool = True
    #: estimate F̂ from c = r - b (b: the detector's baseline, frozen at contact onset) instead of r
    compensate_bias: bool = False
    fit_tolerance_abs: NonNegFloat = 1.0  # [Nm]
    fit_tolerance_rel: NonNegFloat = 0.2
    #: β per joint (one value = every joint) [-]: the residual uses τ + β ⊙ diag(M) ⊙ q̈ — the measured
    #: joint torque of an arm under 5 ms joint-position set points misses ≈ 2.5 % of each joint's own
    #: inertial torque on A1-A4 (identified on the emulator with the exact model, one joint moving at
    #: a time, see the module docstring); 0 switches it off. q̈ is the estimator's own (0 with ``velocity = "input"``)
    acceleration_torque_gain: tuple[float, ...] = (0.026, 0.026, 0.021, 0.022, 0.0, 0.0, 0.0)
    #: what β multiplies: "diagonal" = each joint's own inertial torque M_ii q̈_i (measured: the
    #: missing share follows a joint's own acceleration alone, see the module docstring), "row" =
    #: the whole (M q̈)_i (the first identification, β = 0.02, 0.022, 0, 0.01 on A1-A4)
    acceleration_torque: str = "diagonal"

    def __post_init__(self) -> None:
        if self.acceleration_torque not in ("diagonal", "row"):
            raise ValueError(f"acceleration_torque must be 'diagonal' or 'row', got {self.acceleration_torque!r}")
        if self.velocity not in VELOCITY_SOURCES:
            raise ValueError(f"velocity must be one of {VELOCITY_SOURCES}, got {self.velocity!r}")
        b = np.asarray(self.acceleration_torque_gain, dtype=float)
        if b.ndim != 1 or b.size not in (1, 7) or not np.all(np.isfinite(b)) or np.any(np.abs(b) > 0.2):
            raise ValueError("acceleration_torque_gain must be 1 or 7 finite values within ±0.2")


def config_from_dict(raw: Mapping[str, Any], where: str = "estimator config") -> EstimatorConfig:
    """An :class:`EstimatorConfig` from a profile table; unknown keys and bad values raise
    :class:`anycontact.common.config.ConfigError` (a typo never passes silently)."""
    return convert_config(EstimatorConfig, dict(raw), where)


@dataclass(frozen=True)
class ContactPoint:
    """A contact location: ``link`` 1..7, ``p_link`` [m] in that link's frame, ``stamp_ns`` monotonic."""

    link: int
    p_link: np.ndarray
    stamp_ns: int


N_MAX_CONTACTS = 4


@dataclass
class ContactEstimate:
    """One cycle's result. Arrays are preallocated; contact-indexed arrays hold ``n_contacts`` rows.

    Frames: points and forces in the world (robot base) frame unless named ``_link``.
    """

    t: float = 0.0  # [s] robot time of the cycle
    stamp_ns: int = 0  # monotonic stamp of the cycle's input
    r: np.ndarray = field(default_factory=lambda: np.zeros(7))  # [Nm] residual
    threshold_on: np.ndarray = field(default_factory=lambda: np.zeros(7))  # [Nm]
    detected: bool = False
    detection_ratio: float = 0.0  # decision statistic (> 1: above θ_on)
    isolated_link: int = 0  # lowest link index the residual admits (0: none)
    point_status: PointStatus = PointStatus.MISSING
    point_age_s: float = float("inf")  # [s] age of the oldest point used
    n_contacts: int = 0
    link: np.ndarray = field(default_factory=lambda: np.zeros(N_MAX_CONTACTS, dtype=np.int64))
    point_link: np.ndarray = field(default_factory=lambda: np.zeros((N_MAX_CONTACTS, 3)))  # [m] link frame
    point_world: np.ndarray = field(default_factory=lambda: np.zeros((N_MAX_CONTACTS, 3)))  # [m]
    force: np.ndarray = field(default_factory=lambda: np.zeros((N_MAX_CONTACTS, 3)))  # [N] F̂_c, world
    force_valid: bool = False
    rank: int = 0  # number of observable (stacked) force directions
    basis: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # columns: directions, observable first
    #: [m] singular values of J_cᵀ (the residual-filtered one with lag compensation), decreasing:
    #: the conditioning of F̂ (a residual error e [Nm] is a force error e/σ_i along basis column i); 0: no point
    sigma: np.ndarray = field(default_factory=lambda: np.zeros(3))
    fit_error_norm: float = 0.0  # [Nm] ‖r - Σ J_kᵀ F̂_k‖ (with every point, also when not detected)
    link_consistent: bool = True
    fit_consistent: bool = True

    @property
    def observable(self) -> np.ndarray:
        return self.basis[:, : self.rank]


class ContactEstimator:
    """Holds one :class:`LwrModel` (updated once per cycle) and the algorithm state.

    ``period_s``: the robot's nominal sample period T [s]; the interval between two states is
    counted in whole periods (round(Δt / T), at least 1) for the velocity estimate (the KRC's clock
    is float32 on the wire: too coarse to difference positions over).
    """

    def __init__(self, params: RobotParams, config: EstimatorConfig | None = None,
                 model: LwrModel | None = None, period_s: float = 0.005) -> None:
        self.params = params
        self.config = cfg = config or EstimatorConfig()
        self.model = model or LwrModel(params)
        self.period_s = float(period_s)
        n = params.n
        self.velocity = QuadraticVelocity(self.period_s, n) if cfg.velocity == "quadratic" else None
        self.residual = MomentumResidual(self.model, cfg.residual)
        self.detector = ContactDetector(self.model, cfg.detection)
        self.out = ContactEstimate()
        self.qd = np.zeros(n)  # [rad/s] the q̇ the model, residual and detector used this cycle
        self._points: tuple[tuple[ContactPoint, ...], bool, int] = ((), True, 0)
        #: the same report as the cycle kernel reads it: links, points (N_MAX_CONTACTS, 3), [count, valid, oldest]
        self._point_arrays = (np.zeros(N_MAX_CONTACTS, dtype=np.int64), np.zeros((N_MAX_CONTACTS, 3)),
                              np.array([0, 1, 0], dtype=np.int64))
        #: the points' Jacobians [0] and their residual-filtered ones [1], (3, n) each
        self._jac = np.zeros((2, N_MAX_CONTACTS, 3, n))
        self._jacs = list(self._jac[0])
        self._jacs_f = list(self._jac[1])
        self._s3 = np.zeros((kern.S3_ROWS, 3))  # scratch: ẋ, J̇q̇, F̂, smoothed F̂, norms, ... (kernels.S3_*)
        self._fit = np.zeros(n)
        #: [β, the torque the residual used this cycle τ + β ⊙ M q̈] (kernels.estimator_cycle)
        self._tq = np.zeros((2, n))
        self._tq[0] = np.broadcast_to(np.asarray(cfg.acceleration_torque_gain, dtype=float), (n,))
        self._max_age_ns = int(cfg.max_point_age_s * 1e9)
        # the residual-filtered link Jacobian terms (kernels.filter_link_jacobians)
        self._jf = tuple(np.zeros(s) for s in ((n + 1, n, 3), (n + 1, n, 3, 3)) * 3)
        self._disc = kern.EXPONENTIAL if cfg.residual.discretisation == "exponential" else kern.BACKWARD_EULER
        fc = cfg.force
        self._tau_r = 1.0 / float(np.mean(self.residual.K))  # [s] the residual's time constant
        self._cfg_f = np.array([fc.sigma_min, fc.damping, self._tau_r, fc.smoothing_sigma, fc.smoothing_max_s,
                                fc.smoothing_noise, fc.smoothing_gate, cfg.fit_tolerance_abs, cfg.fit_tolerance_rel,
                                self.period_s, fc.sigma_min * (1.0 + fc.sigma_hysteresis),
                                fc.smoothing_hidden_sigma])  # kernels.EC_*
        vel = self.velocity
        self._cfg_i = np.array([fc.lag_compensation, fc.method == "damped", fc.smoothing_sigma > 0.0,
                                cfg.compensate_bias, cfg.force_only_when_detected, self._disc, self._max_age_ns,
                                vel is not None, vel.max_gap if vel is not None else 0,
                                self.model.coriolis_matrix,
                                cfg.acceleration_torque == "diagonal"], dtype=np.int64)  # kernels.ECI_*
        self._state_f = np.zeros(2)  # [t_prev, dt] (kernels.EF_*)
        #: [has previous, ready previous, valid, single contact's link, its rank] (EI_*)
        self._state_i = np.zeros(5, dtype=np.int64)
        self._out_f = np.zeros(3)  # kernels.OF_*
        self._out_i = np.zeros(9, dtype=np.int64)  # kernels.OI_*
        # the velocity's arrays (an input q̇: unused stand-ins, q̈ = 0)
        if vel is not None:
            self._vel = (vel._hist, vel.qd, vel.qdd, vel._state_f, vel._state_i)
        else:
            self._vel = (np.zeros((2, n)), np.zeros(n), np.zeros(n), np.zeros(1), np.zeros(1, dtype=np.int64))
        # the two compiled calls read every array that is never replaced from one address table each
        self._prepare_table = table_of(self.kernel_arrays(kern.PREPARE_ARRAYS))
        self._cycle_table = table_of(self.kernel_arrays(kern.CYCLE_ARRAYS))

    def kernel_arrays(self, names: Sequence[str]) -> list[np.ndarray]:
        """The arrays behind :data:`~.kernels.PREPARE_ARRAYS` / :data:`~.kernels.CYCLE_ARRAYS`, by
        the kernels' argument names (each is updated in place only: the address tables point at them)."""
        out, mo, res, det, reg = self.out, self.model, self.residual, self.detector, self.detector.regressor
        vh, vqd, vqdd, vf, vi = self._vel
        jf = self._jf
        by_name = {
            "cfg_f": self._cfg_f, "cfg_i": self._cfg_i, "state_f": self._state_f, "state_i": self._state_i,
            "vel_hist": vh, "vel_qd": vqd, "vel_qdd": vqdd, "vel_f": vf, "vel_i": vi, "est_qd": self.qd,
            "M_pin": mo._M_pin, "C_pin": mo._C_pin, "g_pin": mo._g_pin, "nle_pin": mo._nle_pin,
            "model_q": mo.q, "model_qd": mo.qd, "added_inertia": mo.added_inertia, "z_offset": mo._z_offset,
            "axis": mo._axis, "M": mo.M, "C": mo.C, "g": mo.g, "nle": mo.nle, "cq": mo.cq, "chain": mo.chain,
            "rot": mo._rot, "K": res.K, "res_cfg_f": res._cfg_f, "res_cfg_i": res._cfg_i, "RS": res._S,
            "res_f": res._state_f, "res_i": res._state_i, "A_now": jf[0], "B_now": jf[1], "A_prev": jf[2],
            "B_prev": jf[3], "A_f": jf[4], "B_f": jf[5], "qdd": vqdd, "com": reg.com, "mass": reg.mass, "Y": reg.Y,
            "Y_base": det.baseline_Y, "DV": det._V, "det_cfg_f": det._cfg_f, "det_cfg_i": det._cfg_i,
            "det_f": det._state_f, "det_i": det._state_i, "out_r": out.r, "out_thr": out.threshold_on,
            "out_link": out.link, "out_point_link": out.point_link, "out_point_world": out.point_world,
            "out_force": out.force, "out_f": self._out_f, "out_i": self._out_i, "jacs": self._jac, "s3": self._s3,
            "fit": self._fit, "tq": self._tq,
        }
        return [by_name[k] for k in names]

    def reset(self) -> None:
        """Restart the residual and the detector (e.g. after a robot reconnect or mode change)."""
        self.residual.reset()
        self.detector.reset()
        if self.velocity is not None:
            self.velocity.reset()
        self._state_i[:] = 0  # no previous sample, velocity not ready, no smoothing link

    def set_contact_points(self, points: Sequence[ContactPoint]) -> None:
        """The latest contact location report (replaces the previous one; empty = no contact seen).

        Validated here, once (not every cycle): a link outside 1..n or a non-finite point makes the
        report INVALID until the next one."""
        if len(points) > N_MAX_CONTACTS:
            raise ValueError(f"at most {N_MAX_CONTACTS} simultaneous contacts, got {len(points)}")
        pts = tuple(points)
        n = self.params.n
        valid = all(1 <= p.link <= n and p.p_link.shape == (3,) and bool(np.all(np.isfinite(p.p_link))) for p in pts)
        oldest = min((p.stamp_ns for p in pts), default=0)
        links, plink = np.zeros(N_MAX_CONTACTS, dtype=np.int64), np.zeros((N_MAX_CONTACTS, 3))
        if valid:
            for k, p in enumerate(pts):
                links[k] = p.link
                plink[k] = p.p_link
        # each one object, replaced atomically (another thread may call this while a cycle runs)
        self._point_arrays = (links, plink, np.array([len(pts), valid, min(oldest, _I64_MAX)], dtype=np.int64))
        self._points = (pts, valid, oldest)

    def step(self, t: float, now_ns: int, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> ContactEstimate:
        """One robot cycle: robot time t [s], q [rad], the robot's q̇ [rad/s] (used with
        ``velocity = "input"``), τ [Nm]. Returns the (reused) :class:`ContactEstimate`.

        Three compiled calls around Pinocchio: :func:`~.kernels.estimator_prepare` (Δt, q̇),
        the dynamics (:meth:`LwrModel.dynamics`), :func:`~.kernels.estimator_cycle` (the rest), each
        through its address table (:mod:`anycontact.common.array_table`)."""
        out = self.out
        t = float(t)
        kern.estimator_prepare_at(t, q, qd, self._prepare_table.table)
        self.model.dynamics()
        links, plink, meta = self._point_arrays  # read once: perception may replace it from another thread
        basis, sigma = out.basis, out.sigma
        if basis.shape[0] != 3 and meta[0] == 1:  # back to one contact after several
            out.basis = basis = np.zeros((3, 3))
            out.sigma = sigma = np.zeros(3)
        of, oi = self._out_f, self._out_i
        now = min(int(now_ns), _I64_MAX)
        kern.estimator_cycle_at(t, now, tau, self._cycle_table.table, links, plink, meta, basis, sigma)
        out.t, out.stamp_ns = t, now_ns
        (out.detection_ratio, out.point_age_s, out.fit_error_norm) = of.tolist()
        (detected, out.isolated_link, status, out.n_contacts, valid, out.rank, link_ok, fit_ok,
         multi) = oi.tolist()
        out.detected, out.force_valid = detected != 0, valid != 0
        out.point_status = _STATUS[status]
        out.link_consistent, out.fit_consistent = link_ok != 0, fit_ok != 0
        if multi:
            r = self.detector.contact_torque if self.config.compensate_bias else self.residual.r
            self._several_contacts(r, out.detected)
        return out

    def _several_contacts(self, r: np.ndarray, detected: bool) -> None:
        """F̂ of several simultaneous contacts (the kernel did their kinematics): the stacked SVD of
        :func:`~anycontact.common.estimation.contact_force.estimate_contact_forces`."""
        out, cfg = self.out, self.config
        m = out.n_contacts
        if out.basis.shape[0] != 3 * m:
            out.basis = np.zeros((3 * m, 3 * m))
            out.sigma = np.zeros(3 * m)
        compensated = cfg.force.lag_compensation and self.residual.last_step >= 0
        est = estimate_contact_forces(r, (self._jacs_f if compensated else self._jacs)[:m], cfg.force)
        out.basis[:] = est.basis
        out.sigma[:] = est.sigma
        out.rank = est.rank
        fit_norm, r_norm = float(np.linalg.norm(est.fit_error)), float(np.linalg.norm(r))
        out.fit_error_norm = fit_norm
        out.fit_consistent = fit_norm <= cfg.fit_tolerance_abs + cfg.fit_tolerance_rel * r_norm
        if detected or not cfg.force_only_when_detected:
            out.force[:m] = est.force
            out.force_valid = True
        # the cycle's scalars as the kernels left them for the wire writer (common.estimation.wire)
        self._out_f[kern.OF_FIT] = fit_norm
        oi = self._out_i
        oi[kern.OI_RANK], oi[kern.OI_FIT_OK], oi[kern.OI_VALID] = out.rank, out.fit_consistent, out.force_valid


_STATUS = tuple(PointStatus)
#: stamps beyond int64 (valid on the wire, never a real monotonic clock) are clipped for the kernels
_I64_MAX = 2**63 - 1
