"""In-process, lock-step closed loop: plant + contact estimate + controller + safety layer.

Used by the unit tests and by ``anycontact experiment ... --inprocess``. The same
:class:`~anycontact.experiments.definitions.Experiment` runs here and on the full stack. Plants:

- :class:`~anycontact.experiments.rigid_plant.RigidPlant` (rigid links, Pinocchio ABA) with the
  :mod:`~anycontact.experiments.hand` virtual human. The contact estimate is *ideal*: detected when
  the true force exceeds ``detect_threshold_n``, true link and point, F̂ = true force. This isolates
  the control laws from estimation errors; it is not the estimator.

Every cycle is recorded into preallocated arrays (:class:`Recording`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from anycontact.common.control.contact_law import ContactLaw
from anycontact.common.control.gains import ContactLawConfig, ControllerConfig
from anycontact.common.control.law import ControlInput, make_law
from anycontact.common.control.safety import SafetyConfig
from anycontact.common.control.stage import ControlStage
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams
from anycontact.experiments.hand import ScenarioContact, Segment
from anycontact.experiments.rigid_plant import RigidPlant


@dataclass
class Recording:
    """Per-cycle data of one run (world frame, SI units)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    tau: np.ndarray  # τ_FRI sent [Nm]
    residual: np.ndarray  # r [Nm] (ideal: J_cᵀ F)
    F_true: np.ndarray  # [N]
    F_hat: np.ndarray  # [N]
    F_d: np.ndarray  # effective desired force [N]
    x_true: np.ndarray  # true contact point of the human [m] (NaN when none)
    x_c: np.ndarray  # controlled contact point [m] (NaN when no contact law runs)
    xd_c: np.ndarray  # its velocity [m/s]
    x_d: np.ndarray  # its reference [m]
    err: np.ndarray  # x_d − x_c [m]
    link: np.ndarray  # contact link used by the controller (0 = none)
    true_link: np.ndarray  # link the human pushes (0 = none)
    detected: np.ndarray
    tripped: np.ndarray
    #: the robot service replaced the controller's command for this cycle with its deadline
    #: fallback (zero added torque + joint damping, then a joint-impedance hold); the stack backend's
    #: deadline misses, or the emulator backend's injected ones (``run_emulated(fallbacks=...)``)
    fallback: np.ndarray
    #: the KRC was not in torque command mode in this cycle although the run had started in it (a
    #: controlled stop of the KRC, e.g. FRI quality UNACCEPTABLE after > 2 answers missed in a row);
    #: the controller restarts when command mode is back. Only the stack backend has such cycles
    command_lost: np.ndarray
    phase: list[str] = field(default_factory=list)
    trip_reason: str = ""
    counters: dict[str, int] = field(default_factory=dict)
    #: backend-specific reports for summary.json (the stack's cycle timing: anycontact.experiments.timing)
    reports: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def allocate(cls, n: int, joints: int) -> Recording:
        """Preallocated arrays for ``n`` cycles of a robot with ``joints`` joints."""
        N = joints
        z = np.zeros
        nan3 = np.full((n, 3), np.nan)
        return cls(z(n), z((n, N)), z((n, N)), z((n, N)), z((n, N)), z((n, 3)), z((n, 3)), z((n, 3)),
                   nan3.copy(), nan3.copy(), nan3.copy(), nan3.copy(), nan3.copy(), z(n, dtype=int), z(n, dtype=int),
                   z(n, dtype=bool), z(n, dtype=bool), z(n, dtype=bool), z(n, dtype=bool))

    def record_controller(self, k: int, ctrl: Any, mode: str, detected: bool, tripped: bool) -> None:
        """Cycle ``k``'s controller side: F_d, the contact point it controls (while a contact law
        runs), x_d and the position error (impedance), its link and phase, detection and guard."""
        self.F_d[k] = ctrl.F_d
        if ctrl.contact_active:
            self.x_c[k] = ctrl.ck.x
            self.xd_c[k] = ctrl.ck.xd
            if mode == "impedance":
                self.x_d[k] = ctrl.x_d
                self.err[k] = ctrl.position_error
            self.link[k] = ctrl.contact_link
        self.detected[k] = detected
        self.tripped[k] = tripped
        self.phase.append(ctrl.phase)

    def trim(self, n: int) -> Recording:
        kw = {k: (v[:n] if isinstance(v, np.ndarray) else v) for k, v in vars(self).items()}
        kw["phase"] = self.phase[:n]
        kw["counters"] = dict(self.counters)
        kw["reports"] = dict(self.reports)
        return Recording(**kw)

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        out["phase"] = np.array(self.phase)
        return out


