"""Compiled (numba) building blocks of the hot path: the serial chain's kinematics and small algebra.

Why compiled: one robot cycle of the estimator or the controller is a few hundred small numpy
operations on 3- and 7-vectors, each costing ~1 µs of Python and numpy dispatch on the project's
2-core host, against nanoseconds of arithmetic. These kernels do that arithmetic in one call each;
Pinocchio stays the dynamics engine (M, C, g). Everything here is plain arithmetic on
preallocated float64 arrays: no allocation per call, no I/O, no Python objects. ``fastmath`` is
off: results follow IEEE arithmetic and agree with the numpy reference to ~1e-15 relative.

Kinematics of the chain (:func:`chain_state`): joint i's frame sits at ``z_offset[i]`` along the
parent link's z axis (no fixed rotation), then rotates by q_i about ``axis[i]`` (a unit vector in
its own frame) — the model :func:`anycontact.common.lwr_model.build_pinocchio_model` builds. Index
0 of every per-link array is the base (identity, at rest); index k = link k, world frame. With
q̈ = 0 the link accelerations are the velocity-product terms, so a point's acceleration there is
J̇ q̇ (:func:`point_kinematics`).

The first call of each kernel compiles it (seconds on a slow host); ``cache=True`` keeps the
machine code in ``__pycache__`` so a process that starts later loads it in milliseconds
(``deploy/setup.sh`` warms the cache once, :func:`warm_up`).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

JIT = {"cache": True, "nogil": True, "fastmath": False, "error_model": "numpy"}


# --------------------------------------------------------------------------- 3-vectors

@nb.njit(**JIT)
def cross_into(a0: float, a1: float, a2: float, b: np.ndarray, out: np.ndarray) -> None:
    """out = a × b (a given by components)."""
    out[0] = a1 * b[2] - a2 * b[1]
    out[1] = a2 * b[0] - a0 * b[2]
    out[2] = a0 * b[1] - a1 * b[0]


@nb.njit(**JIT)
def _axis_rotation(ax: np.ndarray, angle: float, out: np.ndarray) -> None:
    """Rotation matrix about the unit axis ``ax`` by ``angle`` (Rodrigues; exact for x, y, z axes)."""
    c, s = math.cos(angle), math.sin(angle)
    x, y, z = ax[0], ax[1], ax[2]
    if x == 0.0 and y == 0.0:  # ±z
        sz = s if z > 0 else -s
        out[0, 0], out[0, 1], out[0, 2] = c, -sz, 0.0
        out[1, 0], out[1, 1], out[1, 2] = sz, c, 0.0
        out[2, 0], out[2, 1], out[2, 2] = 0.0, 0.0, 1.0
        return
    if x == 0.0 and z == 0.0:  # ±y
        sy = s if y > 0 else -s
        out[0, 0], out[0, 1], out[0, 2] = c, 0.0, sy
        out[1, 0], out[1, 1], out[1, 2] = 0.0, 1.0, 0.0
        out[2, 0], out[2, 1], out[2, 2] = -sy, 0.0, c
        return
    if y == 0.0 and z == 0.0:  # ±x
        sx = s if x > 0 else -s
        out[0, 0], out[0, 1], out[0, 2] = 1.0, 0.0, 0.0
        out[1, 0], out[1, 1], out[1, 2] = 0.0, c, -sx
        out[2, 0], out[2, 1], out[2, 2] = 0.0, sx, c
        return
    t = 1.0 - c
    out[0, 0] = c + x * x * t
    out[0, 1] = x * y * t - z * s
    out[0, 2] = x * z * t + y * s
    out[1, 0] = y * x * t + z * s
    out[1, 1] = c + y * y * t
    out[1, 2] = y * z * t - x * s
    out[2, 0] = z * x * t - y * s
    out[2, 1] = z * y * t + x * s
    out[2, 2] = c + z * z * t


# --------------------------------------------------------------------------- the chain

#: rows of a link's entry in the ``chain`` array (n+1, CHAIN_ROWS, 3): rotation (3 rows), origin,
#: joint axis, angular velocity, origin velocity, angular and origin acceleration at q̈ = 0 (world)
ROT, POS, AXIS, OMEGA, VEL, OMEGA_DOT, ACC = 0, 3, 4, 5, 6, 7, 8
CHAIN_ROWS = 9


@nb.njit(**JIT)
def chain_views(chain: np.ndarray) -> tuple:
    """The per-link views of ``chain`` (n+1, CHAIN_ROWS, 3), each indexed by link (0 = base), world
    frame: (R (n+1, 3, 3), origin p, joint axis a, ω, origin velocity v, ω̇, origin acceleration)."""
    return (chain[:, ROT:ROT + 3, :], chain[:, POS, :], chain[:, AXIS, :], chain[:, OMEGA, :], chain[:, VEL, :],
            chain[:, OMEGA_DOT, :], chain[:, ACC, :])


@nb.njit(**JIT)
def chain_state(q: np.ndarray, qd: np.ndarray, z_offset: np.ndarray, axis: np.ndarray, chain: np.ndarray,
                rot: np.ndarray) -> None:
    """World poses, joint axes, velocities and q̈ = 0 accelerations of every link into ``chain``
    (n+1, CHAIN_ROWS, 3): index k = link k (0 = base); ``chain[k, AXIS]`` = joint k's axis (world);
    VEL/ACC: the link frame origin's; ``rot`` (3, 3) scratch (see the module docstring)."""
    n = q.shape[0]
    R, p, a, w, v, wd, acc = chain_views(chain)
    for i in range(3):
        for j in range(3):
            R[0, i, j] = 1.0 if i == j else 0.0
        p[0, i] = v[0, i] = w[0, i] = wd[0, i] = acc[0, i] = a[0, i] = 0.0
    for k in range(1, n + 1):
        z = z_offset[k - 1]
        # origin of frame k: z along the parent's z axis
        r0, r1, r2 = R[k - 1, 0, 2] * z, R[k - 1, 1, 2] * z, R[k - 1, 2, 2] * z
        p[k, 0], p[k, 1], p[k, 2] = p[k - 1, 0] + r0, p[k - 1, 1] + r1, p[k - 1, 2] + r2
        w0, w1, w2 = w[k - 1, 0], w[k - 1, 1], w[k - 1, 2]
        # v_k = v_{k-1} + w_{k-1} × r ; acc_k = acc_{k-1} + ẇ_{k-1} × r + w_{k-1} × (w_{k-1} × r)
        c0, c1, c2 = w1 * r2 - w2 * r1, w2 * r0 - w0 * r2, w0 * r1 - w1 * r0
        v[k, 0], v[k, 1], v[k, 2] = v[k - 1, 0] + c0, v[k - 1, 1] + c1, v[k - 1, 2] + c2
        d0, d1, d2 = wd[k - 1, 0], wd[k - 1, 1], wd[k - 1, 2]
        e0, e1, e2 = d1 * r2 - d2 * r1, d2 * r0 - d0 * r2, d0 * r1 - d1 * r0
        f0, f1, f2 = w1 * c2 - w2 * c1, w2 * c0 - w0 * c2, w0 * c1 - w1 * c0
        acc[k, 0] = acc[k - 1, 0] + e0 + f0
        acc[k, 1] = acc[k - 1, 1] + e1 + f1
        acc[k, 2] = acc[k - 1, 2] + e2 + f2
        # joint axis in the world (the rotation about it does not move it)
        ax = axis[k - 1]
        for i in range(3):
            a[k, i] = R[k - 1, i, 0] * ax[0] + R[k - 1, i, 1] * ax[1] + R[k - 1, i, 2] * ax[2]
        _axis_rotation(ax, q[k - 1], rot)
        for i in range(3):
            for j in range(3):
                R[k, i, j] = R[k - 1, i, 0] * rot[0, j] + R[k - 1, i, 1] * rot[1, j] + R[k - 1, i, 2] * rot[2, j]
        s = qd[k - 1]
        u0, u1, u2 = a[k, 0] * s, a[k, 1] * s, a[k, 2] * s
        w[k, 0], w[k, 1], w[k, 2] = w0 + u0, w1 + u1, w2 + u2
        # ẇ_k = ẇ_{k-1} + w_{k-1} × (a_k q̇_k)
        wd[k, 0] = d0 + (w1 * u2 - w2 * u1)
        wd[k, 1] = d1 + (w2 * u0 - w0 * u2)
        wd[k, 2] = d2 + (w0 * u1 - w1 * u0)


