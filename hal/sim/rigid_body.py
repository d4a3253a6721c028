"""Compiled (numba) kinematics and dynamics of the LWR's serial chain: the emulator's fast path.

The chain is the one of :mod:`anycontact.hal.sim.mjcf` and :mod:`anycontact.common.lwr_model`: joint i
(0-based) sits at the origin of link frame i, ``z_offset[i]`` [m] along the parent's z axis, with
no rotation in between, and turns about ``axis[i]`` (link frame). Everything is computed in the
world (= robot base) frame, units m, rad, kg, s, N, Nm.

:func:`chain_constants` packs a :class:`~anycontact.common.robot_params.RobotParams` into one
(n, CHAIN_COLS) array; the physics' and the KRC's nominal masses sit side by side (a mass mismatch
only scales masses, ``RobotParams.with_mass_scale``). The functions below take preallocated output
arrays and allocate nothing, so that :mod:`anycontact.hal.sim.period_kernel` can call them at every
0.25 ms physics step:

* :func:`forward_kinematics` — link rotations R_i, origins o_i, world joint axes w_i, centres of mass;
* :func:`world_inertias` — the links' inertias about their centres of mass in world axes;
* :func:`mass_matrix` — M(q) by composite rigid bodies, S_jᵀ I_C(k) S_k with the spatial inertia of
  links k..n-1 taken at the world origin;
* :func:`bias_forces` — C(q, q̇) q̇ + g(q) by Newton-Euler (gravity as an upward base acceleration);
* :func:`coriolis_transpose_qd` — C(q, q̇)ᵀ q̇ (the momentum residual's term) in O(n) as ∂T/∂q;
* :func:`gravity_torques` — g(q) alone (q̇ = 0), ``g_i = w_i · ((h_i − m_i o_i) × g_up)`` with the
  composite mass m_i and first moment h_i of links i..n-1;
* :func:`flange_jacobian` — the flange pose and its world-aligned 6 x n Jacobian (rows vx vy vz ωx ωy ωz);
* :func:`cholesky_solve` — in-place Cholesky of a small SPD matrix and one solve.

They agree with Pinocchio (the KRC's model) and MuJoCo (the reference physics) to round-off
(tests/test_sim_fast_path.py).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from anycontact.common.robot_params import RobotParams

#: columns of the chain constants: z offset, axis (3), centre of mass in the link frame (3),
#: inertia about the centre of mass in the link frame (9, row-major), physics mass, nominal mass
C_Z, C_AXIS, C_COM, C_INERTIA, C_MASS_PHYS, C_MASS_NOM = 0, 1, 4, 7, 16, 17
CHAIN_COLS = 18


def chain_constants(params: RobotParams, params_physics: RobotParams, model=None, body_ids=None) -> np.ndarray:
    """(n, CHAIN_COLS) array of the chain (see the module docstring).

    Without ``model`` everything comes from the parameters. With a MuJoCo ``model`` (and the link
    ``body_ids``) the physics columns (offsets, axes, centres of mass, inertias, physics masses) are
    MuJoCo's compiled values — it stores the MJCF's 10-digit numbers and diagonalised inertias, which
    differ from the parameter file by ~1e-10 — so that the compiled integrator reproduces
    ``mj_step``; the nominal masses stay the parameter file's (the KRC's model).
    """
    n = params.n
    out = np.zeros((n, CHAIN_COLS))
    for i in range(n):
        out[i, C_Z] = params.z_offset[i]
        out[i, C_AXIS : C_AXIS + 3] = params.axis[i]
        out[i, C_COM : C_COM + 3] = params.com[i]
        out[i, C_INERTIA : C_INERTIA + 9] = np.asarray(params_physics.inertia[i]).reshape(9)
        out[i, C_MASS_PHYS] = params_physics.mass[i]
        out[i, C_MASS_NOM] = params.mass[i]
        if model is not None:
            b = body_ids[i]
            jnt = int(model.body_jntadr[b])
            if (
                np.any(model.body_pos[b][:2])
                or np.any(model.body_quat[b] != [1.0, 0.0, 0.0, 0.0])
                or np.any(model.jnt_pos[jnt])
            ):
                raise ValueError("chain_constants: the MuJoCo chain must be pure z offsets with joints at the origins")
            out[i, C_Z] = model.body_pos[b][2]
            out[i, C_AXIS : C_AXIS + 3] = model.jnt_axis[jnt]
            out[i, C_COM : C_COM + 3] = model.body_ipos[b]
            Ri = np.zeros(9)
            _quat_to_mat(model.body_iquat[b], Ri)
            Ri = Ri.reshape(3, 3)
            out[i, C_INERTIA : C_INERTIA + 9] = (Ri @ np.diag(model.body_inertia[b]) @ Ri.T).reshape(9)
            out[i, C_MASS_PHYS] = model.body_mass[b]
    if not (np.allclose(params.inertia, params_physics.inertia) and np.allclose(params.com, params_physics.com)):
        raise ValueError("chain_constants: physics and nominal model may differ in their masses only")
    return out


def _quat_to_mat(quat: np.ndarray, out: np.ndarray) -> None:
    import mujoco

    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=float))


@nb.njit(cache=True, fastmath=False)
def forward_kinematics(chain, q, R, o, w, c):
    """Link rotations R (n,3,3), origins o (n,3), world joint axes w (n,3), centres of mass c (n,3)."""
    n = chain.shape[0]
    for i in range(n):
        ax, ay, az = chain[i, C_AXIS], chain[i, C_AXIS + 1], chain[i, C_AXIS + 2]
        cq, sq = math.cos(q[i]), math.sin(q[i])
        vq = 1.0 - cq
        # Rodrigues: rotation about the unit axis by q
        r00, r01, r02 = cq + ax * ax * vq, ax * ay * vq - az * sq, ax * az * vq + ay * sq
        r10, r11, r12 = ay * ax * vq + az * sq, cq + ay * ay * vq, ay * az * vq - ax * sq
        r20, r21, r22 = az * ax * vq - ay * sq, az * ay * vq + ax * sq, cq + az * az * vq
        z = chain[i, C_Z]
        if i == 0:
            o[i, 0], o[i, 1], o[i, 2] = 0.0, 0.0, z
            R[i, 0, 0], R[i, 0, 1], R[i, 0, 2] = r00, r01, r02
            R[i, 1, 0], R[i, 1, 1], R[i, 1, 2] = r10, r11, r12
            R[i, 2, 0], R[i, 2, 1], R[i, 2, 2] = r20, r21, r22
        else:
            p = i - 1
            for a in range(3):
                o[i, a] = o[p, a] + R[p, a, 2] * z
                pa0, pa1, pa2 = R[p, a, 0], R[p, a, 1], R[p, a, 2]
                R[i, a, 0] = pa0 * r00 + pa1 * r10 + pa2 * r20
                R[i, a, 1] = pa0 * r01 + pa1 * r11 + pa2 * r21
                R[i, a, 2] = pa0 * r02 + pa1 * r12 + pa2 * r22
        for a in range(3):
            w[i, a] = R[i, a, 0] * ax + R[i, a, 1] * ay + R[i, a, 2] * az
            c[i, a] = (
                o[i, a]
                + R[i, a, 0] * chain[i, C_COM]
                + R[i, a, 1] * chain[i, C_COM + 1]
                + R[i, a, 2] * chain[i, C_COM + 2]
            )


@nb.njit(cache=True)
def world_inertias(chain, R, Iw):
    """Iw (n,3,3) = R_i I_i R_iᵀ: each link's inertia about its centre of mass, world axes."""
    n = chain.shape[0]
    for i in range(n):
        # T = I_i R_iᵀ (row k of I_i against row b of R_i), as scalars: no scratch array per call
        ci = C_INERTIA
        i00, i01, i02 = chain[i, ci], chain[i, ci + 1], chain[i, ci + 2]
        i10, i11, i12 = chain[i, ci + 3], chain[i, ci + 4], chain[i, ci + 5]
        i20, i21, i22 = chain[i, ci + 6], chain[i, ci + 7], chain[i, ci + 8]
        r00, r01, r02 = R[i, 0, 0], R[i, 0, 1], R[i, 0, 2]
        r10, r11, r12 = R[i, 1, 0], R[i, 1, 1], R[i, 1, 2]
        r20, r21, r22 = R[i, 2, 0], R[i, 2, 1], R[i, 2, 2]
        t00 = i00 * r00 + i01 * r01 + i02 * r02
        t01 = i00 * r10 + i01 * r11 + i02 * r12
        t02 = i00 * r20 + i01 * r21 + i02 * r22
        t10 = i10 * r00 + i11 * r01 + i12 * r02
        t11 = i10 * r10 + i11 * r11 + i12 * r12
        t12 = i10 * r20 + i11 * r21 + i12 * r22
        t20 = i20 * r00 + i21 * r01 + i22 * r02
        t21 = i20 * r10 + i21 * r11 + i22 * r12
        t22 = i20 * r20 + i21 * r21 + i22 * r22
        v00 = r00 * t00 + r01 * t10 + r02 * t20
        v01 = r00 * t01 + r01 * t11 + r02 * t21
        v02 = r00 * t02 + r01 * t12 + r02 * t22
        v11 = r10 * t01 + r11 * t11 + r12 * t21
        v12 = r10 * t02 + r11 * t12 + r12 * t22
        v22 = r20 * t02 + r21 * t12 + r22 * t22
        Iw[i, 0, 0], Iw[i, 0, 1], Iw[i, 0, 2] = v00, v01, v02
        Iw[i, 1, 0], Iw[i, 1, 1], Iw[i, 1, 2] = v01, v11, v12
        Iw[i, 2, 0], Iw[i, 2, 1], Iw[i, 2, 2] = v02, v12, v22


