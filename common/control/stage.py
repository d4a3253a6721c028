"""The controller stage of the pipeline: model update → law → safety layer, one cycle, plain arrays.

Every path that controls the arm goes through :class:`ControlStage`: the controller service, the
in-process experiments and the benchmarks. Per cycle (:meth:`ControlStage.step`):

1. the rigid-link model is updated once at (q, q̇); optionally (``model_rotor_inertia``, default
   on) the torque loop's apparent rotor inertia B_θ is added to M's diagonal
   (:func:`apparent_rotor_inertia`), so every law and the safety brake see the inertia the arm
   really shows to τ_FRI;
2. entering torque mode restarts the law and the safety layer's torque history (no stale
   reference, no torque step);
3. a pending run-time change (:meth:`request`, any thread) is applied;
4. the law computes τ_FRI; 5. the :class:`~anycontact.common.control.safety.SafetyLayer` filters
it (non-finite guard, Cartesian/joint guard on the law's contact point and the watched links,
saturation, rate limit). The result is finite and inside the torque limits by construction.
"""

from __future__ import annotations

import threading
from operator import itemgetter
from typing import Any

import numpy as np

from anycontact.common.array_table import AddressTable, table_of
from anycontact.common.control import kernels as kern
from anycontact.common.control.contact_law import ContactLaw
from anycontact.common.control.gains import GainError, apply_request
from anycontact.common.control.law import ControlInput, Law
from anycontact.common.control.modes import OUTPUT_ARGS, ContactController
from anycontact.common.control.safety import FILTER_ARGS, SafetyConfig, SafetyLayer
from anycontact.common.kernels import model_terms
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams


def _picker(fields: tuple[str, ...], names: str) -> itemgetter:
    """An ``itemgetter`` of the items ``names`` (space-separated) of a tuple laid out as ``fields``."""
    return itemgetter(*(fields.index(n) for n in names.split()))


#: what :func:`~anycontact.common.control.kernels.control_cycle_at` takes as arguments (what the law
#: chose this cycle, the scalars), from the contact controller's output arguments and the safety
#: layer's filter arguments; every never-replaced array comes through the address table instead
_CYCLE_OUT = _picker(OUTPUT_ARGS, "law capture K_q D_q link max_apparent_mass rank_tol F_hat K_a K_d K_N Md_inv "
                                  "chosen_inertia error w")
_CYCLE_FILTER = _picker(FILTER_ARGS, "cartesian v2_max horizon brake")

def apparent_rotor_inertia(params: RobotParams) -> np.ndarray:
    """B_θ = B / (B/B_θ) [kg m²]: the rotor inertia the KRC's torque loop leaves visible.

    The added torque τ_FRI drives the links *and* the rotors: the torque controller (Albu-Schäffer
    et al.) shapes the reflected rotor inertia B down to B_θ = B / ``inertia_shaping`` but does not
    remove it, and at the frequencies of contact impedance (a few Hz, far below the joint-spring
    modes) θ ≈ q, so the arm responds like a rigid robot with inertia M(q) + diag(B_θ). At the
    wrist B_θ is 5-50 times the link inertia. Without it the controller's natural contact inertia
    is too light, and a chosen M_d is not obtained (measured on the emulator: ω_n of the V-B free
    response 36 % low on x). Both come from the robot-parameter file.
    """
    return np.asarray(params.rotor_inertia, dtype=float) / float(params.inertia_shaping)


