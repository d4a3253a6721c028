"""The contact controller: mode, contact phases and bumpless transitions around the laws.

Inputs per cycle (:class:`ControlInput`): q [rad], q̇ [rad/s], the estimator's contact estimate
(detected flag, contact link 1..7 and point in that link's frame [m], F̂_c [N, world]) and the
robot clock t [s]. Output: τ_FRI [Nm] (before the safety layer), added to the KRC's gravity
compensation.

Modes and phases (the defined behaviour around the laws)
--------------------------------------------------------
``hold``       joint hold at the configuration q_h captured when the mode was entered
               (:class:`~anycontact.common.control.laws.JointHoldLaw`). Contacts are ignored.

``impedance``  eq. (28).
  free         before the first contact: joint hold at q_h (entering the mode).
  contact      detected: at the rising edge the *reference configuration* q_ref = q(t_c) is captured
               (link poses stored), and x_d = x_c(q_ref) — the paper's x_d = x_c(t_c). While the
               contact lasts, the estimated point may jitter or move to another link: x_d is always
               the *new* point evaluated at q_ref, so a point that slides on the link does not
               create a fake position error, and a contact that moves to another link keeps pulling
               the arm back towards the same q_ref (no re-capture while in contact).
  released     not detected any more: the law keeps running on the last contact point with F̂ = 0,
               so the contact point returns to x_d (the paper, V-B). A new contact re-captures
               q_ref (``recapture_on_new_contact``, the paper's x_d = x_c(t_c) per interaction).

``force``      eq. (29), fixed F_d or task-compatible |F_d| = F_norm along F̂_c/|F̂_c| (V-D).
  free         before the first contact: joint hold at q_h (the paper: "the controller starts
               operating after the first detection of a contact").
  contact      the force law runs at once (its torque blended in over ``blend_s``). An optional F_d
               fade-in (``force_fade_s``, default 0) exists but is off: starting from F_d = 0 turns
               the force overshoot of the detection delay into a fast retreat from the hand (on the
               emulator: 20 N overshoot → contact lost). The compatible F_d is scaled by
               |F̂|/force_dir_min_n below ``force_dir_min_n`` so a vanishing, direction-less
               estimate commands nothing.
  release      the moment the contact is no longer detected F_d is dropped (no fade-out: with
               K_f = 4.1 a 15 N reference in free space accelerates the contact point at tens of
               m/s², see ``test_force_fixed_regulates_and_release_does_not_push_into_empty_space``) and the controller
               goes back to ``free``: joint hold at the configuration of the release (blended). A
               new detection starts a new contact, on any link.

Every law switch (mode change, gain change, phase change between hold and a contact law, contact
moving to another link or jumping, a new impedance contact after a release) is bumpless: the
torque difference at the switch decays linearly to zero over ``blend_s``. A contact estimate with
detected=True but no valid point (link 0 or non-finite point) is treated as not detected and
counted (``unlocalised``).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from anycontact.common.control import kernels as kern
from anycontact.common.control.contact_kinematics import DEFAULT_MAX_APPARENT_MASS, ContactKinematics
from anycontact.common.control.gains import ControllerConfig, ImpedanceGains
from anycontact.common.control.law import ControlInput
from anycontact.common.control.laws import ContactForceLaw, ContactImpedanceLaw, JointHoldLaw
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams

PHASE_FREE, PHASE_CONTACT, PHASE_RELEASED = "free", "contact", "released"


def feedback_delays(period_s: float, qd_cutoff_hz: float, answer_latency_s: float) -> tuple[float, float]:
    """(τ_v, τ_p) [s]: how late the velocity and the position the controller acts on are.

    The torque computed from the measurement at t_k reaches the joints at t_k + L (the answer
    latency) and is held for one period T (zero-order hold: on average T/2 late). The position is
    measured, so τ_p = L + T/2. The velocity is the robot service's backward difference (T/2 late)
    through its first-order low-pass with cut-off f_c (discrete lag (1 − a)/a · T, a = T/(T + 1/(2π f_c)),
    see ``common/estimation/velocity.py``), so τ_v = τ_p + T/2 + (1 − a)/a · T. f_c = 0: no low-pass.

    At 5 ms, 40 Hz, L = 1 ms: τ_v ≈ 10.0 ms, τ_p = 3.5 ms.
    """
    T = float(period_s)
    lag = 0.0 if qd_cutoff_hz <= 0 else 1.0 / (2.0 * math.pi * qd_cutoff_hz)  # (1 − a)/a · T = 1/(2π f_c)
    tau_p = float(answer_latency_s) + 0.5 * T
    return tau_p + 0.5 * T + lag, tau_p


def delay_compensated(g: ImpedanceGains, tau_v: float, tau_p: float) -> ImpedanceGains:
    """Gains that give the closed loop the *chosen* M_d, K_d despite the feedback delays (τ_v, τ_p).

    With the damping force computed from a velocity τ_v old and the spring force from a position
    τ_p old, to first order in the delays −K_d ẋ(t − τ_v) ≈ −K_d ẋ + K_d τ_v ẍ and
    −K_p e(t − τ_p) ≈ −K_p e + K_p τ_p ė: the contact point obeys (M_d − K_d τ_v) ẍ + (K_d − K_p τ_p) ẋ
    + K_p x = 0 — a lighter, less damped impedance than eq. (13) promises. For M_d = 3 kg, K_d = 80
    at 10 ms that is 27 % less mass, ω_n 17 % high (measured on the emulator: 15 %). Commanding
    M_d + K_d τ_v and K_d + K_p τ_p restores M_d and K_d (error O(K_p K_d τ_p τ_v), valid while
    ω_n τ_v ≪ 1). Natural inertia (M_d None) is returned unchanged: there M_d = Λ is what the law
    leaves and compensating it would need F̂ again.
    """
    if g.M_d is None or (tau_v <= 0.0 and tau_p <= 0.0):
        return g
    M_d = np.asarray(g.M_d + tau_v * g.K_d)
    K_d = np.asarray(g.K_d + tau_p * g.K_p)
    M_d.flags.writeable = False
    K_d.flags.writeable = False
    return replace(g, M_d=M_d, K_d=K_d)


#: The names of :meth:`ContactController.output_args`' items, in order (the parameters of
#: :func:`~anycontact.common.control.kernels.controller_output`): callers that take single items
#: (the control stage's single-call path) pick them by these names, never by a bare position.
OUTPUT_ARGS: tuple[str, ...] = (
    "law", "chain", "M", "cq", "q", "qd", "capture", "q_hold", "K_q", "D_q", "link", "p_link",
    "max_apparent_mass", "rank_tol", "ck_p_link", "x", "J", "xd", "jdot_qd", "Minv_Jt", "A", "Lam", "scratch",
    "ref_R", "ref_t", "x_d", "F_d", "F_hat", "K_a", "K_d", "K_N", "Md_inv", "chosen_inertia", "error", "tau_law",
    "tau", "delta", "w")

class ContactController:
    """Mode/phase state machine around the laws of :mod:`anycontact.common.control.laws` (one robot)."""

    def __init__(
        self,
        params: RobotParams,
        config: ControllerConfig | None,
        period_s: float,
        max_apparent_mass: float = DEFAULT_MAX_APPARENT_MASS,
        feedback_delay_s: tuple[float, float] | None = None,
    ) -> None:
        N = params.n
        self.n = N
        self.model: LwrModel | None = None  # the caller's model, updated for this cycle (step)
        # (τ_v, τ_p) [s] of the loop (see feedback_delays); None = no delay compensation
        self.feedback_delay_s = feedback_delay_s
        self._imp_gains: ImpedanceGains | None = None
        self.config = config or ControllerConfig()
        self.period_s = float(period_s)
        self.ck = ContactKinematics(N, max_apparent_mass=max_apparent_mass)
        self._imp = ContactImpedanceLaw(N)
        self._frc = ContactForceLaw(N)
        self._hold = JointHoldLaw(N)
        self.tau = np.zeros(N)  # last output [Nm]
        self._tau_law = np.zeros(N)
        self._blend = np.zeros(N)
        self._blend_w = 0.0
        self._zero3 = np.zeros(3)
        self._zero33 = np.zeros((3, 3))
        self._capture = False  # store the link poses as q_ref in this cycle's output
        self._dt = self.period_s
        # state
        self.phase = PHASE_FREE
        self.q_hold = np.zeros(N)
        self._need_hold_capture = True
        self.has_reference = False
        self.ref_R = np.zeros((N + 1, 3, 3))  # link poses at q_ref (index = link)
        self.ref_t = np.zeros((N + 1, 3))
        self.contact_link = 0
        self.contact_p = np.zeros(3)
        self.x_d = np.zeros(3)
        self.F_d = np.zeros(3)  # effective desired force of the last cycle [N]
        self.fade = 0.0  # force-control fade factor 0..1
        self._t_last: float | None = None
        self.law_active = "hold"  # "hold" | "impedance" | "force" — the law that ran last cycle
        self.counters = {"cycles": 0, "unlocalised": 0, "recaptures": 0, "link_switches": 0, "blends": 0, "releases": 0}

    # -- configuration ----------------------------------------------------------------------
    def set_config(self, config: ControllerConfig) -> None:
        """Switch configuration (already validated). A mode change restarts in phase ``free``."""
        if config.mode != self.config.mode:
            self._to_free_phase()
        self.config = config
        self._imp_gains = None
        self._start_blend()

    def restart(self) -> None:
        """Back to phase ``free`` with the hold configuration captured at the next cycle."""
        self._to_free_phase()
        self._blend_w = 0.0
        self.tau[:] = 0.0
        self.law_active = "hold"

    def _to_free_phase(self) -> None:
        """Phase ``free``: no contact, no reference configuration, the hold pose captured anew, force fade 0."""
        self.phase = PHASE_FREE
        self._need_hold_capture = True
        self.has_reference = False
        self.contact_link = 0
        self.fade = 0.0

    # -- one cycle ----------------------------------------------------------------------------
    def step(self, model: LwrModel, inp: ControlInput) -> np.ndarray:
        """Compute τ_FRI for this cycle (also stored in ``self.tau``); ``model`` is updated at
        (inp.q, inp.qd) by the caller (its M may include the apparent rotor inertia).
        :meth:`plan`, :meth:`output_args` for :func:`~anycontact.common.control.kernels.controller_output`,
        :meth:`finish` (the control stage runs the same three around its own single compiled call)."""
        self.model = model
        law, detected = self.plan(inp)
        rank = kern.controller_output(*self.output_args(model, inp, law, detected))
        return self.finish(rank)

    def plan(self, inp: ControlInput) -> tuple[str, bool]:
        """The cycle's mode and phase logic (no model needed): which law runs (``"hold"``,
        ``"impedance"``, ``"force"``) and whether the contact counts as detected (localised, finite)."""
        cfg = self.config
        N = self.n
        dt = self.period_s if self._t_last is None else min(max(inp.t - self._t_last, 0.0), 10 * self.period_s)
        if dt <= 0.0:
            dt = self.period_s
        self._dt = dt
        self._t_last = inp.t
        self.counters["cycles"] += 1
        if self._need_hold_capture:
            self.q_hold[:] = inp.q
            self._need_hold_capture = False

        px, py, pz = inp.p_link.tolist()  # Python floats: the checks below are a few operations each
        localised = 1 <= inp.link <= N and math.isfinite(px) and math.isfinite(py) and math.isfinite(pz)
        if inp.detected and not localised:
            self.counters["unlocalised"] += 1
        fx, fy, fz = inp.F_hat.tolist()
        detected = inp.detected and localised and math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)

        if cfg.mode == "impedance":
            law = self._step_impedance(inp, detected)
        elif cfg.mode == "force":
            law = self._step_force(inp, detected, dt)
        else:
            law = "hold"
        if law != self.law_active:
            self.law_active = law
            self._start_blend()
        return law, detected

    def finish(self, rank: int) -> np.ndarray:
        """After the output: the contact kinematics' rank (-1: none this cycle) and the blend's
        weight for the next cycle; returns τ."""
        if rank >= 0:
            self.ck.rank = rank
        if self._blend_w > 0.0:
            self._blend_w -= self._dt / max(self.config.transitions.blend_s, 1e-9)
            if self._blend_w <= 0.0:
                self._blend_w = 0.0
        return self.tau

    def output_args(self, model: LwrModel, inp: ControlInput, law: str, detected: bool) -> tuple:
        """The arguments of :func:`anycontact.common.control.kernels.controller_output` for the law
        :meth:`plan` chose: its arithmetic then the bumpless transfer τ = τ_law + w Δ (w: 1 → 0 over
        blend_s, Δ = τ_prev − τ_law at its start) in one compiled call (the same arithmetic as
        :class:`~anycontact.common.control.laws.JointHoldLaw`, ``ContactImpedanceLaw`` and
        ``ContactForceLaw``). Impedance: x_d is the tracked point at q_ref, F̂ while detected (else
        0); a new reference configuration is stored first when the phase logic asked for one."""
        cfg, ck = self.config, self.ck
        hold = cfg.hold
        if law == "impedance":
            kind, g = kern.LAW_IMPEDANCE, self.impedance_gains
            s, K_a = self._imp._s, g.K_p
            F = inp.F_hat if detected else self._zero3
        elif law == "force":
            kind, g = kern.LAW_FORCE, cfg.force
            s, K_a = self._frc._s, g.K_f
            F = inp.F_hat
        else:
            kind, g, s, K_a, F = kern.LAW_HOLD, cfg.impedance, self._imp._s, self._zero33, self._zero3
        md_inv, chosen = s.inertia(None if kind == kern.LAW_HOLD else g.M_d)
        if kind != kern.LAW_HOLD:
            ck.link = self.contact_link
        capture, self._capture = self._capture, False
        # the order of OUTPUT_ARGS
        return (kind, model.chain, model.M, model.cq, model.q, model.qd, capture, self.q_hold, float(hold.K_q),
                float(hold.D_q), self.contact_link, self.contact_p, ck.max_apparent_mass, ck.rank_tol, ck.p_link, ck.x,
                ck.J, ck.xd, ck.jdot_qd, ck.Minv_Jt, ck.A, ck.Lam, ck._scratch, self.ref_R, self.ref_t, self.x_d,
                self.F_d, F, K_a, g.K_d, g.K_N, md_inv, chosen, s.e, self._tau_law, self.tau, self._blend,
                self._blend_w)

    # -- phases -------------------------------------------------------------------------------
    def _start_blend(self) -> None:
        if self.counters["cycles"] > 0 and self.config.transitions.blend_s > 0.0:
            self._blend_w = 1.0
            self.counters["blends"] += 1

    def _capture_reference(self) -> None:
        """q_ref = the current q: this cycle's output stores the link poses (``ref_R``, ``ref_t``)."""
        self._capture = True
        self.has_reference = True
        self.counters["recaptures"] += 1

    def _track_contact_point(self, inp: ControlInput) -> None:
        """Follow the estimated point; a switch of link or a jump is a new law input (blended)."""
        tr = self.config.transitions
        p, c = inp.p_link.tolist(), self.contact_p.tolist()
        d2 = (p[0] - c[0]) ** 2 + (p[1] - c[1]) ** 2 + (p[2] - c[2]) ** 2
        moved = inp.link != self.contact_link or math.sqrt(d2) > tr.same_contact_distance_m
        if moved and self.contact_link != 0:
            self.counters["link_switches"] += 1
            self._start_blend()
        self.contact_link = int(inp.link)
        self.contact_p[:] = inp.p_link

    def _step_impedance(self, inp: ControlInput, detected: bool) -> str:
        tr = self.config.transitions
        if detected:
            if self.phase != PHASE_CONTACT:
                if self.phase == PHASE_RELEASED:  # the old contact's return torque hands over
                    self._start_blend()
                if not self.has_reference or tr.recapture_on_new_contact:
                    self._capture_reference()
                self.contact_link = 0  # a new contact is not a "switch"
            self._track_contact_point(inp)
            self.phase = PHASE_CONTACT
        elif self.phase == PHASE_CONTACT:
            self.phase = PHASE_RELEASED
            self.counters["releases"] += 1
        if self.phase == PHASE_FREE:
            return "hold"
        return "impedance"

    def _step_force(self, inp: ControlInput, detected: bool, dt: float) -> str:
        g = self.config.force
        tr = self.config.transitions
        if detected:
            if self.phase != PHASE_CONTACT:
                self.contact_link = 0
                self.fade = 0.0
            self._track_contact_point(inp)
            self.phase = PHASE_CONTACT
            self.fade = min(1.0, self.fade + dt / max(tr.force_fade_s, 1e-9))
        elif self.phase == PHASE_CONTACT:
            # released: never push into empty space — F_d is dropped at once, joint hold here
            self.phase = PHASE_FREE
            self.fade = 0.0
            self.q_hold[:] = inp.q
            self.counters["releases"] += 1
        if self.phase == PHASE_FREE:
            self.F_d[:] = 0.0
            return "hold"
        F = inp.F_hat
        if g.compatible:
            f0, f1, f2 = F.tolist()
            n = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
            np.multiply(F, g.F_norm / max(n, tr.force_dir_min_n), out=self.F_d)
        else:
            self.F_d[:] = g.F_d
        if self.fade != 1.0:
            self.F_d *= self.fade
        return "force"

    @property
    def impedance_gains(self) -> ImpedanceGains:
        """The impedance gains the law uses: the configured ones, delay-compensated when enabled."""
        if self._imp_gains is None:
            g = self.config.impedance
            self._imp_gains = g if self.feedback_delay_s is None else delay_compensated(g, *self.feedback_delay_s)
        return self._imp_gains

    # -- diagnostics --------------------------------------------------------------------------
    @property
    def contact_active(self) -> bool:
        """True when a contact law ran this cycle (``ck`` holds the contact point)."""
        return self.law_active != "hold"

    @property
    def position_error(self) -> np.ndarray:
        """e = x_d − x_c [m] of the last impedance cycle."""
        return self._imp.error