@nb.njit(cache=True)
def mass_matrix(chain, mass_col, o, w, c, Iw, M, work):
    """M(q) (n,n) of the links with the masses in column ``mass_col``; ``Iw`` from :func:`world_inertias`,
    scratch ``work`` (n+1, 16)."""
    n = chain.shape[0]
    # composite (links k..n-1) at the world origin: rotational inertia Io (9), first moment h (3), mass
    for k in range(n - 1, -1, -1):
        m = chain[k, mass_col]
        cx, cy, cz = c[k, 0], c[k, 1], c[k, 2]
        cc = cx * cx + cy * cy + cz * cz
        cv = (cx, cy, cz)
        for a in range(3):
            for b in range(3):
                v = Iw[k, a, b] + m * ((cc if a == b else 0.0) - cv[a] * cv[b])
                work[k, 3 * a + b] = v + (work[k + 1, 3 * a + b] if k < n - 1 else 0.0)
        for a in range(3):
            work[k, 9 + a] = m * cv[a] + (work[k + 1, 9 + a] if k < n - 1 else 0.0)
        work[k, 12] = m + (work[k + 1, 12] if k < n - 1 else 0.0)
    for k in range(n):
        # S_k = [w_k; o_k × w_k]; F = I_C S_k: F_ang = Io ω + h × v, F_lin = ω × h + m v
        wx, wy, wz = w[k, 0], w[k, 1], w[k, 2]
        vx = o[k, 1] * wz - o[k, 2] * wy
        vy = o[k, 2] * wx - o[k, 0] * wz
        vz = o[k, 0] * wy - o[k, 1] * wx
        work[k, 13], work[k, 14], work[k, 15] = vx, vy, vz  # kept for the columns k' > k
        hx, hy, hz, mc = work[k, 9], work[k, 10], work[k, 11], work[k, 12]
        fa0 = work[k, 0] * wx + work[k, 1] * wy + work[k, 2] * wz + (hy * vz - hz * vy)
        fa1 = work[k, 3] * wx + work[k, 4] * wy + work[k, 5] * wz + (hz * vx - hx * vz)
        fa2 = work[k, 6] * wx + work[k, 7] * wy + work[k, 8] * wz + (hx * vy - hy * vx)
        fl0 = wy * hz - wz * hy + mc * vx
        fl1 = wz * hx - wx * hz + mc * vy
        fl2 = wx * hy - wy * hx + mc * vz
        for j in range(k + 1):
            jx, jy, jz = w[j, 0], w[j, 1], w[j, 2]
            ux, uy, uz = work[j, 13], work[j, 14], work[j, 15]  # o_j × w_j
            v = jx * fa0 + jy * fa1 + jz * fa2 + ux * fl0 + uy * fl1 + uz * fl2
            M[j, k] = v
            M[k, j] = v


