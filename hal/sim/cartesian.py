"""The KRC's Cartesian impedance law (FRI strategy 20), compiled, shared by both integrators.

Per torque-loop tick, at the link positions q and velocities q̇ (units m, rad, N, Nm; all vectors
in the task frame = the robot base frame, reference point the flange, see the README's FRI notes):

    e = [p_d − p ; rotvec(R_d Rᵀ)],   ẋ = J q̇,   F = K ⊙ e − D ⊙ ẋ + F_FRI
    τ_null = (I − Jᵀ Λ J M⁻¹) (k_n ⊙ (q_n − q) − d_n ⊙ q̇),   Λ = (J M⁻¹ Jᵀ + λ I)⁻¹
    u = Jᵀ F + τ_null + g_nom(q)

with (R_d, p_d) the commanded ``cartPos`` (p_d ramped linearly over the period from the previous
command, as the KRC interpolates joint commands; R_d held), K the ``cartStiffness`` and D the physical damping from
``cartDamping`` (:func:`cartesian_damping`), F_FRI the ``addTcpFT`` wrench, J the world-aligned
flange Jacobian and M, g_nom the KRC's nominal model. The null-space term is a joint spring
around q_n (the commanded ``jntPos`` with JNTPOS, else the position held when command mode
started) projected with the dynamically consistent projector (Albu-Schäffer, Ott, Hirzinger 2007),
so it does not disturb the Cartesian behaviour; λ = 1e-6 regularises Λ near singularities.

Vector layout inside the emulator: [x, y, z, rx, ry, rz] (translation, then rotation about the
base axes). FRI's wire layout is [X, Y, Z, A(Rz), B(Ry), C(Rx)] for stiffness and damping and
[Fx, Fy, Fz, Tz, Ty, Tx] for wrenches: :func:`fri_to_xyz` converts.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from anycontact.common.kernels import matmul, matvec
from anycontact.hal.sim import rigid_body as rb

#: λ of the regularised Cartesian inertia (J M⁻¹ Jᵀ + λ I)⁻¹ [1/kg]
LAMBDA_REG = 1e-6
#: offsets in the packed Cartesian target array (see :class:`anycontact.hal.sim.torque_loop.KrcTorqueControl`)
CT_R, CT_P, CT_PFROM, CT_K, CT_D, CT_F = 0, 9, 12, 15, 21, 27
CT_SIZE = 33


def fri_to_xyz(v: np.ndarray, out: np.ndarray) -> np.ndarray:
    """FRI order [X, Y, Z, A(Rz), B(Ry), C(Rx)] (also [Fx, Fy, Fz, Tz, Ty, Tx]) -> [x, y, z, rx, ry, rz]."""
    out[0:3] = v[0:3]
    out[3], out[4], out[5] = v[5], v[4], v[3]
    return out


def xyz_to_fri(v: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Inverse of :func:`fri_to_xyz`."""
    out[0:3] = v[0:3]
    out[3], out[4], out[5] = v[5], v[4], v[3]
    return out


