"""Contact detection (two-tier thresholds + hysteresis) and contact-link isolation from r.

Two tests run every cycle, per joint i, on the residual r [Nm]:

1. *Absolute* — no contact can explain less than the model's own uncertainty::

       θ_abs,i = base_i + ε Σ_l |Y_il(q, q̇, q̈)| + κ |(M q̈)_i|
       Y_il    = m_l (a_i × (c_l − o_i)) · (c̈_l + g0 ẑ)          (joints i ≤ l, 0 otherwise)

   Y_il is the torque on joint i of link l's mass m_l: its centre of mass c_l accelerating with
   c̈_l against gravity (a_i, o_i joint i's axis and a point on it; c̈_l from the chain's q̇ and
   q̈, :class:`MassErrorRegressor`). The dynamics are linear in the masses, so a relative error
   s_l of every link mass (centre of mass and rotational inertia kept) changes τ by exactly
   Σ_l s_l Y[:, l], and ε Σ_l |Y_il| bounds it on joint i for |s_l| ≤ ε = ``mass_uncertainty``,
   attained by the worst sign pattern. At rest it is the gravity bound ĝ_i = g0 Σ_l m_l
   |∂z_l/∂q_i|; in motion it adds the inertial and centrifugal torques of the same errors
   (≈ 0.3-0.7 Nm on A2 at 4 rad/s², measured). ``model_error = "gravity"`` keeps the rest-only
   bound (the detector before issue 20). κ = ``acceleration_uncertainty`` covers what is not a mass
   error but grows with acceleration: on the emulator's position-controlled arm, |r| ≈ 0.018
   |(M q̈)_i| on A1/A2 with the exact model (τ_J sampled every 5 ms misses the torque structure the
   KRC's interpolation creates inside each period), κ = 0.05 leaves a factor 2.7. ``base`` covers
   sensor noise and friction. This test never fires on a mass mismatch within the bound, in any
   pose, at any speed; but near a stretched arm it needs a large force (5 % of ~50 Nm on A2).

2. *Onset* — a contact appears much faster than a model error changes: a baseline b tracks r
   with a first-order filter of time constant ``baseline_time_s`` while no contact is detected
   and the onset statistic stays below ``track_ratio`` (frozen otherwise: a rising push is not
   absorbed), and the test is on c = r − b against::

       θ_onset,i = onset_base_i + ε Σ_l |Y_il − Ȳ_il| + κ |(M q̈)_i − (M̄q̈)_i|

   Ȳ and M̄q̈ are Y and M q̈ through the same filter as b, frozen with it: b is a weighted past
   of r, so the mass error it holds is Σ_l s_l Ȳ[:, l] and |model error − b| ≤ ε Σ_l |Y_il − Ȳ_il|
   exactly, however fast the arm moves (``onset_model_bound``; without it the bare onset_base,
   which a 1.5 rad/s motion with 5 % mass errors exceeds tenfold). At rest, or in slow motion,
   the bound vanishes and the onset test keeps its full sensitivity; at 1.5 rad/s it reaches
   2-3 Nm on A2 (the model error really changes that much). Contacts that build up more slowly
   than T_b are left to test 1. ``baseline_time_s = 0`` switches this test off.

   *Edge hold* (``edge_time_s`` > 0, default): the baseline must not follow a contact that is too
   small to detect, or its end looks like a step the other way (an undetectable 3 N step at 0.6
   rad/s, 0.57 Nm on A2 against θ_onset,A2 ≈ 0.9 Nm, was followed by b for 0.3 s and its release
   left c_A2 = −0.42 Nm against 0.41 Nm: 27 cycles detected with no push). Per joint, r − b_f is
   tested against ε Σ_l |Y_il − Y_f,il| + κ |(M q̈)_i − (M q̈)_f,i| + ``edge_ratio`` · onset_base_i,
   where b_f, Y_f, (M q̈)_f are r, Y, M q̈ through one first-order filter of time constant
   ``edge_time_s`` (40 ms): the exact bound of how much a mass error's torque can change over that
   short past, plus noise. Where it starts to fire (not while a contact is detected, and not for
   an edge back towards the baseline, which undoes what b had followed) that joint's b stops
   following r, until r is back below half of the jump (the release), an edge of the other sign
   comes, or ``edge_hold_s`` passes. Each joint's b_i and row i of Ȳ, M̄q̈ keep one gain per
   cycle, so they stay the same weighted past and the bound above stays exact.

   *Re-anchor at a contact's end* (``release_reanchor``, default; needs the edge hold): b, Ȳ, M̄q̈
   are frozen through a detected contact, so after the latch clears c still holds the mass error's
   drift since the onset (within the bound, which is why the latch could clear), and a next step
   lands on that offset: it can bring c back towards 0 and go unseen, or its release can look like a
   step. When the latch clears, every joint holding no edge (its onset edge undone by the release,
   or never seen there) takes b_i = r_i and row i of Ȳ, M̄q̈ = Y, M q̈ of this cycle: one weighted
   past of all three, so the bound stays exact and starts again from 0. A joint still holding an
   edge may still carry the contact (the latch clears on the whole bound) and keeps its baseline.

   *Release to the onset level* (``release_to_onset_level``, default; needs the edge hold): at the
   onset the detector keeps r's level just before it (per joint, the edge test's fast filter before
   that joint's edge, or its present value where no edge fired). Once an edge back towards that
   level has been seen on some joint during the contact (its release), the onset latch also clears
   when |r − level| < ``release_ratio`` · θ_onset on every joint for ``off_cycles``. Without it a
   baseline that held an offset when the contact began (the drift of a joint whose edge hold
   outlived the previous contact, an undetectable step it had followed) kept that offset in c after
   the release, and the latch, whose baseline is frozen while it is set, stayed set as long as the
   offset did (51 cycles with no push each on two of the generated step runs, docs/estimator.md).

   Start-up: for ``warmup_s`` after a (re)start the residual settles onto the model error (it
   starts from r = 0); meanwhile b follows r exactly and only test 1 decides.

Decision (``mode``): the statistic is max_i |x_i| / θ_i ("max", a per-joint test) or
‖x ⊘ θ‖₂ ("l2", one test on the normalised norm, more sensitive to forces spread over several
joints). The onset test (``onset_excess_norm``, default) pools instead what c holds beyond each
joint's own model-error bound m_i = θ_onset,i − onset_base_i, in units of that joint's base::

       x_onset = ‖(|c| − m)₊ ⊘ onset_base‖₂ > 1

The bound is a worst case per joint, so it is subtracted per joint, never pooled (the plain "l2" on
c ⊘ θ_onset sums the same mass error's bound over the joints and fired in 14 of 150 free motions);
what is left is what noise and unmodelled error must explain, and their share per joint is what
onset_base is sized for (at rest c has 0.015-0.021 Nm rms per joint, 0.04-0.14 onset_base: the
pooled noise is 0.23 rms against the threshold 1). On one joint alone x_onset > 1 exactly when
|c_i| > θ_onset,i, so it never fires later than the per-joint test; a 3 N step whose torque is
split over A1-A3 at 0.8-1.2x each joint's θ_onset (A2's raised by the motion to 0.5-1.0 Nm) is
seen at once instead of when the residual's rise and the drifting model error push one joint over
(65-75 ms on the generator's seeds 5-8). The baseline still freezes on the per-joint ratio
max_i |c_i| / θ_onset,i > ``track_ratio``: on x_onset, which is 0 while c is within the bound, it
absorbed an undetectable step and fired when the step ended.

Each test has its own latch: it is set after ``on_cycles`` consecutive cycles with statistic > 1 and
cleared after ``off_cycles`` consecutive cycles with statistic below its release level: for the
onset test θ_off = release_ratio · onset_base + the model-error part of θ_onset (amplitude
hysteresis around the baseline on the base only: once a contact is gone, c still holds the model
error's change since the baseline froze, which the bound covers only whole — with θ_off =
release_ratio · θ_onset a contact in fast motion with ±5 % masses stayed latched for 1.5 s after its
release), 1 for the absolute test (a model error may legitimately sit anywhere below θ_abs, so only
the time hysteresis of ``off_cycles`` applies there). ``detected`` = either latch set; ``ratio`` is
the larger statistic. (Separate latches: a model error just under the absolute threshold must not
hold a contact that the onset test has seen go.)

Defaults (a documented choice, measured by ``anycontact bench estimator --accuracy`` and checked
by tests/test_estimator_motion.py: no false detection in free motion at 1.5 rad/s on every joint
with ±5 % link masses from three poses, the largest decision ratio 0.78 (seeds 1-10); 3 N steps on
links 4-7 detected within 45 ms at rest and at 0.6 rad/s with ±5 % link masses on seeds 1-8, 55 ms
on seeds 9 10, median 15 ms): base = [0.8,
0.8, 0.5, 0.5, 0.3, 0.2, 0.2] Nm,
ε = 5 % (the issue's mismatch specification), κ = 0.05, onset_base = [0.4, 0.4, 0.3, 0.3, 0.2,
0.15, 0.15] Nm (≥ 5 σ of the residual's torque-sensor noise on the wrist), baseline 0.2 s
tracked while the onset statistic is below 0.5, warm-up 0.1 s (5/K_I), release at 50 %, on
after 1 cycle, off after 10 (50 ms at 5 ms).

Isolation: a force on link k produces no torque on joints k+1..n (those columns of J_c are zero),
so the contact link is at least the highest joint j whose contact torque is significant (|c_j| >
``isolation_ratio`` · θ_onset,j, or |r_j| > ``isolation_ratio`` · θ_abs,j). It is a lower bound: a
force through (or parallel to) the axes of joints j+1..k gives no torque on them. A reported
contact link k_p is consistent with the residual iff k_p ≥ j.
"""