@nb.njit(cache=True)
def bias_forces(chain, mass_col, gravity, o, w, c, Iw, qd, out, work):
    """C(q, q̇) q̇ + g(q) (n,) by Newton-Euler; ``Iw`` from :func:`world_inertias`, scratch ``work`` (n+1, 16)."""
    n = chain.shape[0]
    # forward: ω (0:3), ω̇ (3:6), origin acceleration (6:9) incl. gravity as an upward base acceleration
    pw0 = pw1 = pw2 = 0.0
    pd0 = pd1 = pd2 = 0.0
    pa0, pa1, pa2 = 0.0, 0.0, gravity
    po0 = po1 = po2 = 0.0
    for i in range(n):
        d0, d1, d2 = o[i, 0] - po0, o[i, 1] - po1, o[i, 2] - po2
        # a_o,i = a_o,i-1 + ω̇_{i-1} × d + ω_{i-1} × (ω_{i-1} × d)
        t0 = pw1 * d2 - pw2 * d1
        t1 = pw2 * d0 - pw0 * d2
        t2 = pw0 * d1 - pw1 * d0
        a0 = pa0 + (pd1 * d2 - pd2 * d1) + (pw1 * t2 - pw2 * t1)
        a1 = pa1 + (pd2 * d0 - pd0 * d2) + (pw2 * t0 - pw0 * t2)
        a2 = pa2 + (pd0 * d1 - pd1 * d0) + (pw0 * t1 - pw1 * t0)
        s0, s1, s2 = w[i, 0] * qd[i], w[i, 1] * qd[i], w[i, 2] * qd[i]
        wd0 = pd0 + (pw1 * s2 - pw2 * s1)
        wd1 = pd1 + (pw2 * s0 - pw0 * s2)
        wd2 = pd2 + (pw0 * s1 - pw1 * s0)
        w0, w1, w2 = pw0 + s0, pw1 + s1, pw2 + s2
        # centre of mass acceleration and the link's force / moment about its centre of mass
        r0, r1, r2 = c[i, 0] - o[i, 0], c[i, 1] - o[i, 1], c[i, 2] - o[i, 2]
        u0 = w1 * r2 - w2 * r1
        u1 = w2 * r0 - w0 * r2
        u2 = w0 * r1 - w1 * r0
        m = chain[i, mass_col]
        work[i, 0] = m * (a0 + (wd1 * r2 - wd2 * r1) + (w1 * u2 - w2 * u1))
        work[i, 1] = m * (a1 + (wd2 * r0 - wd0 * r2) + (w2 * u0 - w0 * u2))
        work[i, 2] = m * (a2 + (wd0 * r1 - wd1 * r0) + (w0 * u1 - w1 * u0))
        Ii = Iw[i]
        L0 = Ii[0, 0] * w0 + Ii[0, 1] * w1 + Ii[0, 2] * w2
        L1 = Ii[1, 0] * w0 + Ii[1, 1] * w1 + Ii[1, 2] * w2
        L2 = Ii[2, 0] * w0 + Ii[2, 1] * w1 + Ii[2, 2] * w2
        work[i, 3] = Ii[0, 0] * wd0 + Ii[0, 1] * wd1 + Ii[0, 2] * wd2 + (w1 * L2 - w2 * L1)
        work[i, 4] = Ii[1, 0] * wd0 + Ii[1, 1] * wd1 + Ii[1, 2] * wd2 + (w2 * L0 - w0 * L2)
        work[i, 5] = Ii[2, 0] * wd0 + Ii[2, 1] * wd1 + Ii[2, 2] * wd2 + (w0 * L1 - w1 * L0)
        pw0, pw1, pw2, pd0, pd1, pd2, pa0, pa1, pa2 = w0, w1, w2, wd0, wd1, wd2, a0, a1, a2
        po0, po1, po2 = o[i, 0], o[i, 1], o[i, 2]
    # backward: force f and moment n about o_i of links i..n-1
    f0 = f1 = f2 = 0.0
    n0 = n1 = n2 = 0.0
    for i in range(n - 1, -1, -1):
        if i < n - 1:  # carry the outer moment from o_{i+1} to o_i
            d0, d1, d2 = o[i + 1, 0] - o[i, 0], o[i + 1, 1] - o[i, 1], o[i + 1, 2] - o[i, 2]
            n0 += d1 * f2 - d2 * f1
            n1 += d2 * f0 - d0 * f2
            n2 += d0 * f1 - d1 * f0
        F0, F1, F2 = work[i, 0], work[i, 1], work[i, 2]
        r0, r1, r2 = c[i, 0] - o[i, 0], c[i, 1] - o[i, 1], c[i, 2] - o[i, 2]
        n0 += work[i, 3] + (r1 * F2 - r2 * F1)
        n1 += work[i, 4] + (r2 * F0 - r0 * F2)
        n2 += work[i, 5] + (r0 * F1 - r1 * F0)
        f0 += F0
        f1 += F1
        f2 += F2
        out[i] = w[i, 0] * n0 + w[i, 1] * n1 + w[i, 2] * n2