class ControlStage:
    """Model, law and safety layer of one robot (not thread-safe but for :meth:`request`)."""

    def __init__(self, params: RobotParams, law: Law, period_s: float, safety: SafetyConfig | None = None,
                 model_rotor_inertia: bool = True) -> None:
        self.params = params
        self.law = law
        self.period_s = float(period_s)
        self.rotor = apparent_rotor_inertia(params) if model_rotor_inertia else None
        # M + diag(B_θ) after every update; the laws need C q̇, not the matrix: one Pinocchio call
        self.model = LwrModel(params, added_inertia=self.rotor, coriolis_matrix=False)
        self.safety = SafetyLayer(params, safety, period_s=period_s)
        self._was_torque_mode = False
        self._lock = threading.Lock()
        self._pending: Any = None
        self._pending_reset = False
        self._applied = threading.Event()
        self._reset_reply = ""
        self._refused = ""  # why the cycle refused the last pending configuration ("" = applied)
        #: the contact law's controller: its cycle takes the single-call path (:meth:`_step_contact`)
        self._contact: ContactController | None = law.ctrl if isinstance(law, ContactLaw) else None
        #: the address table of kernels.control_cycle_at (built on the first contact-law cycle) and its controller
        self._cycle_table: AddressTable | None = None
        self._cycle_table_of: ContactController | None = None

    # -- the cycle --------------------------------------------------------------------------------
    def step(self, inp: ControlInput) -> np.ndarray:
        """τ_FRI [Nm] for this cycle (the safety layer's output array, reused)."""
        if self._contact is not None:
            return self._step_contact(inp, self._contact)
        model = self.model
        model.update(inp.q, inp.qd)
        if inp.in_torque_mode and not self._was_torque_mode:
            self.law.restart()
            self.safety.tau_prev[:] = 0.0
        self._was_torque_mode = bool(inp.in_torque_mode)
        if self._pending is not None or self._pending_reset:
            self._take_pending()
        tau = self.law.compute(model, inp)
        cp = self.law.contact_point()
        return self.safety.filter(model, tau, *(cp if cp is not None else (None, None)))

    def _step_contact(self, inp: ControlInput, ctrl: ContactController) -> np.ndarray:
        """:meth:`step` for the contact law: the same stages with one compiled call after Pinocchio
        (:func:`anycontact.common.control.kernels.control_cycle`: model terms, the controller's output,
        the safety layer) around the controller's Python phase logic (:meth:`ContactController.plan`)."""
        model, safety = self.model, self.safety
        model.set_state(inp.q, inp.qd)
        model.dynamics()
        if inp.in_torque_mode and not self._was_torque_mode:
            self.law.restart()
            safety.tau_prev[:] = 0.0
        self._was_torque_mode = bool(inp.in_torque_mode)
        if self._pending is not None or self._pending_reset:
            model_terms(*model.terms_args())  # a guard reset checks this cycle's model (rare: computed twice)
            self._take_pending()
        ctrl.model = model
        law, detected = ctrl.plan(inp)
        safety.counters["cycles"] += 1
        out = ctrl.output_args(model, inp, law, detected)  # (law, chain, M, cq, q, qd, capture, ...)
        fa = safety.filter_args()
        if self._cycle_table is None or self._cycle_table_of is not ctrl:
            self._cycle_table = table_of(self.cycle_arrays(out))
            self._cycle_table_of = ctrl
        # the table holds every never-replaced array; what the law chose this cycle and the scalars are arguments
        rank = kern.control_cycle_at(self._cycle_table.table, model.coriolis_matrix, *_CYCLE_OUT(out), safety.tripped,
                                     *_CYCLE_FILTER(fa))
        ctrl.finish(rank)
        ck = ctrl.ck
        return safety.after_filter(model, ck.x if law != "hold" else safety._no_point,
                                   ck.xd if law != "hold" else safety._no_point)

    def cycle_arrays(self, out: tuple) -> list[np.ndarray]:
        """The arrays behind :data:`~anycontact.common.control.kernels.CYCLE_ARRAYS`, by name, from the
        model's terms, the contact controller's output arguments ``out`` and the safety layer's
        filter arguments (each created once and updated in place: the address table points at them)."""
        t, fa = self.model.terms_args(), self.safety.filter_args()
        by_name = dict(zip(("M_pin", "C_pin", "g_pin", "nle_pin", "q", "qd", "added_inertia"), t[:7], strict=True))
        by_name.update(zip(("z_offset", "axis", "M", "C", "g", "nle", "cq", "chain", "rot"), t[8:], strict=True))
        named_out = dict(zip(OUTPUT_ARGS, out, strict=True))
        named_fa = dict(zip(FILTER_ARGS, fa, strict=True))
        by_name.update((k, named_out[k]) for k in ("q_hold", "p_link", "tau_law", "tau", "delta", "ck_p_link", "x", "J",
                                                   "xd", "jdot_qd", "Minv_Jt", "A", "Lam", "scratch", "ref_R", "ref_t",
                                                   "x_d", "F_d"))
        by_name.update(box_min=named_fa["lo"], box_max=named_fa["hi"])
        by_name.update((k, named_fa[k]) for k in ("qd_limit", "q_lo", "q_hi", "guard_links", "tau_limit",
                                                  "dtau_limit", "tau_prev", "out", "report"))
        return [by_name[k] for k in kern.CYCLE_ARRAYS]

    # -- run-time changes (any thread) -----------------------------------------------------------
    def request(self, req: Any, wait_s: float = 0.2) -> dict[str, Any]:
        """Validate and queue a change request (see :mod:`anycontact.common.control.gains`); the
        reply object once the cycle took it (``applied``), or :class:`GainError` when refused."""
        law: Any = self.law
        if not isinstance(req, dict):
            raise GainError(f"request: expected an object, got {type(req).__name__}")
        changes = {k: v for k, v in req.items() if k != "reset_guard"}
        reset = req.get("reset_guard", False)
        if not isinstance(reset, bool):
            raise GainError("reset_guard: expected true or false")
        if not changes and not reset:
            raise GainError("request: empty; give a mode, gains or reset_guard")
        new = None
        if changes:
            if not hasattr(law, "set_config"):
                raise GainError(f"law {law.name!r} has no run-time configuration (only reset_guard)")
            with self._lock:
                base = self._pending if self._pending is not None else law.config
            new, _ = apply_request(base, changes)  # raises GainError; nothing changes then
            if hasattr(law, "validate_config"):
                law.validate_config(new)  # the law's own bounds and when it refuses a change
        with self._lock:
            if new is not None:
                self._pending = new
            self._pending_reset = self._pending_reset or reset
            self._applied.clear()
        applied = self._applied.wait(wait_s)
        reply: dict[str, Any] = {"ok": True, "applied": applied, **self.status()}
        if hasattr(law, "config_dict"):
            reply["config"] = law.config_dict() if new is None else _config_dict(new)
        if applied and self._refused:
            raise GainError(self._refused)
        if reset and applied and self._reset_reply:
            reply["ok"] = False
            reply["error"] = self._reset_reply
        return reply

    def status(self) -> dict[str, Any]:
        law: Any = self.law
        out = {"law": law.name, "guard_tripped": self.safety.tripped, "guard_reason": self.safety.reason}
        if hasattr(law, "status"):
            out.update(law.status())
        return out

    def _take_pending(self) -> None:
        with self._lock:
            cfg, reset = self._pending, self._pending_reset
            self._pending, self._pending_reset = None, False
        self._refused = ""
        if cfg is not None:
            try:  # checked again now: a contact may have begun since the request was validated
                if hasattr(self.law, "validate_config"):
                    self.law.validate_config(cfg)
                self.law.set_config(cfg)  # type: ignore[attr-defined]
            except GainError as exc:
                self._refused = str(exc)
        if reset:
            self._reset_reply = self.safety.reset(self.model)
        self._applied.set()


def _config_dict(cfg: Any) -> dict[str, Any]:
    from anycontact.common.control.gains import config_to_dict

    return config_to_dict(cfg)