@nb.njit(cache=True)
def rotation_vector(R, out):
    """out (3,) = the rotation vector (axis · angle, rad) of the rotation matrix R (3,3)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    angle = math.acos(c)
    sx, sy, sz = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    if angle < 1e-6:
        out[0], out[1], out[2] = 0.5 * sx, 0.5 * sy, 0.5 * sz
        return
    if angle < math.pi - 1e-4:
        k = angle / (2.0 * math.sin(angle))
        out[0], out[1], out[2] = k * sx, k * sy, k * sz
        return
    # near π: the axis from the symmetric part, its sign from the skew part
    ax = math.sqrt(max(0.0, 0.5 * (R[0, 0] + 1.0)))
    ay = math.sqrt(max(0.0, 0.5 * (R[1, 1] + 1.0)))
    az = math.sqrt(max(0.0, 0.5 * (R[2, 2] + 1.0)))
    if ax >= ay and ax >= az:
        ay = math.copysign(ay, R[0, 1] + R[1, 0])
        az = math.copysign(az, R[0, 2] + R[2, 0])
        ax = math.copysign(ax, sx) if sx != 0.0 else ax
        if sx < 0.0:
            ay, az = -ay, -az
    elif ay >= az:
        ax = math.copysign(ax, R[0, 1] + R[1, 0])
        az = math.copysign(az, R[1, 2] + R[2, 1])
        if sy < 0.0:
            ax, ay, az = -ax, -ay, -az
    else:
        ax = math.copysign(ax, R[0, 2] + R[2, 0])
        ay = math.copysign(ay, R[1, 2] + R[2, 1])
        if sz < 0.0:
            ax, ay, az = -ax, -ay, -az
    nrm = math.sqrt(ax * ax + ay * ay + az * az)
    out[0], out[1], out[2] = angle * ax / nrm, angle * ay / nrm, angle * az / nrm


@nb.njit(cache=True)
def pose_error(pose_d, pose, out):
    """out (6,) = [p_d − p ; rotvec(R_d Rᵀ)] for two (3,4) frames [R | p] (world frame)."""
    Re = np.empty((3, 3))
    for a in range(3):
        out[a] = pose_d[a, 3] - pose[a, 3]
        for b in range(3):
            Re[a, b] = pose_d[a, 0] * pose[b, 0] + pose_d[a, 1] * pose[b, 1] + pose_d[a, 2] * pose[b, 2]
    rv = np.empty(3)
    rotation_vector(Re, rv)
    out[3], out[4], out[5] = rv[0], rv[1], rv[2]


@nb.njit(cache=True)
def cartesian_inertia(M, J, Lam, work):
    """Lam (6,6) = (J M⁻¹ Jᵀ + λ I)⁻¹ for the SPD M (n,n) and J (6,n); ``work`` (n+6, n+6) scratch."""
    n = M.shape[0]
    X = np.empty((n, 6))  # M⁻¹ Jᵀ
    col = np.empty(n)
    x = np.empty(n)
    A = work[:n, :n]
    for j in range(6):
        A[:, :] = M
        for i in range(n):
            col[i] = J[j, i]
        rb.cholesky_solve(A, col, x)
        X[:, j] = x
    G = np.empty((6, 6))
    matmul(J, X, G)
    for a in range(6):
        G[a, a] += LAMBDA_REG
    e = np.zeros(6)
    z = np.empty(6)
    B = np.empty((6, 6))
    for b in range(6):
        B[:, :] = G
        e[:] = 0.0
        e[b] = 1.0
        rb.cholesky_solve(B, e, z)
        Lam[:, b] = z


@nb.njit(cache=True)
def cartesian_torque(chain, gravity, flange_z, q, qd, ct, null_t, alpha, R, o, w, c, u, scratch):
    """u (n,) = the Cartesian impedance law's joint torque (module docstring), gravity included.

    ``ct`` is the packed target (CT_* offsets: R_d row-major, p_d, the previous period's p_d, K, D
    physical, F, all [x y z rx ry rz]); the target translation is p_from + alpha (p_d − p_from).
    ``null_t`` (3, n): q_n, k_n, d_n. R, o, w, c: scratch for the kinematics.
    """
    n = q.shape[0]
    rb.forward_kinematics(chain, q, R, o, w, c)
    pose = np.empty((3, 4))
    J = np.empty((6, n))
    rb.flange_jacobian(R, o, w, flange_z, pose, J)
    pose_d = np.empty((3, 4))
    for a in range(3):
        for b in range(3):
            pose_d[a, b] = ct[CT_R + 3 * a + b]
        pose_d[a, 3] = ct[CT_PFROM + a] + alpha * (ct[CT_P + a] - ct[CT_PFROM + a])
    e = np.empty(6)
    pose_error(pose_d, pose, e)
    xd = np.empty(6)  # flange twist J q̇
    matvec(J, qd[:n], xd)
    F = np.empty(6)
    for a in range(6):
        F[a] = ct[CT_K + a] * e[a] - ct[CT_D + a] * xd[a] + ct[CT_F + a]
    # null space: τ0 − Jᵀ Λ J M⁻¹ τ0 with the nominal M
    M = np.empty((n, n))
    work = np.empty((n + 1, 16))
    Iw = np.empty((n, 3, 3))
    rb.world_inertias(chain, R, Iw)
    rb.mass_matrix(chain, rb.C_MASS_NOM, o, w, c, Iw, M, work)
    tau0 = np.empty(n)
    for j in range(n):
        tau0[j] = null_t[1, j] * (null_t[0, j] - q[j]) - null_t[2, j] * qd[j]
    A = M.copy()
    minv_t = np.empty(n)
    rb.cholesky_solve(A, tau0, minv_t)
    v = np.empty(6)
    matvec(J, minv_t, v)
    Lam = np.empty((6, 6))
    cartesian_inertia(M, J, Lam, scratch)
    g = np.empty(n)
    rb.gravity_torques(chain, rb.C_MASS_NOM, gravity, o, w, c, g)
    lv = np.empty(6)
    matvec(Lam, v, lv)
    for j in range(n):
        s = 0.0
        for a in range(6):
            s += J[a, j] * (F[a] - lv[a])
        u[j] = s + tau0[j] + g[j]


@nb.njit(cache=True)
def flange_state(chain, flange_z, q, pose, J, M, Lam, scratch):
    """Nominal-model flange pose (3,4), Jacobian (6,n), M (n,n) and Λ (6,6) at q (for a period's setup)."""
    n = q.shape[0]
    R = np.empty((n, 3, 3))
    o = np.empty((n, 3))
    w = np.empty((n, 3))
    c = np.empty((n, 3))
    rb.forward_kinematics(chain, q, R, o, w, c)
    rb.flange_jacobian(R, o, w, flange_z, pose, J)
    work = np.empty((n + 1, 16))
    Iw = np.empty((n, 3, 3))
    rb.world_inertias(chain, R, Iw)
    rb.mass_matrix(chain, rb.C_MASS_NOM, o, w, c, Iw, M, work)
    cartesian_inertia(M, J, Lam, scratch)


def cartesian_damping(stiffness: np.ndarray, damping_norm: np.ndarray, lam_diag: np.ndarray, out: np.ndarray) -> None:
    """Physical Cartesian damping D_i = 2 ξ_i √(K_i Λ_ii) [N s/m, Nm s/rad] (our documented mapping;
    KUKA's is not published): ξ is the normalized ``cartDamping``, Λ the Cartesian inertia of the
    nominal model at the period's start, as the joint damping uses M_ii."""
    np.multiply(stiffness, lam_diag, out=out)
    np.maximum(out, 0.0, out=out)
    np.sqrt(out, out=out)
    out *= damping_norm
    out *= 2.0