@nb.njit(**JIT)
def point_world(chain: np.ndarray, link: int, p_link: np.ndarray, out: np.ndarray) -> None:
    """out = the world position of ``p_link`` (link frame) on ``link``."""
    for i in range(3):
        out[i] = (chain[link, POS, i] + chain[link, i, 0] * p_link[0] + chain[link, i, 1] * p_link[1]
                  + chain[link, i, 2] * p_link[2])


@nb.njit(**JIT)
def point_kinematics(chain: np.ndarray, qd: np.ndarray, link: int, p_link: np.ndarray, x: np.ndarray, J: np.ndarray,
                     xd: np.ndarray, jdot_qd: np.ndarray) -> None:
    """World position x, the 3 x n positional Jacobian J (columns after ``link`` exactly zero), the
    velocity ẋ = J q̇ and J̇ q̇ of a point fixed on ``link`` (after :func:`chain_state`)."""
    n = J.shape[1]
    R, p, a, w, _, wd, acc = chain_views(chain)
    r = np.empty(3)
    for i in range(3):
        r[i] = R[link, i, 0] * p_link[0] + R[link, i, 1] * p_link[1] + R[link, i, 2] * p_link[2]
        x[i] = p[link, i] + r[i]
    for j in range(n):
        if j < link:
            k = j + 1
            d0, d1, d2 = x[0] - p[k, 0], x[1] - p[k, 1], x[2] - p[k, 2]
            J[0, j] = a[k, 1] * d2 - a[k, 2] * d1
            J[1, j] = a[k, 2] * d0 - a[k, 0] * d2
            J[2, j] = a[k, 0] * d1 - a[k, 1] * d0
        else:
            J[0, j] = J[1, j] = J[2, j] = 0.0
    for i in range(3):
        s = 0.0
        for j in range(link):
            s += J[i, j] * qd[j]
        xd[i] = s
    w0, w1, w2 = w[link, 0], w[link, 1], w[link, 2]
    c0, c1, c2 = w1 * r[2] - w2 * r[1], w2 * r[0] - w0 * r[2], w0 * r[1] - w1 * r[0]
    d0, d1, d2 = wd[link, 0], wd[link, 1], wd[link, 2]
    jdot_qd[0] = acc[link, 0] + (d1 * r[2] - d2 * r[1]) + (w1 * c2 - w2 * c1)
    jdot_qd[1] = acc[link, 1] + (d2 * r[0] - d0 * r[2]) + (w2 * c0 - w0 * c2)
    jdot_qd[2] = acc[link, 2] + (d0 * r[1] - d1 * r[0]) + (w0 * c1 - w1 * c0)