from __future__ import annotations

import numpy as np

from anycontact.common.config import ConfigStruct
from anycontact.common.estimation import kernels as kern
from anycontact.common.lwr_model import LwrModel

DETECTION_MODES = ("max", "l2")
MODEL_ERRORS = ("dynamic", "gravity")


class DetectionConfig(ConfigStruct, frozen=True):
    """Detection thresholds and hysteresis (see the module docstring for the meaning)."""

    base: tuple[float, ...] = (0.8, 0.8, 0.5, 0.5, 0.3, 0.2, 0.2)  # [Nm] per joint, absolute test
    mass_uncertainty: float = 0.05  # relative, every link mass (ε)
    #: "dynamic": the mass error's torque with the links' accelerations (q̇, q̈); "gravity": its
    #: gravity part only (the estimator before issue 20)
    model_error: str = "dynamic"
    #: κ: |r| may also reach κ |M q̈| without a contact (sampling of τ_J in fast motion) [-]
    acceleration_uncertainty: float = 0.05
    #: the onset threshold grows by how much the model error can have changed since the baseline
    onset_model_bound: bool = True
    onset_base: tuple[float, ...] = (0.4, 0.4, 0.3, 0.3, 0.2, 0.15, 0.15)  # [Nm] per joint, onset test
    baseline_time_s: float = 0.2  # [s] onset-test baseline; 0 = off
    warmup_s: float = 0.1  # [s] after a (re)start: baseline follows r, onset test off
    release_ratio: float = 0.5
    #: True: θ_off = release_ratio · onset_base + the model-error part of θ_onset; False:
    #: release_ratio · θ_onset (the first issue-20 version; see the module docstring)
    release_on_base: bool = True
    #: the baseline stops following r while the onset statistic exceeds this (1 = only once detected)
    track_ratio: float = 0.5
    on_cycles: int = 1
    off_cycles: int = 10
    mode: str = "max"
    #: True: the onset test pools over the joints what c holds beyond each joint's model-error
    #: bound, ‖(|c| − (θ_onset − onset_base))₊ ⊘ onset_base‖₂ > 1 (module docstring); False: ``mode``
    #: on c ⊘ θ_onset (the detector before 2026-12-18)
    onset_excess_norm: bool = True
    isolation_ratio: float = 1.0
    #: edge hold (module docstring): time constant of the edge test's fast filter [s] (0 = off),
    #: its noise allowance in units of onset_base [-], the longest hold [s]
    edge_time_s: float = 0.04
    edge_ratio: float = 0.5
    edge_hold_s: float = 1.0
    #: when a detected contact ends (needs ``edge_time_s`` > 0), b, Ȳ, M̄q̈ of every joint holding no
    #: edge restart from this cycle's r, Y, M q̈ instead of keeping their values frozen at its onset
    release_reanchor: bool = True
    #: the onset latch also clears once r is back at its level before the onset, after an edge back
    #: towards it was seen (module docstring; needs ``edge_time_s`` > 0)
    release_to_onset_level: bool = True

    def __post_init__(self) -> None:
        if self.mode not in DETECTION_MODES:
            raise ValueError(f"detection mode must be one of {DETECTION_MODES}, got {self.mode!r}")
        if self.model_error not in MODEL_ERRORS:
            raise ValueError(f"model_error must be one of {MODEL_ERRORS}, got {self.model_error!r}")
        if not 0.0 < self.release_ratio <= 1.0 or not 0.0 < self.track_ratio <= 1.0:
            raise ValueError("release_ratio and track_ratio must be in (0, 1]")
        if self.on_cycles < 1 or self.off_cycles < 1:
            raise ValueError("on_cycles and off_cycles must be >= 1")
        if (min(self.mass_uncertainty, self.acceleration_uncertainty, self.baseline_time_s, self.warmup_s,
                self.edge_time_s, self.edge_ratio, self.edge_hold_s) < 0.0 or self.isolation_ratio <= 0.0):
            raise ValueError("mass_uncertainty, acceleration_uncertainty, baseline_time_s, warmup_s must be >= 0, "
                             "isolation_ratio > 0")
        for b in (np.asarray(self.base, dtype=float), np.asarray(self.onset_base, dtype=float)):
            if not np.all(np.isfinite(b)) or np.any(b <= 0.0):
                raise ValueError("detection thresholds must be finite and > 0")


