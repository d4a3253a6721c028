"""Compiled (numba) arithmetic of the controller's cycle: contact kinematics with the regularised
natural inertia, the paper's laws (28)/(29) in their closed form, the joint hold, the bumpless
blend, and the safety layer's checks and output filter. Each kernel computes the formula documented
in its module (:mod:`.contact_kinematics`, :mod:`.laws`, :mod:`.modes`, :mod:`.safety`); the
modules keep the mode and phase logic in Python. For the contact law the control stage's cycle after
Pinocchio is one call (:func:`control_cycle`). See :mod:`anycontact.common.kernels` for why.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.common.kernels import (
    CHAIN_ROWS,
    JIT,
    POS,
    VEL,
    all_finite,
    cholesky_solve,
    matmul,
    matvec,
    model_terms,
    point_kinematics,
    sym_eig3,
)

#: :func:`safety_check` results
SAFE, JOINT_SPEED, JOINT_LIMIT, LINK_POINT, CONTACT_POINT = 0, 1, 2, 3, 4


@nb.njit(**JIT)
def contact_kinematics(chain: np.ndarray, M: np.ndarray, qd: np.ndarray, link: int, p_link: np.ndarray,
                       max_apparent_mass: float, rank_tol: float, x: np.ndarray, J: np.ndarray, xd: np.ndarray,
                       jdot_qd: np.ndarray, Minv_Jt: np.ndarray, A: np.ndarray, Lam: np.ndarray,
                       scratch: np.ndarray) -> int:
    """x, J, ẋ, J̇ q̇ of the contact point, M⁻¹ J_cᵀ, A = J_c M⁻¹ J_cᵀ and Λ = A⁻¹ regularised
    (structural zeros truncated, directions lighter than 1/max_apparent_mass damped: see
    :mod:`.contact_kinematics`). ``scratch`` (n, n + 3). Returns the rank."""
    n = M.shape[0]
    point_kinematics(chain, qd, link, p_link, x, J, xd, jdot_qd)
    L = scratch[:, :n]
    Jt = scratch[:, n:n + 3]
    for i in range(n):
        for c in range(3):
            Jt[i, c] = J[c, i]
    if not cholesky_solve(M, Jt, L, Minv_Jt):
        for i in range(n):
            for c in range(3):
                Minv_Jt[i, c] = 0.0
    matmul(J, Minv_Jt, A)
    for i in range(3):  # symmetrise against round-off
        for j in range(i + 1, 3):
            m = 0.5 * (A[i, j] + A[j, i])
            A[i, j] = m
            A[j, i] = m
    w = np.empty(3)
    V = np.empty((3, 3))
    sym_eig3(A, w, V)
    top = w[2] if w[2] > 0.0 else 0.0
    eps = 1.0 / max_apparent_mass
    inv = np.zeros(3)
    rank = 0
    for i in range(3):
        a = w[i]
        if top <= 0.0 or a <= rank_tol * top:
            continue
        rank += 1
        inv[i] = 1.0 / a if a >= eps else a / (eps * eps)
    for i in range(3):
        for j in range(3):
            Lam[i, j] = V[i, 0] * inv[0] * V[j, 0] + V[i, 1] * inv[1] * V[j, 1] + V[i, 2] * inv[2] * V[j, 2]
    return rank


@nb.njit(**JIT)
def _mat3_vec(A: np.ndarray, v0: float, v1: float, v2: float, out: np.ndarray) -> None:
    for i in range(3):
        out[i] = A[i, 0] * v0 + A[i, 1] * v1 + A[i, 2] * v2


@nb.njit(**JIT)
def contact_law(force_law: bool, M: np.ndarray, cq: np.ndarray, qd: np.ndarray, J: np.ndarray, Lam: np.ndarray,
                x: np.ndarray, xd: np.ndarray, jdot_qd: np.ndarray, target: np.ndarray, F_hat: np.ndarray,
                K_a: np.ndarray, K_d: np.ndarray, K_N: np.ndarray, Md_inv: np.ndarray, chosen_inertia: bool,
                out: np.ndarray, error: np.ndarray) -> None:
    """τ_FRI of the contact laws (see :mod:`.laws`), into ``out``:

    impedance (``force_law`` False, target = x_d, K_a = K_p; error = x_d − x_c)::

        τ = J_cᵀ [Λ M_d⁻¹ (K_p e − K_d ẋ_c + F̂) − F̂ − Λ J̇_c q̇] − (M − J_cᵀ Λ J_c) K_N q̇ + C q̇
        (natural inertia: J_cᵀ [K_p e − K_d ẋ_c − Λ J̇_c q̇] − ... )

    force (``force_law`` True, target = F_d, K_a = K_f; error = F̂ − F_d)::

        τ = J_cᵀ [Λ M_d⁻¹ (K_f (F̂ − F_d) − K_d ẋ_c) − F̂ − Λ J̇_c q̇] − (M − J_cᵀ Λ J_c) K_N q̇ + C q̇
        (natural inertia: the bracket's first term without Λ M_d⁻¹)
    """
    n = qd.shape[0]
    if force_law:
        for i in range(3):
            error[i] = F_hat[i] - target[i]
    else:
        for i in range(3):
            error[i] = target[i] - x[i]
    f = np.empty(3)
    t3 = np.empty(3)
    for i in range(3):
        f[i] = (K_a[i, 0] * error[0] + K_a[i, 1] * error[1] + K_a[i, 2] * error[2]
                - (K_d[i, 0] * xd[0] + K_d[i, 1] * xd[1] + K_d[i, 2] * xd[2]))
    if force_law:
        if chosen_inertia:
            _mat3_vec(Md_inv, f[0], f[1], f[2], t3)
            _mat3_vec(Lam, t3[0], t3[1], t3[2], f)
        for i in range(3):
            f[i] -= F_hat[i]
    elif chosen_inertia:
        for i in range(3):
            f[i] += F_hat[i]
        _mat3_vec(Md_inv, f[0], f[1], f[2], t3)
        _mat3_vec(Lam, t3[0], t3[1], t3[2], f)
        for i in range(3):
            f[i] -= F_hat[i]
    _mat3_vec(Lam, jdot_qd[0], jdot_qd[1], jdot_qd[2], t3)
    for i in range(3):
        f[i] -= t3[i]
    # null-space damping and Coriolis: −(M − Jᵀ Λ J) K_N q̇ + C q̇
    kq = np.empty(n)
    matvec(K_N, qd, kq)
    jk = np.empty(3)
    matvec(J, kq, jk)
    _mat3_vec(Lam, jk[0], jk[1], jk[2], t3)
    for i in range(n):
        s = J[0, i] * (f[0] + t3[0]) + J[1, i] * (f[1] + t3[1]) + J[2, i] * (f[2] + t3[2])
        mk = 0.0
        for j in range(n):
            mk += M[i, j] * kq[j]
        out[i] = s - mk + cq[i]


@nb.njit(**JIT)
def joint_hold(M: np.ndarray, cq: np.ndarray, q: np.ndarray, qd: np.ndarray, q_hold: np.ndarray, K_q: float,
               D_q: float, out: np.ndarray) -> None:
    """Inertia-weighted joint hold τ = M (K_q (q_h − q) − D_q q̇) + C q̇ into ``out``."""
    n = q.shape[0]
    a = np.empty(n)
    for i in range(n):
        a[i] = (q_hold[i] - q[i]) * K_q - D_q * qd[i]
    matvec(M, a, out)
    for i in range(n):
        out[i] += cq[i]


@nb.njit(**JIT)
def blend(tau: np.ndarray, tau_law: np.ndarray, delta: np.ndarray, w: float) -> None:
    """Bumpless transfer τ = τ_law + w Δ (``w`` ≥ 1: the blend's first cycle, Δ = τ_prev − τ_law)."""
    n = tau.shape[0]
    if w >= 1.0:
        for i in range(n):
            delta[i] = tau[i] - tau_law[i]
    if w > 0.0:
        for i in range(n):
            tau[i] = delta[i] * w + tau_law[i]
    else:
        for i in range(n):
            tau[i] = tau_law[i]


#: what :func:`controller_output` computes (the law the contact controller runs this cycle)
LAW_HOLD, LAW_IMPEDANCE, LAW_FORCE = 0, 1, 2


@nb.njit(**JIT)
def controller_output(law: int, chain: np.ndarray, M: np.ndarray, cq: np.ndarray, q: np.ndarray, qd: np.ndarray,
                      capture: bool, q_hold: np.ndarray, K_q: float, D_q: float, link: int, p_link: np.ndarray,
                      max_apparent_mass: float, rank_tol: float, ck_p_link: np.ndarray, x: np.ndarray, J: np.ndarray,
                      xd: np.ndarray, jdot_qd: np.ndarray, Minv_Jt: np.ndarray, A: np.ndarray, Lam: np.ndarray,
                      scratch: np.ndarray, ref_R: np.ndarray, ref_t: np.ndarray, x_d: np.ndarray, F_d: np.ndarray,
                      F_hat: np.ndarray, K_a: np.ndarray, K_d: np.ndarray, K_N: np.ndarray, Md_inv: np.ndarray,
                      chosen_inertia: bool, error: np.ndarray, tau_law: np.ndarray, tau: np.ndarray,
                      delta: np.ndarray, w: float) -> int:
    """The contact controller's arithmetic of one cycle, in one call (the mode and phase logic that
    chose ``law`` stays in :class:`~anycontact.common.control.modes.ContactController`):

    - LAW_HOLD: :func:`joint_hold` at ``q_hold``;
    - LAW_IMPEDANCE: x_d = R_ref p + t_ref of the point on ``link`` at the reference
      configuration, :func:`contact_kinematics`, :func:`contact_law` (eq. 28, K_a = K_p);
    - LAW_FORCE: :func:`contact_kinematics`, :func:`contact_law` (eq. 29, target F_d, K_a = K_f);

    then the bumpless :func:`blend` into ``tau`` with weight ``w``. ``capture`` first stores every
    link's pose (``chain``) as the reference configuration (``ref_R``, ``ref_t``). Returns the
    contact kinematics' rank (-1: none computed)."""
    if capture:
        for k in range(ref_R.shape[0]):
            for i in range(3):
                ref_t[k, i] = chain[k, POS, i]
                for j in range(3):
                    ref_R[k, i, j] = chain[k, i, j]
    rank = -1
    if law == LAW_HOLD:
        joint_hold(M, cq, q, qd, q_hold, K_q, D_q, tau_law)
    else:
        for i in range(3):
            ck_p_link[i] = p_link[i]
        if law == LAW_IMPEDANCE:
            for i in range(3):
                x_d[i] = (ref_R[link, i, 0] * p_link[0] + ref_R[link, i, 1] * p_link[1]
                          + ref_R[link, i, 2] * p_link[2]) + ref_t[link, i]
        rank = contact_kinematics(chain, M, qd, link, ck_p_link, max_apparent_mass, rank_tol, x, J, xd, jdot_qd,
                                  Minv_Jt, A, Lam, scratch)
        contact_law(law == LAW_FORCE, M, cq, qd, J, Lam, x, xd, jdot_qd, F_d if law == LAW_FORCE else x_d, F_hat,
                    K_a, K_d, K_N, Md_inv, chosen_inertia, tau_law, error)
    blend(tau, tau_law, delta, w)
    return rank


@nb.njit(**JIT)
def _point_ok(px: float, py: float, pz: float, vx: float, vy: float, vz: float, lo: np.ndarray, hi: np.ndarray,
              v2_max: float, horizon: float) -> bool:
    if px < lo[0] or py < lo[1] or pz < lo[2] or px > hi[0] or py > hi[1] or pz > hi[2]:
        return False
    if vx * vx + vy * vy + vz * vz > v2_max:
        return False
    qx, qy, qz = px + vx * horizon, py + vy * horizon, pz + vz * horizon
    return not (qx < lo[0] or qy < lo[1] or qz < lo[2] or qx > hi[0] or qy > hi[1] or qz > hi[2])


@nb.njit(**JIT)
def safety_check(chain: np.ndarray, q: np.ndarray, qd: np.ndarray, qd_limit: np.ndarray, q_lo: np.ndarray,
                 q_hi: np.ndarray, cartesian: bool, guard_links: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 v2_max: float, horizon: float, contact: bool, cx: np.ndarray, cxd: np.ndarray,
                 where: np.ndarray) -> int:
    """The safety layer's guard conditions (see :mod:`.safety`): the first violated one as a code
    (SAFE, JOINT_SPEED, JOINT_LIMIT, LINK_POINT, CONTACT_POINT), ``where[0]`` = the joint or link."""
    n = q.shape[0]
    for i in range(n):
        if abs(qd[i]) > qd_limit[i]:
            # the joint with the largest speed ratio (as the message names it)
            best, ratio = 0, -1.0
            for j in range(n):
                r = abs(qd[j]) / qd_limit[j]
                if r > ratio:
                    best, ratio = j, r
            where[0] = best
            return JOINT_SPEED
    for i in range(n):
        if (q[i] < q_lo[i] and qd[i] < 0.0) or (q[i] > q_hi[i] and qd[i] > 0.0):
            where[0] = i
            return JOINT_LIMIT
    if not cartesian:
        return SAFE
    for g in range(guard_links.shape[0]):
        k = guard_links[g]
        if not _point_ok(chain[k, POS, 0], chain[k, POS, 1], chain[k, POS, 2], chain[k, VEL, 0], chain[k, VEL, 1],
                         chain[k, VEL, 2], lo, hi, v2_max, horizon):
            where[0] = k
            return LINK_POINT
    if contact and not _point_ok(cx[0], cx[1], cx[2], cxd[0], cxd[1], cxd[2], lo, hi, v2_max, horizon):
        where[0] = 0
        return CONTACT_POINT
    return SAFE


@nb.njit(**JIT)
def safety_output(mode: int, M: np.ndarray, cq: np.ndarray, qd: np.ndarray, tau_law: np.ndarray, brake: float,
                  tau_limit: np.ndarray, dtau_limit: np.ndarray, tau_prev: np.ndarray, out: np.ndarray) -> int:
    """What leaves the safety layer (see :mod:`.safety`): ``mode`` 0 = the law's torque, 1 = the
    latched brake −brake·M q̇ + C q̇ (``cq`` = C q̇), 2 = zero (the state itself is not finite); then the uniform
    saturation at ``tau_limit`` and the rate limit against ``tau_prev`` (updated). Returns the bit
    flags 1 = saturated, 2 = rate limited."""
    n = qd.shape[0]
    if mode == 2:
        for i in range(n):
            out[i] = 0.0
    elif mode == 1:
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += M[i, j] * qd[j]
            out[i] = s * -brake + cq[i]
    else:
        for i in range(n):
            out[i] = tau_law[i]
    flags = 0
    ratio = 0.0
    for i in range(n):
        r = abs(out[i]) / tau_limit[i]
        if r > ratio:
            ratio = r
    if ratio > 1.0:
        for i in range(n):
            out[i] /= ratio
        flags |= 1
    limited = False
    for i in range(n):
        d = out[i] - tau_prev[i]
        if abs(d) > dtau_limit[i]:
            limited = True
    if limited:
        for i in range(n):
            d = out[i] - tau_prev[i]
            if d > dtau_limit[i]:
                d = dtau_limit[i]
            elif d < -dtau_limit[i]:
                d = -dtau_limit[i]
            out[i] = tau_prev[i] + d
        flags |= 2
    for i in range(n):
        if not math.isfinite(out[i]):  # cannot happen after the checks above; belt and braces
            for j in range(n):
                out[j] = 0.0
            break
    for i in range(n):
        tau_prev[i] = out[i]
    return flags


@nb.njit(**JIT)
def safety_filter(tripped: bool, chain: np.ndarray, M: np.ndarray, cq: np.ndarray, q: np.ndarray, qd: np.ndarray,
                  tau_law: np.ndarray, contact: bool, cx: np.ndarray, cxd: np.ndarray, qd_limit: np.ndarray,
                  q_lo: np.ndarray, q_hi: np.ndarray, cartesian: bool, guard_links: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray, v2_max: float, horizon: float, brake: float, tau_limit: np.ndarray,
                  dtau_limit: np.ndarray, tau_prev: np.ndarray, out: np.ndarray, report: np.ndarray) -> None:
    """The whole safety layer of one cycle (see :mod:`.safety`) in one call: the non-finite guard,
    the guard conditions (only while not ``tripped``), then :func:`safety_output` with the brake once
    tripped (now or before). ``report`` (int64): [state finite, inputs finite, guard code, where,
    output flags]; the caller latches the trip and names the reason."""
    state_ok = all_finite(q) and all_finite(qd)
    inputs_ok = state_ok and all_finite(tau_law)
    if contact and not (all_finite(cx) and all_finite(cxd)):
        inputs_ok = False
    code = SAFE
    where = np.zeros(1, dtype=np.int64)
    trip = tripped or not inputs_ok
    if state_ok and not trip:
        code = safety_check(chain, q, qd, qd_limit, q_lo, q_hi, cartesian, guard_links, lo, hi, v2_max, horizon,
                            contact, cx, cxd, where)
        trip = code != SAFE
    mode = 2 if not state_ok else (1 if trip else 0)
    flags = safety_output(mode, M, cq, qd, tau_law, brake, tau_limit, dtau_limit, tau_prev, out)
    report[0] = 1 if state_ok else 0
    report[1] = 1 if inputs_ok else 0
    report[2] = code
    report[3] = where[0]
    report[4] = flags


#: :func:`command_reject` results (the guard's reasons, :mod:`.command_guard`)
CMD_OK, CMD_NON_FINITE, CMD_TORQUE_LIMIT, CMD_RATE_LIMIT = 0, 1, 2, 3


@nb.njit(**JIT)
def control_cycle(M_pin: np.ndarray, C_pin: np.ndarray, g_pin: np.ndarray, nle_pin: np.ndarray, q: np.ndarray,
                  qd: np.ndarray, added_inertia: np.ndarray, with_c: bool, z_offset: np.ndarray, axis: np.ndarray,
                  M: np.ndarray, C: np.ndarray, g: np.ndarray, nle: np.ndarray, cq: np.ndarray, chain: np.ndarray,
                  rot: np.ndarray,
                  law: int, capture: bool, q_hold: np.ndarray, K_q: float, D_q: float, link: int,
                  p_link: np.ndarray, max_apparent_mass: float, rank_tol: float, ck_p_link: np.ndarray, x: np.ndarray,
                  J: np.ndarray, xd: np.ndarray, jdot_qd: np.ndarray, Minv_Jt: np.ndarray, A: np.ndarray,
                  Lam: np.ndarray, scratch: np.ndarray, ref_R: np.ndarray, ref_t: np.ndarray, x_d: np.ndarray,
                  F_d: np.ndarray, F_hat: np.ndarray, K_a: np.ndarray, K_d: np.ndarray, K_N: np.ndarray,
                  Md_inv: np.ndarray, chosen_inertia: bool, error: np.ndarray, tau_law: np.ndarray, tau: np.ndarray,
                  delta: np.ndarray, w: float,
                  tripped: bool, qd_limit: np.ndarray, q_lo: np.ndarray, q_hi: np.ndarray, cartesian: bool,
                  guard_links: np.ndarray, box_min: np.ndarray, box_max: np.ndarray, v2_max: float, horizon: float,
                  brake: float, tau_limit: np.ndarray, dtau_limit: np.ndarray, tau_prev: np.ndarray, out: np.ndarray,
                  report: np.ndarray) -> int:
    """The control stage's whole cycle after Pinocchio (``*_pin`` at (q, q̇)) for the contact law, in
    one call: the model's terms and chain (:func:`~anycontact.common.kernels.model_terms`), the
    contact controller's output (:func:`controller_output`) and the safety layer
    (:func:`safety_filter`, on the contact point when a contact law ran). Returns the rank of
    :func:`controller_output`; the safety layer's result is ``out`` and ``report``."""
    model_terms(M_pin, C_pin, g_pin, nle_pin, q, qd, added_inertia, with_c, z_offset, axis, M, C, g, nle, cq, chain,
                rot)
    rank = controller_output(law, chain, M, cq, q, qd, capture, q_hold, K_q, D_q, link, p_link, max_apparent_mass,
                             rank_tol, ck_p_link, x, J, xd, jdot_qd, Minv_Jt, A, Lam, scratch, ref_R, ref_t, x_d, F_d,
                             F_hat, K_a, K_d, K_N, Md_inv, chosen_inertia, error, tau_law, tau, delta, w)
    safety_filter(tripped, chain, M, cq, q, qd, tau, law != LAW_HOLD, x, xd, qd_limit, q_lo, q_hi, cartesian,
                  guard_links, box_min, box_max, v2_max, horizon, brake, tau_limit, dtau_limit, tau_prev, out, report)
    return rank


#: the arrays of :func:`control_cycle` that its owners never replace, in the order of the address
#: table :func:`control_cycle_at` reads (anycontact.common.array_table; ControlStage builds it once)
_CYCLE_NAMES = (
    "M_pin C_pin g_pin nle_pin q qd added_inertia z_offset axis M C g nle cq chain rot q_hold p_link "
    "ck_p_link x J xd jdot_qd Minv_Jt A Lam scratch ref_R ref_t x_d F_d tau_law tau delta qd_limit q_lo "
    "q_hi guard_links box_min box_max tau_limit dtau_limit tau_prev out report")
CYCLE_ARRAYS = tuple(_CYCLE_NAMES.split())


@nb.njit(**JIT)
def control_cycle_at(tab: np.ndarray, with_c: bool, law: int, capture: bool, K_q: float, D_q: float, link: int,
                     max_apparent_mass: float, rank_tol: float, F_hat: np.ndarray, K_a: np.ndarray, K_d: np.ndarray,
                     K_N: np.ndarray, Md_inv: np.ndarray, chosen_inertia: bool, error: np.ndarray, w: float,
                     tripped: bool, cartesian: bool, v2_max: float, horizon: float, brake: float) -> int:
    """:func:`control_cycle` with its 45 never-replaced arrays read from the address table
    ``tab`` (:data:`CYCLE_ARRAYS`): what the law chose this cycle (its gains, F̂, the error array)
    and the scalars stay arguments (see :mod:`anycontact.common.array_table` for why)."""
    return control_cycle(at.f64_2d_f(tab, 0), at.f64_2d_f(tab, 1), at.f64_1d(tab, 2), at.f64_1d(tab, 3),
                         at.f64_1d(tab, 4), at.f64_1d(tab, 5), at.f64_1d(tab, 6), with_c, at.f64_1d(tab, 7),
                         at.f64_2d(tab, 8), at.f64_2d(tab, 9), at.f64_2d(tab, 10), at.f64_1d(tab, 11),
                         at.f64_1d(tab, 12), at.f64_1d(tab, 13), at.f64_3d(tab, 14), at.f64_2d(tab, 15), law, capture,
                         at.f64_1d(tab, 16), K_q, D_q, link, at.f64_1d(tab, 17), max_apparent_mass, rank_tol,
                         at.f64_1d(tab, 18), at.f64_1d(tab, 19), at.f64_2d(tab, 20), at.f64_1d(tab, 21),
                         at.f64_1d(tab, 22), at.f64_2d(tab, 23), at.f64_2d(tab, 24), at.f64_2d(tab, 25),
                         at.f64_2d(tab, 26), at.f64_3d(tab, 27), at.f64_2d(tab, 28), at.f64_1d(tab, 29),
                         at.f64_1d(tab, 30), F_hat, K_a, K_d, K_N, Md_inv, chosen_inertia, error, at.f64_1d(tab, 31),
                         at.f64_1d(tab, 32), at.f64_1d(tab, 33), w, tripped, at.f64_1d(tab, 34), at.f64_1d(tab, 35),
                         at.f64_1d(tab, 36), cartesian, at.i64_1d(tab, 37), at.f64_1d(tab, 38), at.f64_1d(tab, 39),
                         v2_max, horizon, brake, at.f64_1d(tab, 40), at.f64_1d(tab, 41), at.f64_1d(tab, 42),
                         at.f64_1d(tab, 43), at.i64_1d(tab, 44))


@nb.njit(**JIT)
def command_reject(tau: np.ndarray, tau_max: np.ndarray, last_tau: np.ndarray, rate_bound: np.ndarray) -> int:
    """Why the robot must refuse a controller's torque command (0 = it may be sent): not finite,
    |τ| above τ_max, or |τ − τ_last_sent| above the rate bound, checked in this order."""
    n = tau_max.shape[0]
    if tau.shape[0] != n:
        return CMD_NON_FINITE
    for i in range(n):
        if not math.isfinite(tau[i]):
            return CMD_NON_FINITE
    for i in range(n):
        if abs(tau[i]) > tau_max[i]:
            return CMD_TORQUE_LIMIT
    for i in range(n):
        if abs(tau[i] - last_tau[i]) > rate_bound[i]:
            return CMD_RATE_LIMIT
    return CMD_OK


@nb.njit(**JIT)
def _clip_finite(a: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    for i in range(a.shape[0]):
        x = a[i] if math.isfinite(a[i]) else 0.0
        a[i] = min(max(x, lo[i]), hi[i])


@nb.njit(**JIT)
def clamp_command(tau: np.ndarray, pos: np.ndarray, stiff: np.ndarray, damp: np.ndarray, last_tau: np.ndarray,
                  rate_step: np.ndarray, tau_max: np.ndarray, q_min: np.ndarray, q_max: np.ndarray,
                  stiff_max: float, damp_max: float) -> None:
    """The robot's last clamp (see :mod:`.command_guard`): non-finite values become 0, then the
    torque rate against the last value sent, the torque, position, stiffness and damping limits;
    ``last_tau`` becomes the clamped torque."""
    n = tau.shape[0]
    for i in range(n):
        t = tau[i] if math.isfinite(tau[i]) else 0.0
        d = min(max(t - last_tau[i], -rate_step[i]), rate_step[i])
        t = last_tau[i] + d
        t = min(max(t, -tau_max[i]), tau_max[i])
        tau[i] = t
        last_tau[i] = t
    _clip_finite(pos, q_min, q_max)
    for i in range(n):
        s = stiff[i] if math.isfinite(stiff[i]) else 0.0
        stiff[i] = min(max(s, 0.0), stiff_max)
        d = damp[i] if math.isfinite(damp[i]) else 0.0
        damp[i] = min(max(d, 0.0), damp_max)


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module once."""
    n = 7
    chain, eye, z = np.zeros((n + 1, CHAIN_ROWS, 3)), np.eye(n), np.zeros(n)
    v3, m3, J = np.zeros(3), np.eye(3), np.zeros((3, n))
    contact_kinematics(chain, eye, z, 3, v3, 1000.0, 1e-9, v3.copy(), J, v3.copy(), v3.copy(), np.zeros((n, 3)),
                       m3.copy(), m3.copy(), np.zeros((n, n + 3)))
    contact_law(True, eye, z, z, J, m3, v3, v3, v3, v3, v3, m3, m3, eye, m3, True, z.copy(), v3.copy())
    joint_hold(eye, z, z, z, z, 1.0, 1.0, z.copy())
    blend(z.copy(), z, z.copy(), 0.5)
    safety_check(chain, z, z, np.ones(n), -np.ones(n), np.ones(n), True, np.array([3, 4], dtype=np.int64), -v3 - 1,
                 v3 + 1, 1.0, 0.1, True, v3, v3, np.zeros(1, dtype=np.int64))
    safety_output(0, eye, z, z, z, 20.0, np.ones(n), np.ones(n), z.copy(), z.copy())
    command_reject(z, np.ones(n), z, np.ones(n))
    clamp_command(z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), np.ones(n), np.ones(n), -np.ones(n), np.ones(n),
                  1.0, 1.0)
    safety_filter(False, chain, eye, z, z, z, z, True, v3, v3, np.ones(n), -np.ones(n), np.ones(n), True,
                  np.array([3, 4], dtype=np.int64), -v3 - 1, v3 + 1, 1.0, 0.1, 20.0, np.ones(n), np.ones(n), z.copy(),
                  z.copy(), np.zeros(5, dtype=np.int64))
