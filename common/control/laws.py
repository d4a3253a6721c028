"""The control laws of the seed paper, as plain numerical code (no I/O, no state but scratch arrays).

Every law returns the torque τ_FRI [Nm] *added* to the KRC's own gravity compensation (the LWR
compensates g(q) itself, section V), so the laws contain C q̇ but never g. Frames: world (robot
base). Inputs come from :class:`anycontact.common.lwr_model.LwrModel` (updated for this cycle) and
:class:`anycontact.common.control.contact_kinematics.ContactKinematics` (updated for the contact point).

With the inertia-weighted pseudoinverse J_c^# = M⁻¹ J_cᵀ Λ (eq. 4) the products in (28)/(29)
simplify exactly: M J_c^# = J_cᵀ Λ and M P = M − J_cᵀ Λ J_c. The laws are written in that form —
no 7x7 inverse, no M_d⁻¹ when M_d is the natural inertia:

- contact impedance (28), chosen M_d::

      τ = J_cᵀ [Λ M_d⁻¹ (K_p e − K_d ẋ_c + F̂_c) − F̂_c − Λ J̇_c q̇] − (M − J_cᵀ Λ J_c) K_N q̇ + C q̇

- contact impedance (28), M_d = Λ (natural, eq. 24): the F̂_c terms cancel (eq. 23 vanishes)::

      τ = J_cᵀ [K_p e − K_d ẋ_c − Λ J̇_c q̇] − (M − J_cᵀ Λ J_c) K_N q̇ + C q̇

- direct contact force control (29)::

      τ = J_cᵀ [Λ M_d⁻¹ (K_f (F̂_c − F_d) − K_d ẋ_c) − F̂_c − Λ J̇_c q̇] − (M − J_cᵀ Λ J_c) K_N q̇ + C q̇

Sign of the force error (documented deviation from the printed e_f = F_d − F̂_c)
-------------------------------------------------------------------------------
F̂_c and F_d are both the contact force *on the robot* (the convention of eqs. 3, 6, 7). Taken
literally, (27) M_d ẍ_c + K_d ẋ_c = K_f (F_d − F̂_c) has negative stiffness against any compliant
hand: pushed harder than F_d, the robot accelerates *into* the hand (see
``tests/test_controller_laws.py::test_force_sign_literal_is_unstable``). The behaviour the paper
reports — retraction from an X push in V-C, yielding when pushed harder and following a receding
hand in V-D — is that of M_d ẍ_c + K_d ẋ_c = K_f (F̂_c − F_d), i.e. (27) written for the force the
robot exerts on the human (−F̂_c) and its reference (−F_d). That is what is implemented; the
steady state F̂_c = F_d is the same.
"""

from __future__ import annotations

import numpy as np

from anycontact.common.control import kernels as kern
from anycontact.common.control.contact_kinematics import ContactKinematics
from anycontact.common.control.gains import ForceGains, HoldGains, ImpedanceGains
from anycontact.common.lwr_model import LwrModel


class _Scratch:
    def __init__(self, n: int) -> None:
        self.e = np.zeros(3)
        self._md_key: int | None = None
        self._md_inv = np.eye(3)

    def md_inv(self, M_d: np.ndarray) -> np.ndarray:
        """M_d⁻¹, recomputed only when a new (immutable) M_d array is given."""
        if self._md_key != id(M_d):
            self._md_inv[:] = np.linalg.inv(M_d)
            self._md_key = id(M_d)
        return self._md_inv

    def inertia(self, M_d: np.ndarray | None) -> tuple[np.ndarray, bool]:
        """(M_d⁻¹, True) for a chosen M_d; for the natural inertia (None) (a buffer the kernel does
        not read, False): the ``Md_inv, chosen_inertia`` arguments of the compiled laws."""
        if M_d is None:
            return self._md_inv, False
        return self.md_inv(M_d), True


class _ContactLaw:
    """What the two contact laws share: scratch, the cached M_d⁻¹ and one call of the compiled closed
    form (:func:`anycontact.common.control.kernels.contact_law`); a subclass names the law and its gain."""

    force_law: bool

    def __init__(self, n: int) -> None:
        self._s = _Scratch(n)

    def _gain(self, gains: ImpedanceGains | ForceGains) -> np.ndarray:
        raise NotImplementedError

    def compute(
        self,
        model: LwrModel,
        ck: ContactKinematics,
        target: np.ndarray,
        F_hat: np.ndarray,
        gains: ImpedanceGains | ForceGains,
        out: np.ndarray,
    ) -> np.ndarray:
        """τ_FRI [Nm] into ``out`` (n,) for ``target`` (the subclass says which) and ``F_hat`` [N]."""
        s = self._s
        md_inv, chosen = s.inertia(gains.M_d)
        kern.contact_law(self.force_law, model.M, model.cq, model.qd, ck.J, ck.Lam, ck.x, ck.xd, ck.jdot_qd, target,
                         F_hat, self._gain(gains), gains.K_d, gains.K_N, md_inv, chosen, out, s.e)
        return out


class ContactImpedanceLaw(_ContactLaw):
    """Generalized contact impedance, eq. (28), natural (24) or chosen M_d. x_d constant (V-A).

    :meth:`compute`'s ``target`` is x_d [m, world]; ``F_hat`` [N] is not read when M_d is natural."""

    force_law = False

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.error = self._s.e  # e = x_d − x_c of the last call [m]

    def _gain(self, gains: ImpedanceGains) -> np.ndarray:
        return gains.K_p


class ContactForceLaw(_ContactLaw):
    """Direct contact force control, eq. (29) (sign of e_f: see the module docstring).

    :meth:`compute`'s ``target`` is the desired contact force F_d [N, world, on the robot]."""

    force_law = True

    def __init__(self, n: int) -> None:
        super().__init__(n)
        self.force_error = self._s.e  # F̂_c − F_d of the last call [N]

    def _gain(self, gains: ForceGains) -> np.ndarray:
        return gains.K_f


class JointHoldLaw:
    """Inertia-weighted joint hold: τ = M (K_q (q_h − q) − D_q q̇) + C q̇.

    With K_q = 0 it is pure damping (a gravity-compensated float that comes to rest). Weighting by M
    gives every joint the same time constant, so the wrist (tiny inertia) stays stable at 5 ms.
    """

    def __init__(self, n: int) -> None:
        self.n = n

    def compute(self, model: LwrModel, q_hold: np.ndarray, gains: HoldGains, out: np.ndarray) -> np.ndarray:
        kern.joint_hold(model.M, model.cq, model.q, model.qd, q_hold, float(gains.K_q), float(gains.D_q), out)
        return out