class MassErrorRegressor:
    """Y(q, q̇, q̈) (n x n) [Nm]: column l = the joint torques of link l's mass (the torque a
    relative error s_l of that mass adds: Σ_l s_l Y[:, l]); and M q̈ [Nm]. Valid after
    ``model.update``; one compiled call (:func:`anycontact.common.estimation.kernels.mass_error_regressor`).

    ``dynamic`` False: gravity only, Y_il = g0 m_l ∂z_l/∂q_i (z_l the height of link l's centre
    of mass), so Σ_l |Y_il| = ĝ_i, the gravity-error bound.
    """

    def __init__(self, model: LwrModel, dynamic: bool = True) -> None:
        self.model = model
        p = model.params
        self.dynamic = bool(dynamic)
        self.com = np.ascontiguousarray(p.com, dtype=float)
        self.mass = np.ascontiguousarray(p.mass, dtype=float)
        self.g0 = float(p.gravity)
        n = model.n
        self.Y = np.zeros((n, n))
        self.Mqdd = np.zeros(n)
        self._zero = np.zeros(n)

    def compute(self, qdd: np.ndarray | None = None) -> np.ndarray:
        """Y at the model's (q, q̇) and ``qdd`` [rad/s²] (None = 0); returns Y (in place)."""
        m = self.model
        kern.mass_error_regressor(m.chain, self.com, self.mass, self.g0, self._zero if qdd is None else qdd, m.M,
                                  self.dynamic, self.Y, self.Mqdd)
        return self.Y


