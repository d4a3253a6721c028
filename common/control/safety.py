"""The safety layer: the last thing every torque passes before it leaves the controller.

Order of the checks, every cycle (:meth:`SafetyLayer.filter`):

1. *Non-finite guard* — a NaN/inf in q, q̇, the contact point or the law's torque trips the guard.
   If q or q̇ themselves are not finite no model-based brake can be computed: the output ramps to
   zero (τ_FRI = 0 = the KRC's gravity-compensated float) at the torque-rate limit.
2. *Cartesian guard* — the monitored points (origins of ``guard_links``, the flange = link 7 origin,
   and the active contact point) must stay inside the axis-aligned ``box`` [m, world] and move
   slower than ``v_max`` [m/s]. It trips when a point is outside the box, when its velocity exceeds
   v_max, or when its position predicted ``horizon_s`` ahead (p + ṗ·horizon) leaves the box — the
   prediction is what stops the drift of section V-C *before* the arm leaves the box. Joint speed
   above ``qd_fraction``·qd_max or a joint within ``q_margin`` of its limit and moving outwards also
   trips it.
3. *Latched brake* — once tripped, the law's torque is replaced by the inertia-weighted joint brake
   τ = −M D_brake q̇ + C q̇ until :meth:`reset` is called (only accepted when every monitored point is
   back inside the box and slow); the trip reason is kept in ``reason``.
4. *Torque saturation* — uniform scaling so that |τ_i| ≤ tau_fraction · tau_max_i (direction kept).
5. *Torque-rate limit* — |τ_i − τ_i,prev| ≤ tau_rate_max_i · period.

Limits come from :class:`anycontact.common.robot_params.RobotParams` (never retyped here).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from anycontact.common.control import kernels as kern
from anycontact.common.control.gains import SafetyConfig

if TYPE_CHECKING:  # the model is only passed in: importing this module stays light (no Pinocchio)
    from anycontact.common.lwr_model import LwrModel
    from anycontact.common.robot_params import RobotParams

#: The names of :meth:`SafetyLayer.filter_args`' items, in order (the parameters of
#: :func:`~anycontact.common.control.kernels.safety_filter` after the contact point's velocity).
FILTER_ARGS: tuple[str, ...] = ("qd_limit", "q_lo", "q_hi", "cartesian", "guard_links", "lo", "hi", "v2_max", "horizon",
                                "brake", "tau_limit", "dtau_limit", "tau_prev", "out", "report")


class SafetyLayer:
    """Saturation, rate limit, non-finite and Cartesian/joint guards (see the module docstring)."""

    def __init__(self, params: RobotParams, config: SafetyConfig | None, period_s: float) -> None:
        self.params = params
        self.config = config or SafetyConfig()
        self.period_s = float(period_s)
        c = self.config
        self.box_min = np.asarray(c.box_min, dtype=float)
        self.box_max = np.asarray(c.box_max, dtype=float)
        if self.box_min.shape != (3,) or self.box_max.shape != (3,) or np.any(self.box_min >= self.box_max):
            raise ValueError("safety box: box_min and box_max must be 3-vectors with min < max")
        self.tau_limit = np.asarray(params.tau_max, dtype=float) * c.tau_fraction
        self.dtau_limit = np.asarray(params.tau_rate_max, dtype=float) * self.period_s
        self.qd_limit = np.asarray(params.qd_max, dtype=float) * c.qd_fraction
        self.q_lo = np.asarray(params.q_min, dtype=float) + c.q_margin
        self.q_hi = np.asarray(params.q_max, dtype=float) - c.q_margin
        n = params.n
        self.tau_prev = np.zeros(n)
        self.out = np.zeros(n)
        self._pred = np.zeros(3)
        self._guard_links = np.asarray(c.guard_links, dtype=np.int64)
        self._v2_max = float(c.v_max) ** 2
        self._where = np.zeros(1, dtype=np.int64)
        self._no_point = np.zeros(3)
        self._report = np.zeros(5, dtype=np.int64)
        self._filter_args: tuple | None = None
        self.tripped = False
        self.reason = ""
        self.counters = {"cycles": 0, "saturated": 0, "rate_limited": 0, "trips": 0, "non_finite": 0}

    # -- guard ------------------------------------------------------------------------------
    def _point_violation(self, p: np.ndarray, v: np.ndarray, what: str) -> str:
        """Why a monitored point violates the guard (the message of a trip)."""
        c = self.config
        if np.any(p < self.box_min) or np.any(p > self.box_max):
            return f"{what} outside the workspace box at {np.round(p, 3).tolist()}"
        speed = float(np.sqrt(v @ v))
        if speed > c.v_max:
            return f"{what} speed {speed:.3f} m/s > v_max {c.v_max} m/s"
        np.multiply(v, c.horizon_s, out=self._pred)
        self._pred += p
        if np.any(self._pred < self.box_min) or np.any(self._pred > self.box_max):
            return f"{what} would leave the workspace box within {c.horizon_s} s"
        return ""

    def check(self, model: LwrModel, contact_x: np.ndarray | None, contact_xd: np.ndarray | None) -> str:
        """The reason the guard must trip now ('' if none). ``model`` updated for this cycle.

        The conditions are tested by one compiled kernel (:func:`anycontact.common.control.kernels.
        safety_check`); the message is built only when one fails."""
        q, qd = model.q, model.qd
        has_contact = contact_x is not None and contact_xd is not None
        cx = contact_x if has_contact else self._no_point
        cxd = contact_xd if has_contact else self._no_point
        code = kern.safety_check(model.chain, q, qd, self.qd_limit, self.q_lo, self.q_hi,
                                 self.config.enabled_cartesian, self._guard_links, self.box_min, self.box_max,
                                 self._v2_max, float(self.config.horizon_s), has_contact, cx, cxd, self._where)
        return self._reason(model, code, int(self._where[0]), cx, cxd)

    def _reason(self, model: LwrModel, code: int, i: int, cx: np.ndarray, cxd: np.ndarray) -> str:
        """The message of a guard condition ``code`` of :func:`~anycontact.common.control.kernels.safety_check`."""
        q, qd = model.q, model.qd
        if code == kern.SAFE:
            return ""
        if code == kern.JOINT_SPEED:
            return f"joint {self.params.joint_names[i]} speed {qd[i]:.3f} rad/s above {self.qd_limit[i]:.3f}"
        if code == kern.JOINT_LIMIT:
            return f"joint {self.params.joint_names[i]} at {q[i]:.3f} rad moving into its limit"
        if code == kern.LINK_POINT:
            return self._point_violation(model.p[i], model.v[i], f"link {i} origin")
        return self._point_violation(cx, cxd, "contact point")

    def reset(self, model: LwrModel) -> str:
        """Clear a latched trip; refused (reason returned) while a guard condition still holds."""
        if not self.tripped:
            return ""
        r = self.check(model, None, None)
        if r:
            return f"guard not reset: {r}"
        self.tripped = False
        self.reason = ""
        return ""

    def trip(self, reason: str) -> None:
        if not self.tripped:
            self.tripped = True
            self.reason = reason
            self.counters["trips"] += 1

    # -- the filter -------------------------------------------------------------------------
    def filter(
        self,
        model: LwrModel,
        tau_law: np.ndarray,
        contact_x: np.ndarray | None = None,
        contact_xd: np.ndarray | None = None,
    ) -> np.ndarray:
        """The torque that may leave the controller this cycle [Nm] (``self.out``, reused)."""
        self.counters["cycles"] += 1
        has_contact = contact_x is not None and contact_xd is not None
        cx = contact_x if has_contact else self._no_point
        cxd = contact_xd if has_contact else self._no_point
        kern.safety_filter(self.tripped, model.chain, model.M, model.cq, model.q, model.qd, tau_law, has_contact, cx,
                           cxd, *self.filter_args())
        return self.after_filter(model, cx, cxd)

    def filter_args(self) -> tuple:
        """The layer's own arguments of :func:`anycontact.common.control.kernels.safety_filter` (after
        the contact point's velocity): limits, guard settings, the torque history, ``out``, the report."""
        if self._filter_args is None:  # the same arrays and settings every cycle: built once, in FILTER_ARGS' order
            c = self.config
            self._filter_args = (self.qd_limit, self.q_lo, self.q_hi, c.enabled_cartesian, self._guard_links,
                                 self.box_min, self.box_max, self._v2_max, float(c.horizon_s), float(c.brake_damping),
                                 self.tau_limit, self.dtau_limit, self.tau_prev, self.out, self._report)
        return self._filter_args

    def after_filter(self, model: LwrModel, cx: np.ndarray, cxd: np.ndarray) -> np.ndarray:
        """Latch a trip the filter's report names and count what it did; returns ``self.out``."""
        rep = self._report
        if not rep[1]:
            self.counters["non_finite"] += 1
            self.trip("non-finite input or torque")
        elif rep[2] != kern.SAFE:
            self.trip(self._reason(model, int(rep[2]), int(rep[3]), cx, cxd))
        if rep[4] & 1:
            self.counters["saturated"] += 1
        if rep[4] & 2:
            self.counters["rate_limited"] += 1
        return self.out