@nb.njit(cache=True)
def gravity_torques(chain, mass_col, gravity, o, w, c, out):
    """g(q) (n,): the joint torques that hold the links against gravity (masses of ``mass_col``)."""
    n = chain.shape[0]
    h0 = h1 = h2 = 0.0
    mc = 0.0
    for i in range(n - 1, -1, -1):
        m = chain[i, mass_col]
        h0 += m * c[i, 0]
        h1 += m * c[i, 1]
        h2 += m * c[i, 2]
        mc += m
        # (h − m o_i) × (0, 0, g)
        r0, r1 = h0 - mc * o[i, 0], h1 - mc * o[i, 1]
        out[i] = gravity * (w[i, 0] * r1 - w[i, 1] * r0)


@nb.njit(cache=True)
def coriolis_transpose_qd(chain, mass_col, o, w, c, Iw, qd, out, work):
    """C(q, q̇)ᵀ q̇ (n,) for the Christoffel-consistent C (Ṁ = C + Cᵀ, Pinocchio's), in O(n).

    Cᵀ q̇ = Ṁ q̇ − C q̇ = ∂T/∂q with T = ½ q̇ᵀ M q̇ (Lagrange: C q̇ = Ṁ q̇ − ∂T/∂q). In spatial
    vectors at the world origin (joint twists S_i = [w_i; o_i × w_i], link twists V_k = Σ_{j≤k} S_j q̇_j,
    momenta h_k = [I_c,k ω_k + c_k × p_k; p_k], p_k = m_k v_c,k): ∂V_k/∂q_i = S_i × (V_k − V_i) and
    ∂I_k/∂q_i = S_i ×* I_k − I_k S_i × for k ≥ i, so ∂T/∂q_i = (Σ_{k≥i} h_k) · (V_i × S_i).
    ``Iw`` from :func:`world_inertias`; scratch ``work`` (n+1, 16) (rows: ω_i, v_i at the origin, h_i)."""
    n = chain.shape[0]
    # forward: the link twists and momenta
    w0 = w1 = w2 = 0.0
    v0 = v1 = v2 = 0.0
    for i in range(n):
        qdi = qd[i]
        ax, ay, az = w[i, 0], w[i, 1], w[i, 2]
        w0 += ax * qdi
        w1 += ay * qdi
        w2 += az * qdi
        v0 += (o[i, 1] * az - o[i, 2] * ay) * qdi
        v1 += (o[i, 2] * ax - o[i, 0] * az) * qdi
        v2 += (o[i, 0] * ay - o[i, 1] * ax) * qdi
        work[i, 0], work[i, 1], work[i, 2] = w0, w1, w2
        work[i, 3], work[i, 4], work[i, 5] = v0, v1, v2
        cx, cy, cz = c[i, 0], c[i, 1], c[i, 2]
        m = chain[i, mass_col]
        p0 = m * (v0 + (w1 * cz - w2 * cy))  # m v_c, v_c = v_origin + ω × c
        p1 = m * (v1 + (w2 * cx - w0 * cz))
        p2 = m * (v2 + (w0 * cy - w1 * cx))
        Ii = Iw[i]
        work[i, 6] = Ii[0, 0] * w0 + Ii[0, 1] * w1 + Ii[0, 2] * w2 + (cy * p2 - cz * p1)
        work[i, 7] = Ii[1, 0] * w0 + Ii[1, 1] * w1 + Ii[1, 2] * w2 + (cz * p0 - cx * p2)
        work[i, 8] = Ii[2, 0] * w0 + Ii[2, 1] * w1 + Ii[2, 2] * w2 + (cx * p1 - cy * p0)
        work[i, 9], work[i, 10], work[i, 11] = p0, p1, p2
    # backward: the momenta of links i..n-1 against V_i × S_i
    L0 = L1 = L2 = 0.0
    P0 = P1 = P2 = 0.0
    for i in range(n - 1, -1, -1):
        L0 += work[i, 6]
        L1 += work[i, 7]
        L2 += work[i, 8]
        P0 += work[i, 9]
        P1 += work[i, 10]
        P2 += work[i, 11]
        ax, ay, az = w[i, 0], w[i, 1], w[i, 2]
        ux = o[i, 1] * az - o[i, 2] * ay  # o_i × w_i
        uy = o[i, 2] * ax - o[i, 0] * az
        uz = o[i, 0] * ay - o[i, 1] * ax
        a0, a1, a2 = work[i, 0], work[i, 1], work[i, 2]
        b0, b1, b2 = work[i, 3], work[i, 4], work[i, 5]
        # V_i × S_i = [ω × w; ω × u + v × w]
        xa0, xa1, xa2 = a1 * az - a2 * ay, a2 * ax - a0 * az, a0 * ay - a1 * ax
        xl0 = (a1 * uz - a2 * uy) + (b1 * az - b2 * ay)
        xl1 = (a2 * ux - a0 * uz) + (b2 * ax - b0 * az)
        xl2 = (a0 * uy - a1 * ux) + (b0 * ay - b1 * ax)
        out[i] = L0 * xa0 + L1 * xa1 + L2 * xa2 + P0 * xl0 + P1 * xl1 + P2 * xl2