def gravity_sensitivity(model: LwrModel, out: np.ndarray) -> np.ndarray:
    """One-off ĝ(q) = g0 Σ_l m_l |∂z_l/∂q_i| [Nm] at the model's q (the gravity-error bound per
    unit relative mass error), written into ``out``."""
    reg = MassErrorRegressor(model, dynamic=False)
    np.sum(np.abs(reg.compute()), axis=1, out=out)
    return out


class ContactDetector:
    """State: the detected flag, the hysteresis counters, the onset baseline b [Nm] and the model
    terms it was taken at (Ȳ, M̄q̈).

    Per cycle: :meth:`update` with r [Nm], the sample interval dt [s] and q̈ [rad/s²] (the model
    updated at this cycle's q, q̇) sets ``detected``, ``isolated_link`` (0 = nothing significant,
    else 1..7), ``ratio`` (decision statistic; > 1 = above threshold), ``threshold_on`` (θ_abs
    [Nm]), ``threshold_onset`` (θ_onset [Nm]), ``baseline`` b and ``contact_torque`` c = r - b [Nm].
    """

    def __init__(self, model: LwrModel, config: DetectionConfig | None = None) -> None:
        self.model = model
        self.config = cfg = config or DetectionConfig()
        n = model.M.shape[0]
        #: per-joint vectors, one row each (kernels.DV_*); the attributes below are views on it
        self._V = V = np.zeros((kern.DV_ROWS, n))
        V[kern.DV_BASE] = np.broadcast_to(np.asarray(cfg.base, dtype=float), (n,))
        V[kern.DV_ONSET_BASE] = np.broadcast_to(np.asarray(cfg.onset_base, dtype=float), (n,))
        self.base, self.onset_base = V[kern.DV_BASE], V[kern.DV_ONSET_BASE]
        self.regressor = MassErrorRegressor(model, dynamic=cfg.model_error == "dynamic")
        self.regressor.Mqdd = V[kern.DV_MQDD]
        self._kappa = cfg.acceleration_uncertainty if cfg.model_error == "dynamic" else 0.0
        self.g_sensitivity = V[kern.DV_G_SENS]
        self.threshold_on = V[kern.DV_THR_ON]
        self.threshold_onset = V[kern.DV_THR_ONSET]
        self.baseline = V[kern.DV_BASELINE]
        #: rows 0..n-1 Ȳ (the baseline's), n.. the edge test's fast filter of Y
        self._Y_filters = np.zeros((2 * n, n))
        self.baseline_Y = self._Y_filters[:n]
        self.baseline_Mqdd = V[kern.DV_BASELINE_MQDD]
        self.contact_torque = V[kern.DV_CONTACT]
        self._zero = V[kern.DV_ZERO]
        self._cfg_f = np.array([cfg.mass_uncertainty, self._kappa, cfg.isolation_ratio, cfg.baseline_time_s,
                                cfg.warmup_s, cfg.track_ratio, cfg.release_ratio, self.regressor.g0,
                                cfg.edge_time_s, cfg.edge_ratio, cfg.edge_hold_s])
        self._cfg_i = np.array([cfg.on_cycles, cfg.off_cycles, kern.STAT_MAX if cfg.mode == "max" else kern.STAT_L2,
                                cfg.onset_model_bound, self.regressor.dynamic, cfg.release_on_base,
                                cfg.onset_excess_norm, cfg.release_reanchor, cfg.release_to_onset_level],
                                dtype=np.int64)
        #: [elapsed, ratio_absolute, ratio_onset, isolated link, release statistic, ratio] (kernels.DF_*)
        self._state_f = np.zeros(6)
        #: [detected, onsets, absolute latch, its count, onset latch, its count] (kernels.DI_*)
        self._state_i = np.zeros(6, dtype=np.int64)

    @property
    def detected(self) -> bool:
        return bool(self._state_i[kern.DI_DETECTED])

    @property
    def onsets(self) -> int:
        """Contact onsets (detected going True) since the start."""
        return int(self._state_i[kern.DI_ONSETS])

    @property
    def isolated_link(self) -> int:
        return int(self._state_f[kern.DF_ISOLATED])

    @property
    def ratio(self) -> float:
        return float(self._state_f[kern.DF_RATIO])

    @property
    def ratio_absolute(self) -> float:
        return float(self._state_f[kern.DF_RATIO_ABS])

    @property
    def ratio_onset(self) -> float:
        return float(self._state_f[kern.DF_RATIO_ONSET])

    def reset(self) -> None:
        """A new start (call together with the residual's reset)."""
        self._state_f[:] = 0.0
        onsets = self.onsets
        self._state_i[:] = 0
        self._state_i[kern.DI_ONSETS] = onsets
        self.baseline[:] = 0.0
        self.contact_torque[:] = 0.0

    def update(self, r: np.ndarray, dt: float, qdd: np.ndarray | None = None) -> bool:
        """One cycle: r [Nm], dt [s] since the previous cycle, q̈ [rad/s²] (None = 0). Returns
        ``detected``. One compiled call (:func:`anycontact.common.estimation.kernels.detector_advance`,
        the estimator's cycle calls the same)."""
        m, reg = self.model, self.regressor
        return kern.detector_advance(np.asarray(r, dtype=float), float(dt),
                                     self._zero if qdd is None else np.asarray(qdd, dtype=float), m.chain, reg.com,
                                     reg.mass, m.M, reg.Y, self._Y_filters, self._V, self._cfg_f, self._cfg_i,
                                     self._state_f, self._state_i)
