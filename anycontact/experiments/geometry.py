"""How well the arm is conditioned for an experiment's push: the figures a contact placement is chosen by.

For a contact (link, point, push direction d: the unit force on the robot, world frame) at joint
configuration q, with J_c the 3 x n positional contact Jacobian and M(q) the joint inertia:

* lever arm σ_d = 1 / √(dᵀ (J_c J_cᵀ)⁻¹ d) [m]: a residual error δr [Nm] becomes a force error of
  about δr / σ_d along d (σ_d lies between the smallest and largest singular value of J_c and is
  the smallest one when d is its direction); below the estimator's ``sigma_min`` (7 cm) the
  direction is not observable at all (rank < 3: F̂ loses that component);
* force-loop inertia Λ_d = 1 / (dᵀ J_c M⁻¹ J_cᵀ d) [kg], M = M(q) + diag(B) with the rotors' reflected
  inertia B (at this loop's ~1-3 Hz the motor moves with its link): the mass the force law moves along d. With
  the paper's force gains and a soft hand the loop's decay rate is ~ (K_d + K_f c) / (2 Λ_d), so a
  heavy direction rings for seconds after any disturbance (a burst of robot fallbacks).

:func:`push_conditioning` gives both at the start pose and after the arm has followed the hand
back by the contact's ``depth`` (dynamically consistent steps of the contact point along −d, as the
force law yields: what the receding hand of V-D does to the conditioning).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams
from anycontact.experiments.definitions import Experiment
from anycontact.hal.sim.human import ContactSpec, surface_geometry

FOLLOW_STEPS = 8  # steps of the follow motion (each depth / FOLLOW_STEPS along −d)


@dataclass(frozen=True)
class PushConditioning:
    """One contact's conditioning (module docstring): start pose and after following the hand."""

    link: int
    sigma: tuple[float, float, float]  # [m] singular values of J_c at the start pose
    sigma_d: float  # [m] lever arm along the push at the start pose
    lambda_d: float  # [kg] force-loop inertia along the push at the start pose
    sigma_min_followed: float  # [m] smallest singular value of J_c after following the hand
    sigma_d_followed: float  # [m] lever arm along the push after following the hand


def _inertia(model: LwrModel, params: RobotParams, q: np.ndarray) -> np.ndarray:
    return model.mass_matrix(q) + np.diag(np.asarray(params.rotor_inertia, dtype=float))


def _figures(model: LwrModel, params: RobotParams, q: np.ndarray, link: int, p: np.ndarray,
             d: np.ndarray) -> tuple[np.ndarray, float, float]:
    model.update(q, np.zeros_like(q))
    J = model.point_jacobian(link, p).copy()
    s = np.linalg.svd(J, compute_uv=False)
    JJt = J @ J.T
    sigma_d = float(1.0 / np.sqrt(d @ np.linalg.solve(JJt, d))) if s[-1] > 1e-6 else 0.0  # rank < 3: 0
    Minv_Jt = np.linalg.solve(_inertia(model, params, q), J.T)
    lam = float(1.0 / (d @ (J @ Minv_Jt) @ d))
    return s, sigma_d, lam


def push_conditioning(params: RobotParams, exp: Experiment, index: int,
                      model: LwrModel | None = None) -> PushConditioning:
    """Conditioning of contact ``index`` of ``exp`` (placed for ``params``: :meth:`Experiment.for_robot`)."""
    exp = exp.for_robot(params)
    c: dict[str, Any] = exp.contacts[index]
    model = model or LwrModel(params)
    q = np.radians(np.asarray(exp.start_deg(params), dtype=float))
    spec = ContactSpec.from_dict({**c, "t_start": 0.0})
    link = spec.link
    d = np.asarray(spec.direction, dtype=float)
    d = d / np.linalg.norm(d)
    model.update(q, np.zeros_like(q))
    p, _ = surface_geometry(params, spec, model.data.oMi[link].rotation)
    s0, sd0, lam0 = _figures(model, params, q, link, p, d)
    depth = float(c.get("depth", 0.0))
    for _ in range(FOLLOW_STEPS):
        model.update(q, np.zeros_like(q))
        J = model.point_jacobian(link, p).copy()
        Minv_Jt = np.linalg.solve(_inertia(model, params, q), J.T)
        q = q + Minv_Jt @ (np.linalg.pinv(J @ Minv_Jt) @ (-(depth / FOLLOW_STEPS) * d))
    s1, sd1, _ = _figures(model, params, q, link, p, d)
    return PushConditioning(link=link, sigma=(float(s0[0]), float(s0[1]), float(s0[2])), sigma_d=sd0,
                            lambda_d=lam0, sigma_min_followed=float(s1[-1]), sigma_d_followed=sd1)