class _OverriddenLaw:
    """A law whose torque a test replaces (``run_rigid(law_override=...)``); the safety layer still applies."""

    def __init__(self, inner: Any, fn: Callable[[LwrModel, ControlInput, np.ndarray], np.ndarray]) -> None:
        self.inner, self.fn, self.name = inner, fn, inner.name

    def compute(self, model: LwrModel, inp: ControlInput) -> np.ndarray:
        return self.fn(model, inp, self.inner.compute(model, inp))

    def restart(self) -> None:
        self.inner.restart()

    def contact_point(self) -> tuple[np.ndarray, np.ndarray] | None:
        return self.inner.contact_point()


def run_rigid(
    params: RobotParams,
    q0: np.ndarray,
    config: ControllerConfig | dict[str, Any],
    segments: Sequence[Segment | ScenarioContact],
    duration_s: float,
    safety: SafetyConfig | None = None,
    period_s: float = 0.005,
    detect_threshold_n: float = 1.0,
    on_cycle: Callable[[int, int], None] | None = None,
    law_override: Callable[[LwrModel, ControlInput, np.ndarray], np.ndarray] | None = None,
) -> Recording:
    """Run ``duration_s`` of the closed loop on the rigid plant with an ideal contact estimate.

    ``config``: the contact law's configuration (a :class:`ControllerConfig` or a change request).
    The law runs without feedback-delay compensation and the stage without rotor inertia: the
    rigid plant has neither (its state is exact and answered at once). ``law_override`` (tests
    only) replaces the controller's torque, e.g. to show what a literal sign convention would do;
    the safety layer still applies.
    """
    plant = RigidPlant(params, q0, period_s=period_s)
    law = contact_law(config, params, period_s, compensate_feedback_delay=False)
    stage = ControlStage(params, law if law_override is None else _OverriddenLaw(law, law_override), period_s,
                         safety, model_rotor_inertia=False)
    ctrl, model, guard = law.ctrl, stage.model, stage.safety
    mode = law.config.mode
    n = round(duration_s / period_s)
    rec = Recording.allocate(n, params.n)
    inp = ControlInput(n=params.n)
    J = np.zeros((3, params.n))
    for k in range(n):
        t = plant.time
        seg = next((s for s in segments if s.active(t)), None)
        F = np.zeros(3)
        if isinstance(seg, ScenarioContact) and not seg.touched:  # scenario contact: touch now
            model.update(plant.q, plant.qd)
            seg.touch(model.data.oMi[seg.link].rotation, lambda p, s=seg: model.point_world(s.link, p).copy())
        if seg is not None:
            x, xd = plant.point(seg.link, np.asarray(seg.p_link, dtype=float))
            F = seg.force_at(t, x, xd)
        detected = seg is not None and float(np.linalg.norm(F)) > detect_threshold_n
        inp.t = t
        inp.q[:] = plant.q
        inp.qd[:] = plant.qd
        inp.detected = detected
        inp.link = seg.link if detected else 0
        inp.p_link[:] = seg.p_link if detected else 0.0
        inp.F_hat[:] = F if detected else 0.0
        tau = stage.step(inp)
        # record
        rec.t[k] = t
        rec.q[k] = plant.q
        rec.qd[k] = plant.qd
        rec.tau[k] = tau
        if seg is not None:
            rec.residual[k] = model.point_jacobian(seg.link, np.asarray(seg.p_link, float), out=J).T @ F
            rec.true_link[k] = seg.link
            rec.x_true[k] = x
        rec.F_true[k] = F
        rec.F_hat[k] = inp.F_hat
        rec.record_controller(k, ctrl, mode, detected, guard.tripped)
        plant.step(tau, [(seg.link, np.asarray(seg.p_link, float), F)] if seg is not None else [])
        if on_cycle is not None:
            on_cycle(k, n)
    rec.trip_reason = guard.reason
    rec.counters = {**ctrl.counters, **{f"safety_{k}": v for k, v in guard.counters.items()}}
    return rec


def contact_law(config: ControllerConfig | dict[str, Any], params: RobotParams, period_s: float,
                **table: Any) -> ContactLaw:
    """The ``contact`` law from a :class:`ControllerConfig` or a change request, plus table keys
    of :class:`ContactLawConfig` (e.g. ``compensate_feedback_delay``)."""
    if isinstance(config, ControllerConfig):
        law = make_law("contact", ContactLawConfig(**table), params, period_s)
        law.set_config(config)
        return law
    return make_law("contact", {**config, **table}, params, period_s)