@nb.njit(**JIT)
def dynamics_terms(M_pin: np.ndarray, C_pin: np.ndarray, g_pin: np.ndarray, nle_pin: np.ndarray, qd: np.ndarray,
                   diag_add: np.ndarray, with_c: bool, M: np.ndarray, C: np.ndarray, g: np.ndarray, nle: np.ndarray,
                   cq: np.ndarray) -> None:
    """M (symmetrised from the upper triangle Pinocchio's CRBA fills, plus ``diag_add`` on the
    diagonal), g, and: ``with_c``: the Coriolis matrix C, cq = C q̇ and nle = C q̇ + g; else (no C
    matrix computed) nle from Pinocchio's nonlinear effects and cq = nle − g."""
    n = qd.shape[0]
    for i in range(n):
        for j in range(i, n):
            M[i, j] = M_pin[i, j]
            M[j, i] = M_pin[i, j]
        M[i, i] += diag_add[i]
    for i in range(n):
        g[i] = g_pin[i]
        if with_c:
            s = 0.0
            for j in range(n):
                C[i, j] = C_pin[i, j]
                s += C_pin[i, j] * qd[j]
            cq[i] = s
            nle[i] = s + g_pin[i]
        else:
            nle[i] = nle_pin[i]
            cq[i] = nle_pin[i] - g_pin[i]


@nb.njit(**JIT)
def model_terms(M_pin: np.ndarray, C_pin: np.ndarray, g_pin: np.ndarray, nle_pin: np.ndarray, q: np.ndarray,
                qd: np.ndarray, diag_add: np.ndarray, with_c: bool, z_offset: np.ndarray, axis: np.ndarray,
                M: np.ndarray, C: np.ndarray, g: np.ndarray, nle: np.ndarray, cq: np.ndarray, chain: np.ndarray,
                rot: np.ndarray) -> None:
    """:func:`dynamics_terms` and :func:`chain_state` in one call (the model's whole update)."""
    dynamics_terms(M_pin, C_pin, g_pin, nle_pin, qd, diag_add, with_c, M, C, g, nle, cq)
    chain_state(q, qd, z_offset, axis, chain, rot)


@nb.njit(**JIT)
def all_finite(a: np.ndarray) -> bool:
    """True when every entry of the 1-D ``a`` is finite (no NaN, no ±inf)."""
    for i in range(a.shape[0]):  # noqa: SIM110 (an explicit loop: numba compiles it, not all())
        if not math.isfinite(a[i]):
            return False
    return True


# --------------------------------------------------------------------------- small linear algebra