@nb.njit(cache=True)
def flange_jacobian(R, o, w, flange_z, pose, J):
    """Flange pose (3,4) [R | p] and its world-aligned Jacobian J (6,n): rows vx vy vz ωx ωy ωz."""
    n = o.shape[0]
    k = n - 1
    for a in range(3):
        pose[a, 3] = o[k, a] + R[k, a, 2] * flange_z
        for b in range(3):
            pose[a, b] = R[k, a, b]
    px, py, pz = pose[0, 3], pose[1, 3], pose[2, 3]
    for j in range(n):
        d0, d1, d2 = px - o[j, 0], py - o[j, 1], pz - o[j, 2]
        J[0, j] = w[j, 1] * d2 - w[j, 2] * d1
        J[1, j] = w[j, 2] * d0 - w[j, 0] * d2
        J[2, j] = w[j, 0] * d1 - w[j, 1] * d0
        J[3, j] = w[j, 0]
        J[4, j] = w[j, 1]
        J[5, j] = w[j, 2]


@nb.njit(cache=True)
def cholesky_solve(A, b, x):
    """Factor the SPD matrix A (m,m) in place (lower triangle, L Lᵀ) and solve A x = b."""
    m = A.shape[0]
    for j in range(m):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    for i in range(m):
        s = b[i]
        for k in range(i):
            s -= A[i, k] * x[k]
        x[i] = s / A[i, i]
    for i in range(m - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, m):
            s -= A[k, i] * x[k]
        x[i] = s / A[i, i]