@nb.njit(**JIT)
def sym_eig3(A: np.ndarray, w: np.ndarray, V: np.ndarray) -> None:
    """Eigen-decomposition of a symmetric 3x3 ``A`` by cyclic Jacobi rotations: A = V diag(w) Vᵀ,
    eigenvalues ascending (as ``numpy.linalg.eigh``), V orthonormal (columns = eigenvectors).
    Converges to machine precision in a few sweeps; robust for repeated eigenvalues."""
    B = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            B[i, j] = 0.5 * (A[i, j] + A[j, i])
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(50):
        off = B[0, 1] * B[0, 1] + B[0, 2] * B[0, 2] + B[1, 2] * B[1, 2]
        scale = B[0, 0] * B[0, 0] + B[1, 1] * B[1, 1] + B[2, 2] * B[2, 2] + 2.0 * off
        if off <= 1e-36 * scale or off == 0.0:
            break
        for pq in range(3):
            pp = 0 if pq < 2 else 1
            qq = 1 if pq == 0 else 2
            apq = B[pp, qq]
            if apq == 0.0:
                continue
            theta = (B[qq, qq] - B[pp, pp]) / (2.0 * apq)
            t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):  # B <- Gᵀ B G
                bkp, bkq = B[k, pp], B[k, qq]
                B[k, pp] = c * bkp - s * bkq
                B[k, qq] = s * bkp + c * bkq
            for k in range(3):
                bpk, bqk = B[pp, k], B[qq, k]
                B[pp, k] = c * bpk - s * bqk
                B[qq, k] = s * bpk + c * bqk
            for k in range(3):
                vkp, vkq = V[k, pp], V[k, qq]
                V[k, pp] = c * vkp - s * vkq
                V[k, qq] = s * vkp + c * vkq
    for i in range(3):
        w[i] = B[i, i]
    # ascending order (insertion sort of three, columns with them)
    for i in range(1, 3):
        j = i
        while j > 0 and w[j - 1] > w[j]:
            w[j - 1], w[j] = w[j], w[j - 1]
            for k in range(3):
                V[k, j - 1], V[k, j] = V[k, j], V[k, j - 1]
            j -= 1


@nb.njit(**JIT)
def matvec(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = A x: ``out[i]`` = Σ_j A[i, j] x[j] for i < len(out), j < len(x) (a wider ``A`` is read
    in its first len(x) columns); each sum runs over j in order from 0.0 (IEEE, no reassociation)."""
    for i in range(out.shape[0]):
        s = 0.0
        for j in range(x.shape[0]):
            s += A[i, j] * x[j]
        out[i] = s


@nb.njit(**JIT)
def matmul(A: np.ndarray, B: np.ndarray, out: np.ndarray) -> None:
    """out = A B: ``out[i, j]`` = Σ_k A[i, k] B[k, j] for k < B.shape[0] over the shape of ``out``;
    each sum runs over k in order from 0.0 (as :func:`matvec`)."""
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            s = 0.0
            for k in range(B.shape[0]):
                s += A[i, k] * B[k, j]
            out[i, j] = s


@nb.njit(**JIT)
def cholesky_solve(M: np.ndarray, B: np.ndarray, L: np.ndarray, X: np.ndarray) -> bool:
    """X = M⁻¹ B for a symmetric positive definite ``M`` (n x n) and ``B`` (n x m), via the
    Cholesky factor L (scratch, n x n). False (X untouched) when M is not positive definite."""
    n = M.shape[0]
    for i in range(n):
        for j in range(i + 1):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    m = B.shape[1]
    for c in range(m):
        for i in range(n):  # L y = b
            s = B[i, c]
            for k in range(i):
                s -= L[i, k] * X[k, c]
            X[i, c] = s / L[i, i]
        for i in range(n - 1, -1, -1):  # Lᵀ x = y
            s = X[i, c]
            for k in range(i + 1, n):
                s -= L[k, i] * X[k, c]
            X[i, c] = s / L[i, i]
    return True


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module once."""
    n = 7
    chain = np.zeros((n + 1, CHAIN_ROWS, 3))
    z, ax, q = np.ones(n), np.tile([0.0, 0.0, 1.0], (n, 1)), np.zeros(n)
    chain_state(q, q, z, ax, chain, np.zeros((3, 3)))
    x, J = np.zeros(3), np.zeros((3, n))
    point_kinematics(chain, q, 3, x, x.copy(), J, x.copy(), x.copy())
    point_world(chain, 3, x, x.copy())
    eye = np.eye(n)
    for with_c in (True, False):
        model_terms(eye, eye, q, q, q, q, q, with_c, z, ax, eye.copy(), eye.copy(), q.copy(), q.copy(), q.copy(),
                    chain, np.zeros((3, 3)))
    sym_eig3(np.eye(3), np.zeros(3), np.zeros((3, 3)))
    all_finite(q)
    cholesky_solve(eye, np.zeros((n, 3)), np.zeros((n, n)), np.zeros((n, 3)))
    matvec(eye, q, q.copy())
    matmul(J, eye, J.copy())
