"""Compiled (numba) arithmetic of the estimator's cycle: the joint velocity from positions, the
residual update, the mass-error regressor and detection statistics, the residual-filtered contact
Jacobians, the single-contact force estimate and its smoothing. Each kernel computes exactly what
the documented formula of its module says (:mod:`.velocity`, :mod:`.residual`, :mod:`.detection`,
:mod:`.contact_force`). The modules' state machines (start, gaps, latches, the point policy) are
compiled too (``*_advance``, :func:`estimator_prepare`, :func:`estimator_cycle`): the classes' own
``update`` methods call them, and the estimator's whole cycle is three calls around Pinocchio. See
:mod:`anycontact.common.kernels` for why.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.common import kernels as ck
from anycontact.common.kernels import ACC, AXIS, CHAIN_ROWS, JIT, OMEGA, OMEGA_DOT, POS, sym_eig3

#: residual discretisations / torque quadratures as the kernel's integer codes
EXPONENTIAL, BACKWARD_EULER = 0, 1
TRAPEZOID, HOLD, INTERVAL = 0, 1, 2
#: detection statistics
STAT_MAX, STAT_L2 = 0, 1


@nb.njit(**JIT)
def residual_step(M: np.ndarray, C: np.ndarray, g: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float,
                  K: np.ndarray, discretisation: int, quadrature: int, advance: bool, p: np.ndarray,
                  p_prev: np.ndarray, nu: np.ndarray, nu_prev: np.ndarray, tau_now: np.ndarray,
                  tau_prev: np.ndarray, tau_hat: np.ndarray, r: np.ndarray) -> None:
    """p = M q̇, ν = Cᵀ q̇ − g, and (``advance``) one interval of the discrete residual:
    τ̂ = (p − p_prev)/Δt − (ν + ν_prev)/2 − τ̄, r ← a r + (1 − a) τ̂ (exponential, a = e^{−KΔt}) or
    r ← (r + KΔt τ̂)/(1 + KΔt) (backward Euler). ``*_prev`` hold the previous sample's values on
    entry and this sample's on return (the next interval starts here)."""
    coriolis_transpose_qd(C, qd, nu)  # ν's row holds Cᵀ q̇ until residual_step_ct makes it ν
    residual_step_ct(M, nu, g, qd, tau, dt, K, discretisation, quadrature, advance, p, p_prev, nu, nu_prev, tau_now,
                     tau_prev, tau_hat, r)


@nb.njit(**JIT)
def coriolis_transpose_qd(C: np.ndarray, qd: np.ndarray, out: np.ndarray) -> None:
    """out = Cᵀ q̇."""
    n = qd.shape[0]
    for i in range(n):
        sn = 0.0
        for j in range(n):
            sn += C[j, i] * qd[j]
        out[i] = sn


@nb.njit(**JIT)
def residual_step_ct(M: np.ndarray, ctqd: np.ndarray, g: np.ndarray, qd: np.ndarray, tau: np.ndarray, dt: float,
                     K: np.ndarray, discretisation: int, quadrature: int, advance: bool, p: np.ndarray,
                     p_prev: np.ndarray, nu: np.ndarray, nu_prev: np.ndarray, tau_now: np.ndarray,
                     tau_prev: np.ndarray, tau_hat: np.ndarray, r: np.ndarray) -> None:
    """:func:`residual_step` with Cᵀ q̇ given (``ctqd``, may be ``nu`` itself): for a caller that
    computes it without the Coriolis matrix (the emulator's KRC, in O(n))."""
    n = qd.shape[0]
    for i in range(n):
        sp = 0.0
        for j in range(n):
            sp += M[i, j] * qd[j]
        p[i] = sp
        nu[i] = ctqd[i] - g[i]
        tau_now[i] = tau[i]
    for i in range(n if advance else 0):
        th = (p[i] - p_prev[i]) / dt - 0.5 * (nu[i] + nu_prev[i])
        if quadrature == HOLD:
            th -= tau_prev[i]
        elif quadrature == INTERVAL:
            th -= tau_now[i]
        else:
            th -= 0.5 * (tau_now[i] + tau_prev[i])
        tau_hat[i] = th
        if discretisation == EXPONENTIAL:
            a = math.exp(-K[i] * dt)
            r[i] = r[i] * a + (1.0 - a) * th
        else:
            kd = K[i] * dt
            r[i] = (r[i] + kd * th) / (1.0 + kd)
    for i in range(n):
        p_prev[i] = p[i]
        nu_prev[i] = nu[i]
        tau_prev[i] = tau_now[i]


@nb.njit(**JIT)
def quadratic_velocity(q: np.ndarray, hist: np.ndarray, h1: float, h2: float, count: int, qd: np.ndarray,
                       qdd: np.ndarray) -> None:
    """q̇ and q̈ at the newest sample from the parabola through the last three positions (see
    :class:`anycontact.common.estimation.velocity.QuadraticVelocity`). ``hist`` (2, n) holds
    q_{k-1}, q_{k-2} on entry and q_k, q_{k-1} on return; ``h1`` = t_k − t_{k-1}, ``h2`` =
    t_{k-1} − t_{k-2} [s]; ``count`` = positions known before this one (0, 1, ≥ 2)."""
    n = q.shape[0]
    for i in range(n):
        if count <= 0:
            qd[i] = 0.0
            qdd[i] = 0.0
        elif count == 1:
            qd[i] = (q[i] - hist[0, i]) / h1
            qdd[i] = 0.0
        else:
            h12 = h1 + h2
            qd[i] = (q[i] * (2.0 * h1 + h2) / (h1 * h12) - hist[0, i] * h12 / (h1 * h2)
                     + hist[1, i] * h1 / (h2 * h12))
            qdd[i] = 2.0 * (q[i] / (h1 * h12) - hist[0, i] / (h1 * h2) + hist[1, i] / (h2 * h12))
        hist[1, i] = hist[0, i]
        hist[0, i] = q[i]


@nb.njit(**JIT)
def mass_error_regressor(chain: np.ndarray, com: np.ndarray, mass: np.ndarray, g0: float, qdd: np.ndarray,
                         M: np.ndarray, dynamic: bool, Y: np.ndarray, Mqdd: np.ndarray) -> None:
    """Y[i, l] = ∂τ_i/∂m_l = m_l (a_i × (c_l − o_i)) · (c̈_l + g0 ẑ) for joints i ≤ l (0 otherwise):
    the joint torque of link l's mass moving with its centre-of-mass acceleration c̈_l against
    gravity; a relative error s_l of link l's mass costs exactly Σ_l s_l Y[:, l] (centre of mass
    and rotational inertia fixed). ``dynamic`` False: c̈ = 0 (gravity only). c̈_l = the chain's
    q̈ = 0 acceleration of the centre of mass + Σ_{j ≤ l} (a_j × (c_l − o_j)) q̈_j. Also
    ``Mqdd`` = M q̈ [Nm]. After the model's update (chain at q, q̇)."""
    n = qdd.shape[0]
    R = chain[:, 0:3, :]
    p = chain[:, POS, :]
    ax = chain[:, AXIS, :]
    w = chain[:, OMEGA, :]
    wd = chain[:, OMEGA_DOT, :]
    acc = chain[:, ACC, :]
    c = np.empty(3)
    r = np.empty(3)
    a = np.empty(3)
    for i in range(n):
        s = 0.0
        for j in range(n):
            s += M[i, j] * qdd[j]
        Mqdd[i] = s if dynamic else 0.0
        for l in range(n):  # noqa: E741  (link index, the paper's letter)
            Y[i, l] = 0.0
    for l in range(1, n + 1):  # noqa: E741
        for k in range(3):
            r[k] = R[l, k, 0] * com[l - 1, 0] + R[l, k, 1] * com[l - 1, 1] + R[l, k, 2] * com[l - 1, 2]
            c[k] = p[l, k] + r[k]
        a[0] = a[1] = 0.0
        a[2] = g0
        if dynamic:
            # q̈ = 0 part: acc_l + ẇ_l × r + w_l × (w_l × r)
            w0, w1, w2 = w[l, 0], w[l, 1], w[l, 2]
            u0, u1, u2 = w1 * r[2] - w2 * r[1], w2 * r[0] - w0 * r[2], w0 * r[1] - w1 * r[0]
            a[0] += acc[l, 0] + (wd[l, 1] * r[2] - wd[l, 2] * r[1]) + (w1 * u2 - w2 * u1)
            a[1] += acc[l, 1] + (wd[l, 2] * r[0] - wd[l, 0] * r[2]) + (w2 * u0 - w0 * u2)
            a[2] += acc[l, 2] + (wd[l, 0] * r[1] - wd[l, 1] * r[0]) + (w0 * u1 - w1 * u0)
            for j in range(1, l + 1):
                d0, d1, d2 = c[0] - p[j, 0], c[1] - p[j, 1], c[2] - p[j, 2]
                qj = qdd[j - 1]
                a[0] += (ax[j, 1] * d2 - ax[j, 2] * d1) * qj
                a[1] += (ax[j, 2] * d0 - ax[j, 0] * d2) * qj
                a[2] += (ax[j, 0] * d1 - ax[j, 1] * d0) * qj
        for i in range(1, l + 1):
            d0, d1, d2 = c[0] - p[i, 0], c[1] - p[i, 1], c[2] - p[i, 2]
            j0 = ax[i, 1] * d2 - ax[i, 2] * d1
            j1 = ax[i, 2] * d0 - ax[i, 0] * d2
            j2 = ax[i, 0] * d1 - ax[i, 1] * d0
            Y[i - 1, l - 1] = mass[l - 1] * (j0 * a[0] + j1 * a[1] + j2 * a[2])


@nb.njit(**JIT)
def _statistic(x: np.ndarray, thr: np.ndarray, mode: int) -> float:
    if mode == STAT_MAX:
        m = 0.0
        for i in range(x.shape[0]):
            v = abs(x[i] / thr[i])
            if v > m:
                m = v
        return m
    s = 0.0
    for i in range(x.shape[0]):
        v = x[i] / thr[i]
        s += v * v
    return math.sqrt(s)


@nb.njit(**JIT)
def detection_statistics(r: np.ndarray, Y: np.ndarray, Mqdd: np.ndarray, base: np.ndarray, onset_base: np.ndarray,
                         mass_uncertainty: float, acceleration_uncertainty: float, onset_bound: bool, mode: int,
                         onset: bool, warmup: bool, isolation_ratio: float, baseline: np.ndarray, Y_base: np.ndarray,
                         Mqdd_base: np.ndarray, g_sens: np.ndarray, threshold_on: np.ndarray,
                         threshold_onset: np.ndarray, contact_torque: np.ndarray, out: np.ndarray,
                         release: float = 1.0, excess_norm: bool = False) -> None:
    """One cycle of the detector's arithmetic (see :mod:`.detection`), after
    :func:`mass_error_regressor` filled ``Y`` and ``Mqdd``.

    ĝ_i = Σ_l |Y_il| (the mass-error bound per unit relative error); θ_abs = base + ε ĝ + κ |M q̈|;
    ``warmup``: the baseline b and its model terms (Ȳ, M̄q̈) follow r, Y and M q̈; c = r − b;
    θ_onset = onset_base + ε Σ_l |Y_il − Ȳ_il| + κ |M q̈ − M̄q̈| (``onset_bound``; else onset_base);
    statistics of r over θ_abs and (``onset``) of c over θ_onset. ``out`` = [ratio_absolute,
    ratio_onset, isolated link (0..n), release statistic]: c over θ_off = ``release`` · onset_base +
    the model-error part of θ_onset (the onset latch clears below 1; only the base is scaled by the
    release ratio, because once the contact is gone c still holds the model error's change since
    the baseline froze, which the bound covers only whole).

    ``excess_norm``: the onset statistic is instead ‖(|c| − (θ_onset − onset_base))₊ ⊘ onset_base‖₂,
    the part of c beyond its own joint's model-error bound in units of that joint's onset_base,
    pooled over the joints (see :mod:`.detection`)."""
    n = r.shape[0]
    if warmup:
        for i in range(n):
            baseline[i] = r[i]
            Mqdd_base[i] = Mqdd[i]
            for l in range(n):  # noqa: E741
                Y_base[i, l] = Y[i, l]
    for i in range(n):
        s = 0.0
        d = 0.0
        for l in range(n):  # noqa: E741
            s += abs(Y[i, l])
            d += abs(Y[i, l] - Y_base[i, l])
        g_sens[i] = s
        threshold_on[i] = base[i] + mass_uncertainty * s + acceleration_uncertainty * abs(Mqdd[i])
        threshold_onset[i] = onset_base[i]
        if onset_bound:
            threshold_onset[i] += mass_uncertainty * d + acceleration_uncertainty * abs(Mqdd[i] - Mqdd_base[i])
        contact_torque[i] = r[i] - baseline[i]
    out[0] = _statistic(r, threshold_on, mode)
    if not onset:
        out[1] = 0.0
    elif excess_norm:
        s2 = 0.0
        for i in range(n):
            v = abs(contact_torque[i]) - (threshold_onset[i] - onset_base[i])
            if v > 0.0:
                v /= onset_base[i]
                s2 += v * v
        out[1] = math.sqrt(s2)
    else:
        out[1] = _statistic(contact_torque, threshold_onset, mode)
    m = 0.0
    s2 = 0.0
    for i in range(n if onset else 0):
        v = abs(contact_torque[i]) / (threshold_onset[i] - (1.0 - release) * onset_base[i])
        m = v if v > m else m
        s2 += v * v
    out[3] = m if mode == STAT_MAX else math.sqrt(s2)
    iso = 0
    for j in range(n - 1, -1, -1):
        if (abs(contact_torque[j]) > isolation_ratio * threshold_onset[j]
                or abs(r[j]) > isolation_ratio * threshold_on[j]):
            iso = j + 1
            break
    out[2] = iso


@nb.njit(**JIT)
def track_baseline(gain: float, r: np.ndarray, baseline: np.ndarray, Y: np.ndarray, Y_base: np.ndarray,
                   Mqdd: np.ndarray, Mqdd_base: np.ndarray) -> None:
    """b += gain (r − b), and the same first-order step for the model terms Ȳ, M̄q̈ the onset bound
    compares against (so b and its bound always describe the same weighted past)."""
    n = r.shape[0]
    for i in range(n):
        baseline[i] += gain * (r[i] - baseline[i])
        Mqdd_base[i] += gain * (Mqdd[i] - Mqdd_base[i])
        for l in range(n):  # noqa: E741
            Y_base[i, l] += gain * (Y[i, l] - Y_base[i, l])


@nb.njit(**JIT)
def track_baseline_row(i: int, gain: float, r: np.ndarray, baseline: np.ndarray, Y: np.ndarray, Y_base: np.ndarray,
                       Mqdd: np.ndarray, Mqdd_base: np.ndarray) -> None:
    """:func:`track_baseline` on joint ``i`` alone (b_i and the model terms of its row: the bound
    of joint i only involves row i, so each joint's baseline may follow r or not on its own)."""
    baseline[i] += gain * (r[i] - baseline[i])
    Mqdd_base[i] += gain * (Mqdd[i] - Mqdd_base[i])
    for l in range(r.shape[0]):  # noqa: E741
        Y_base[i, l] += gain * (Y[i, l] - Y_base[i, l])


#: modes of :func:`filter_link_jacobians`
JF_START, JF_ADVANCE, JF_HOLD = 0, 1, 2


@nb.njit(**JIT)
def filter_link_jacobians(chain: np.ndarray, K: np.ndarray, dt: float, discretisation: int, mode: int,
                          A_now: np.ndarray, B_now: np.ndarray, A_prev: np.ndarray, B_prev: np.ndarray,
                          A_f: np.ndarray, B_f: np.ndarray) -> None:
    """The residual's filter applied to every link's contact Jacobian (see :mod:`.contact_force`).

    The Jacobian column j of a point p (link frame) on link l is a_j × (p_l + R_l p − o_j) =
    A[l, j] + B[l, j] p with A[l, j] = a_j × (p_l − o_j) (3,) and B[l, j] = [a_j]× R_l (3, 3),
    j < l. ``mode`` JF_START: the filtered terms start at the current ones; JF_ADVANCE: one
    interval of the residual's filter on the interval mean, X_f ← a X_f + (1 − a)(X + X_prev)/2
    with a = e^{−K_j Δt} (exponential) or 1/(1 + K_j Δt) (backward Euler); JF_HOLD: the filter
    holds (a gap), the interval starts anew here. Arrays (n+1, n, 3) and (n+1, n, 3, 3)."""
    n = K.shape[0]
    R = chain[:, 0:3, :]
    p = chain[:, POS, :]
    ax = chain[:, AXIS, :]
    for l in range(1, n + 1):  # noqa: E741
        for j in range(l):
            k = j + 1
            a0, a1, a2 = ax[k, 0], ax[k, 1], ax[k, 2]
            d0, d1, d2 = p[l, 0] - p[k, 0], p[l, 1] - p[k, 1], p[l, 2] - p[k, 2]
            A_now[l, j, 0] = a1 * d2 - a2 * d1
            A_now[l, j, 1] = a2 * d0 - a0 * d2
            A_now[l, j, 2] = a0 * d1 - a1 * d0
            for c in range(3):  # column c of [a]× R_l = a × (column c of R_l)
                r0, r1, r2 = R[l, 0, c], R[l, 1, c], R[l, 2, c]
                B_now[l, j, 0, c] = a1 * r2 - a2 * r1
                B_now[l, j, 1, c] = a2 * r0 - a0 * r2
                B_now[l, j, 2, c] = a0 * r1 - a1 * r0
            if mode == JF_ADVANCE:
                if discretisation == EXPONENTIAL:
                    f = math.exp(-K[j] * dt)
                else:
                    f = 1.0 / (1.0 + K[j] * dt)
                g = 0.5 * (1.0 - f)
                for i in range(3):
                    A_f[l, j, i] = f * A_f[l, j, i] + g * (A_now[l, j, i] + A_prev[l, j, i])
                    for c in range(3):
                        B_f[l, j, i, c] = f * B_f[l, j, i, c] + g * (B_now[l, j, i, c] + B_prev[l, j, i, c])
            elif mode == JF_START:
                for i in range(3):
                    A_f[l, j, i] = A_now[l, j, i]
                    for c in range(3):
                        B_f[l, j, i, c] = B_now[l, j, i, c]
            for i in range(3):
                A_prev[l, j, i] = A_now[l, j, i]
                for c in range(3):
                    B_prev[l, j, i, c] = B_now[l, j, i, c]


@nb.njit(**JIT)
def filtered_point_jacobian(A_f: np.ndarray, B_f: np.ndarray, link: int, p_link: np.ndarray, J: np.ndarray) -> None:
    """J (3 x n) = the residual-filtered Jacobian of the point ``p_link`` on ``link``:
    column j = A_f[link, j] + B_f[link, j] p_link for j < link, zero beyond."""
    n = J.shape[1]
    for j in range(n):
        for i in range(3):
            if j < link:
                J[i, j] = (A_f[link, j, i] + B_f[link, j, i, 0] * p_link[0] + B_f[link, j, i, 1] * p_link[1]
                           + B_f[link, j, i, 2] * p_link[2])
            else:
                J[i, j] = 0.0


@nb.njit(**JIT)
def single_contact_force(J: np.ndarray, r: np.ndarray, sigma_min: float, damped: bool, damping: float,
                         force: np.ndarray, basis: np.ndarray, sigma: np.ndarray, fit: np.ndarray,
                         norms: np.ndarray, coef: np.ndarray, sigma_regain: float = 0.0, keep: int = 3) -> int:
    """F̂ = (J_cᵀ)^# r for one contact (3 x n Jacobian ``J``), from the eigen-decomposition of
    J Jᵀ = V diag(σ²) Vᵀ (the SVD of Jᵀ: singular values σ, right vectors V): truncated,
    F̂ = Σ_{σ_i > σ_min} v_i (v_iᵀ J r) / σ_i²; damped, v_i (v_iᵀ J r) / (σ_i² + λ²). ``basis``
    columns = v_i by decreasing σ, ``fit`` = r − Jᵀ F̂, ``norms`` = [‖fit‖, ‖r‖]. Returns the rank.
    ``coef`` (3,) [N]: every direction's own estimate (v_iᵀ J r) / σ_i² (damped: / (σ_i² + λ²)),
    also of the directions left out of F̂ (0 where σ_i = 0): what :func:`smooth_force` carries along.

    Rank hysteresis: the first ``keep`` directions (the previous cycle's rank) stay observable
    while σ_i > σ_min; a direction beyond them becomes observable only once σ_i > max(σ_min,
    ``sigma_regain``), so a σ_i hovering at σ_min does not flip the rank every few cycles (each flip
    restarts that direction's estimate; measured in motion: p95 up to 0.64 N)."""
    n = r.shape[0]
    A = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for k in range(n):
                s += J[i, k] * J[j, k]
            A[i, j] = s
    w = np.empty(3)
    V = np.empty((3, 3))
    sym_eig3(A, w, V)
    Jr = np.empty(3)
    for i in range(3):
        s = 0.0
        for k in range(n):
            s += J[i, k] * r[k]
        Jr[i] = s
    for i in range(3):
        force[i] = 0.0
    rank = 0
    for c in range(3):  # decreasing σ: eigenvalues come ascending
        e = 2 - c
        s2 = w[e] if w[e] > 0.0 else 0.0
        sg = math.sqrt(s2)
        sigma[c] = sg
        for i in range(3):
            basis[i, c] = V[i, e]
        proj = V[0, e] * Jr[0] + V[1, e] * Jr[1] + V[2, e] * Jr[2]
        thr = sigma_min if c < keep or sigma_regain <= sigma_min else sigma_regain
        observable = sg > thr and rank == c  # (σ decreasing: the observable ones come first)
        if observable:
            rank += 1
        own = proj / (s2 + damping * damping) if damped else (proj / s2 if s2 > 0.0 else 0.0)
        coef[c] = own
        if damped or observable:
            for i in range(3):
                force[i] += V[i, e] * own
    sf = 0.0
    sr = 0.0
    for k in range(n):
        fit[k] = r[k] - (J[0, k] * force[0] + J[1, k] * force[1] + J[2, k] * force[2])
        sf += fit[k] * fit[k]
        sr += r[k] * r[k]
    norms[0] = math.sqrt(sf)
    norms[1] = math.sqrt(sr)
    return rank


@nb.njit(**JIT)
def smooth_force(coef: np.ndarray, basis: np.ndarray, sigma: np.ndarray, n_dirs: int, dt: float, tau_r: float,
                 sigma_ref: float, tau_max: float, noise: float, gate: float, start: bool, state: np.ndarray,
                 out: np.ndarray, hidden_sigma: float = 0.0) -> None:
    """Conditioning-matched smoothing of F̂ (see :mod:`.contact_force`): along each direction v_i
    (columns of ``basis``, singular value σ_i, the raw estimate ``coef[i]`` [N] along it, from
    :func:`single_contact_force`) a first-order step towards ``coef[i]`` with time constant τ_i =
    min(τ_max, τ_r ((σ_ref/σ_i)² − 1)) (0 for σ_i ≥ σ_ref: no lag), opened towards a plain copy
    when the step e_i = coef[i] − state·v_i is large against that direction's expected noise n_i =
    ``noise``/σ_i [N]: gain g + (1 − g) min(1, (|e_i| / (``gate`` n_i))¹⁶), so a real change passes
    at once and only noise is smoothed (with the exponent 4 of before, a 2 n_i noise excursion
    opened the gate by 20 %, and the smoothed noise of an 8 cm direction in motion was 0.10-0.15 N
    instead of 0.07-0.09 N).

    ``out`` (3,) [N, world] is the result: ``state``'s projection on the first ``n_dirs`` (the
    observable) directions. ``state`` (3,) [N, world] is the whole smoothed force: with
    ``hidden_sigma`` > 0 the directions beyond ``n_dirs`` whose σ_i exceeds it are smoothed the same
    way (never output) and the others keep what the state held along them, so when the observable
    span turns while the arm moves, the part of a constant force that turns into it arrives with
    the estimate it already had instead of from zero through the smoothing (a 20 N link-4 push at
    rank 2 with 19 N along the unobservable direction, 0.6 rad/s, no sensor noise: mean error 0.20 →
    0.02 N; docs/estimator.md). ``hidden_sigma`` = 0:
    the state is ``out`` (components outside the observable span dropped). ``start``: state = the
    raw estimate (with ``hidden_sigma``, also along the hidden directions above it; 0 below)."""
    n0 = n1 = n2 = 0.0  # the new state, summed per direction (scalars: no array allocated per cycle)
    o0 = o1 = o2 = 0.0  # its observable part
    for c in range(3):
        observable = c < n_dirs
        sg = sigma[c]
        hidden = not observable and hidden_sigma > 0.0 and sg > hidden_sigma
        if not (observable or hidden or hidden_sigma > 0.0):
            continue  # dropped
        v0, v1, v2 = basis[0, c], basis[1, c], basis[2, c]
        s_state = v0 * state[0] + v1 * state[1] + v2 * state[2]
        if start:
            new = coef[c] if observable or hidden else 0.0
        elif not (observable or hidden):
            new = s_state  # below the hidden floor: kept as it was
        else:
            s_raw = coef[c]
            g = 1.0
            if sg < sigma_ref and sg > 0.0 and tau_r > 0.0:
                ratio = sigma_ref / sg
                tau = tau_r * (ratio * ratio - 1.0)
                if tau > tau_max:
                    tau = tau_max
                if tau > 0.0:
                    g = 1.0 - math.exp(-dt / tau) if dt > 0.0 else 0.0
                    if gate > 0.0 and noise > 0.0:
                        u = abs(s_raw - s_state) * sg / (gate * noise)
                        u = u * u
                        u = u * u
                        u = u * u
                        u = u * u  # u¹⁶: shut for noise (0.2 % open at 2/3 of the gate), open above the gate
                        g += (1.0 - g) * (u if u < 1.0 else 1.0)
            new = s_state + g * (s_raw - s_state)
        n0 += v0 * new
        n1 += v1 * new
        n2 += v2 * new
        if observable:
            o0 += v0 * new
            o1 += v1 * new
            o2 += v2 * new
    state[0] = n0
    state[1] = n1
    state[2] = n2
    out[0] = o0
    out[1] = o1
    out[2] = o2


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module once."""
    n = 7
    e, m = np.zeros(n), np.eye(n)
    residual_step(m, m, e, e, e, 0.005, np.ones(n), 0, 0, True, *(np.zeros(n) for _ in range(8)))
    quadratic_velocity(e, np.zeros((2, n)), 0.005, 0.005, 2, e.copy(), e.copy())
    chain = np.zeros((n + 1, CHAIN_ROWS, 3))
    Y, Yb = np.zeros((n, n)), np.zeros((n, n))
    mass_error_regressor(chain, np.zeros((n, 3)), np.ones(n), 9.81, e, m, True, Y, e.copy())
    detection_statistics(e, Y, e, np.ones(n), np.ones(n), 0.05, 0.05, True, 0, True, False, 1.0,
                         e.copy(), Yb, e.copy(), e.copy(), e.copy(), e.copy(), e.copy(), np.zeros(4), 0.5, True)
    track_baseline(0.01, e, e.copy(), Y, Yb, e, e.copy())
    track_baseline_row(0, 0.01, e, e.copy(), Y, Yb, e, e.copy())
    edge_hold(e, 0.005, True, False, Y, Yb.copy(), np.zeros((DV_ROWS, n)), np.zeros(11))
    release_statistic(e, e, np.ones(n), 0.5, 0)
    a3, b3 = np.zeros((n + 1, n, 3)), np.zeros((n + 1, n, 3, 3))
    filter_link_jacobians(chain, np.ones(n), 0.005, 0, JF_ADVANCE, a3, b3, a3.copy(), b3.copy(), a3.copy(), b3.copy())
    filtered_point_jacobian(a3, b3, 3, np.zeros(3), np.zeros((3, n)))
    single_contact_force(np.ones((3, n)), e, 0.03, False, 0.02, np.zeros(3), np.zeros((3, 3)), np.zeros(3), e.copy(),
                         np.zeros(2), np.zeros(3))
    smooth_force(np.zeros(3), np.eye(3), np.ones(3), 3, 0.005, 0.02, 0.15, 0.1, 0.02, 3.0, False, np.zeros(3),
                 np.zeros(3), 0.02)
    lowpass_velocity(e, 1, 0.005, 0.5, 10, np.zeros(1, dtype=np.int64), e.copy(), e.copy())


# --------------------------------------------------------------------------- the state machines
# The modules' per-sample logic (start, gaps, latches, the point policy) as compiled code too, so the
# estimator's whole cycle after Pinocchio is one call (:func:`estimator_cycle`); each class's own
# ``update`` calls the same function. Scalar state lives in small arrays (indices below).

#: QuadraticVelocity state: float [h_prev], int [count]
#: MomentumResidual rows of its (RS_ROWS, n) state: p, p_prev, ν, ν_prev, τ, τ_prev, τ̂, r
RS_P, RS_P_PREV, RS_NU, RS_NU_PREV, RS_TAU, RS_TAU_PREV, RS_TAU_HAT, RS_R = range(8)
RS_ROWS = 8
#: its scalars: float [t_prev, last_dt], int [initialised, samples, gaps, last_step];
#: config float [max_gap_s, rest_velocity], int [discretisation, quadrature, static start]
RF_T_PREV, RF_LAST_DT = 0, 1
RI_INIT, RI_SAMPLES, RI_GAPS, RI_LAST_STEP = 0, 1, 2, 3


@nb.njit(**JIT)
def lowpass_velocity(q: np.ndarray, periods: int, period_s: float, alpha: float, max_gap: int, started: np.ndarray,
                     q_prev: np.ndarray, qd: np.ndarray) -> None:
    """:class:`~.velocity.VelocityFilter`'s update: the backward difference over ``periods`` · T, then
    qd += α (q̇_raw − qd); restart (qd = 0) on the first sample, after a gap (> ``max_gap``) or for
    ``periods`` ≤ 0. ``started`` (1,) int64. The same operations in the same order as the numpy form."""
    n = q.shape[0]
    if started[0] == 0 or periods <= 0 or periods > max_gap:
        for i in range(n):
            q_prev[i] = q[i]
            qd[i] = 0.0
        started[0] = 1
        return
    h = 1.0 / (periods * period_s)
    for i in range(n):
        raw = (q[i] - q_prev[i]) * h
        raw -= qd[i]
        raw *= alpha
        qd[i] += raw
        q_prev[i] = q[i]


@nb.njit(**JIT)
def velocity_advance(q: np.ndarray, periods: int, period_s: float, max_gap: int, hist: np.ndarray, qd: np.ndarray,
                     qdd: np.ndarray, state_f: np.ndarray, state_i: np.ndarray) -> None:
    """One sample of :class:`~anycontact.common.estimation.velocity.QuadraticVelocity` (restart
    after a gap of more than ``max_gap`` periods, then :func:`quadratic_velocity`)."""
    if state_i[0] and (periods <= 0 or periods > max_gap):
        state_i[0] = 0
    h = (periods if periods > 1 else 1) * period_s
    count = state_i[0]
    quadratic_velocity(q, hist, h, state_f[0], count if count < 2 else 2, qd, qdd)
    state_f[0] = h
    state_i[0] = count + 1


@nb.njit(**JIT)
def residual_advance(M: np.ndarray, C: np.ndarray, g: np.ndarray, qd: np.ndarray, tau: np.ndarray, t: float,
                     velocity_valid: bool, K: np.ndarray, cfg_f: np.ndarray, cfg_i: np.ndarray, S: np.ndarray,
                     state_f: np.ndarray, state_i: np.ndarray) -> None:
    """:func:`residual_advance_ct` with Cᵀ q̇ from the Coriolis matrix ``C``."""
    coriolis_transpose_qd(C, qd, S[RS_NU])  # ν's row holds Cᵀ q̇ until residual_step_ct makes it ν
    residual_advance_ct(M, S[RS_NU], g, qd, tau, t, velocity_valid, K, cfg_f, cfg_i, S, state_f, state_i)


@nb.njit(**JIT)
def residual_advance_ct(M: np.ndarray, ctqd: np.ndarray, g: np.ndarray, qd: np.ndarray, tau: np.ndarray, t: float,
                        velocity_valid: bool, K: np.ndarray, cfg_f: np.ndarray, cfg_i: np.ndarray, S: np.ndarray,
                        state_f: np.ndarray, state_i: np.ndarray) -> None:
    """One sample of :meth:`~anycontact.common.estimation.residual.MomentumResidual.update`: the
    start (p(0), r = 0 or the static balance), a gap or restarting velocity (hold, re-anchor) or one
    interval of :func:`residual_step`; ``state_i[RI_LAST_STEP]`` says which (JF_*, -1 not started)."""
    state_i[RI_SAMPLES] += 1
    initialised = state_i[RI_INIT] != 0
    if not velocity_valid and not initialised:
        state_i[RI_LAST_STEP] = -1
        return
    dt = t - state_f[RF_T_PREV]
    advance = initialised and velocity_valid and 0.0 < dt <= cfg_f[0]
    residual_step_ct(M, ctqd, g, qd, tau, dt if advance else 1.0, K, cfg_i[0], cfg_i[1], advance, S[RS_P],
                     S[RS_P_PREV], S[RS_NU], S[RS_NU_PREV], S[RS_TAU], S[RS_TAU_PREV], S[RS_TAU_HAT], S[RS_R])
    n = qd.shape[0]
    if not initialised:
        vmax = 0.0
        for i in range(n):
            if abs(qd[i]) > vmax:
                vmax = abs(qd[i])
        static = cfg_i[2] != 0 and vmax < cfg_f[1]
        for i in range(n):
            S[RS_R, i] = g[i] - tau[i] if static else 0.0  # at rest: τ_ext = g - τ
        state_i[RI_INIT] = 1
        state_i[RI_LAST_STEP] = JF_START
    elif not advance:
        state_i[RI_GAPS] += 1 if velocity_valid else 0
        state_i[RI_LAST_STEP] = JF_HOLD
    else:
        state_i[RI_LAST_STEP] = JF_ADVANCE
    state_f[RF_LAST_DT] = dt
    state_f[RF_T_PREV] = t


#: ContactDetector rows of its (DV_ROWS, n) vectors
DV_BASE, DV_ONSET_BASE, DV_G_SENS, DV_THR_ON, DV_THR_ONSET, DV_BASELINE, DV_BASELINE_MQDD, DV_CONTACT = range(8)
DV_MQDD, DV_ZERO = 8, 9
#: the edge test's fast filter of r and M q̈, its held edge (0 none, ±1 the sign of the edge that froze
#: the baseline), the time held [s] and whether the edge test fired last cycle (0/1)
DV_FAST, DV_FAST_MQDD, DV_EDGE_HOLD, DV_EDGE_T, DV_EDGE_ON = 10, 11, 12, 13, 14
#: the residual's level before the held edge [Nm] and the largest jump from it since, along the edge's sign [Nm]
DV_EDGE_REF, DV_EDGE_JUMP = 15, 16
#: after a held edge went: the release's sign (no new hold of it) and the time left of that block [s]
DV_EDGE_BLOCK, DV_EDGE_BLOCK_T = 17, 18
#: the fast filter's value on the last cycle the edge test was quiet (the level before an edge) [Nm],
#: and the residual's level before the detected contact's onset [Nm]
DV_PRE_EDGE, DV_ONSET_REF = 19, 20
#: the sign of the edge the test fires on (±1), and per joint whether, since the onset, an edge went
#: back towards the onset level (the contact's release seen: 1)
DV_EDGE_SIGN, DV_RELEASE_SEEN = 21, 22
#: whether the edge test fired on the cycle before (scratch of detector_advance)
DV_EDGE_WAS = 23
DV_ROWS = 24
#: its scalars: float [elapsed, ratio_absolute, ratio_onset, isolated link, release statistic, ratio],
#: int [detected, onsets, absolute latch state, its count, onset latch state, its count]
DF_ELAPSED, DF_RATIO_ABS, DF_RATIO_ONSET, DF_ISOLATED, DF_RATIO_RELEASE, DF_RATIO = range(6)
DI_DETECTED, DI_ONSETS, DI_LATCH_ABS, DI_LATCH_ONSET = 0, 1, 2, 4
#: config float [ε, κ, isolation_ratio, baseline_time_s, warmup_s, track_ratio, release_ratio, g0,
#: edge_time_s, edge_ratio, edge_hold_s],
#: int [on_cycles, off_cycles, mode, onset_model_bound, dynamic, release scales only the base,
#: the onset statistic is the pooled excess over the model-error bound, re-anchor at a contact's end]
DC_EPS, DC_KAPPA, DC_ISO, DC_BASELINE_T, DC_WARMUP, DC_TRACK, DC_RELEASE, DC_G0 = range(8)
DC_EDGE_T, DC_EDGE_RATIO, DC_EDGE_HOLD = 8, 9, 10
DCI_ON, DCI_OFF, DCI_MODE, DCI_BOUND, DCI_DYNAMIC, DCI_RELEASE_BASE, DCI_EXCESS = range(7)
DCI_REANCHOR = 7  # a contact's end re-anchors the baseline on the edge test's fast filter
DCI_RELEASE_REF = 8  # the onset latch also clears once r is back at its level before the onset


@nb.njit(**JIT)
def release_statistic(r: np.ndarray, ref: np.ndarray, threshold_onset: np.ndarray, release: float,
                      mode: int) -> float:
    """The onset latch's second release statistic: |r − ``ref``| over ``release`` · θ_onset [-]
    (r, ref, θ_onset [Nm]; ``ref`` the residual's level before the contact's onset), max or l2 over
    the joints. Stricter than the statistic of c (whose θ_off scales only the base): ``ref`` is
    the level of the onset's own instant, so the model error's change since is within the same
    bound, and half of the whole θ_onset keeps a contact that is only partly gone latched."""
    m = 0.0
    s2 = 0.0
    for i in range(r.shape[0]):
        v = abs(r[i] - ref[i]) / (release * threshold_onset[i])
        m = v if v > m else m
        s2 += v * v
    return m if mode == STAT_MAX else math.sqrt(s2)


@nb.njit(**JIT)
def latch_update(state: np.ndarray, at: int, x: float, release: float, on: int, off: int,
                 x_off: float = -1.0) -> bool:
    """Hysteresis (state[at] the flag, state[at + 1] the count): set after ``on`` cycles with
    x > 1, cleared after ``off`` cycles with x < ``release`` (or, ``x_off`` ≥ 0, with x_off < 1)."""
    if state[at]:
        low = x_off < 1.0 if x_off >= 0.0 else x < release
        state[at + 1] = state[at + 1] + 1 if low else 0
        if state[at + 1] >= off:
            state[at] = 0
            state[at + 1] = 0
    else:
        state[at + 1] = state[at + 1] + 1 if x > 1.0 else 0
        if state[at + 1] >= on:
            state[at] = 1
            state[at + 1] = 0
    return state[at] != 0


@nb.njit(**JIT)
def edge_hold(r: np.ndarray, dt: float, warmup: bool, detected: bool, Y: np.ndarray, Y_fast: np.ndarray,
              V: np.ndarray, cfg_f: np.ndarray) -> None:
    """The baseline's edge hold (see :mod:`.detection`): per joint, the edge test
    |r − b_f| > ε Σ_l |Y_il − Y_f,il| + κ |M q̈ − (M q̈)_f|_i + edge_ratio · onset_base_i, with b_f,
    Y_f, (M q̈)_f the same first-order filter of r, Y, M q̈ with time constant edge_time_s (the
    exact bound of a mass error's change over that short past, plus noise). Where it starts to fire
    the edge's sign is held (``V[DV_EDGE_HOLD]``) and the onset baseline of that joint stops
    following r; an edge of the other sign (the release), or edge_hold_s, clears it. Then the fast
    filter advances (``warmup``: it follows r exactly and nothing is held)."""
    n = r.shape[0]
    if warmup:
        for i in range(n):
            V[DV_FAST, i] = r[i]
            V[DV_FAST_MQDD, i] = V[DV_MQDD, i]
            V[DV_EDGE_HOLD, i] = 0.0
            V[DV_EDGE_T, i] = 0.0
            V[DV_EDGE_ON, i] = 0.0
            V[DV_EDGE_BLOCK, i] = 0.0
            V[DV_PRE_EDGE, i] = r[i]
            for l in range(n):  # noqa: E741
                Y_fast[i, l] = Y[i, l]
        return
    eps, kappa, ratio, hold_s = cfg_f[DC_EPS], cfg_f[DC_KAPPA], cfg_f[DC_EDGE_RATIO], cfg_f[DC_EDGE_HOLD]
    gain = 1.0 - math.exp(-dt / cfg_f[DC_EDGE_T]) if dt > 0.0 else 0.0
    for i in range(n):
        if V[DV_EDGE_ON, i] == 0.0:  # quiet until now: the level an edge starting here jumps from
            V[DV_PRE_EDGE, i] = V[DV_FAST, i]
        d = 0.0
        for l in range(n):  # noqa: E741
            d += abs(Y[i, l] - Y_fast[i, l])
        x = r[i] - V[DV_FAST, i]
        bound = eps * d + kappa * abs(V[DV_MQDD, i] - V[DV_FAST_MQDD, i]) + ratio * V[DV_ONSET_BASE, i]
        # on above the bound, off below half of it (noise near the bound is one edge, not several)
        fires = abs(x) > (0.5 * bound if V[DV_EDGE_ON, i] != 0.0 else bound)
        sign = 1.0 if x > 0.0 else -1.0
        held = V[DV_EDGE_HOLD, i]
        if held != 0.0:
            V[DV_EDGE_T, i] += dt if dt > 0.0 else 0.0
            jump = held * (r[i] - V[DV_EDGE_REF, i])
            if jump > V[DV_EDGE_JUMP, i]:
                V[DV_EDGE_JUMP, i] = jump
            # gone: back below half the jump (the release), or held for edge_hold_s
            if V[DV_EDGE_T, i] > hold_s or jump < 0.5 * V[DV_EDGE_JUMP, i]:
                V[DV_EDGE_HOLD, i] = 0.0
                # the release's own edge, which the test may see now or a little later, is not a new one
                V[DV_EDGE_BLOCK, i] = -held
                V[DV_EDGE_BLOCK_T, i] = 3.0 * cfg_f[DC_EDGE_T]
                held = 0.0
        if V[DV_EDGE_BLOCK, i] != 0.0:
            V[DV_EDGE_BLOCK_T, i] -= dt if dt > 0.0 else 0.0
            if V[DV_EDGE_BLOCK_T, i] <= 0.0:
                V[DV_EDGE_BLOCK, i] = 0.0
        # a new edge (none while a contact is detected: the baseline is frozen then anyway, and the
        # detected contact's release is not an edge to hold)
        # an edge back towards the baseline (c before it of the other sign, beyond noise) undoes what
        # the baseline had absorbed: holding it would keep that in c
        pre = V[DV_FAST, i] - V[DV_BASELINE, i]
        towards = sign * pre < -ratio * V[DV_ONSET_BASE, i]
        if fires and V[DV_EDGE_ON, i] == 0.0 and V[DV_EDGE_BLOCK, i] != sign and not detected and not towards:
            if held == -sign:  # the other way: what was held is gone
                V[DV_EDGE_HOLD, i] = 0.0
                V[DV_EDGE_BLOCK, i] = sign
                V[DV_EDGE_BLOCK_T, i] = 3.0 * cfg_f[DC_EDGE_T]
            else:
                V[DV_EDGE_HOLD, i] = sign
                V[DV_EDGE_T, i] = 0.0
                if held == 0.0:  # the level before it: the fast filter has not followed the jump yet
                    V[DV_EDGE_REF, i] = V[DV_FAST, i]
                    V[DV_EDGE_JUMP, i] = sign * x
        V[DV_EDGE_ON, i] = 1.0 if fires else 0.0
        V[DV_EDGE_SIGN, i] = sign
        V[DV_FAST, i] += gain * (r[i] - V[DV_FAST, i])
        V[DV_FAST_MQDD, i] += gain * (V[DV_MQDD, i] - V[DV_FAST_MQDD, i])
        for l in range(n):  # noqa: E741
            Y_fast[i, l] += gain * (Y[i, l] - Y_fast[i, l])


@nb.njit(**JIT)
def detector_advance(r: np.ndarray, dt: float, qdd: np.ndarray, chain: np.ndarray, com: np.ndarray,
                     mass: np.ndarray, M: np.ndarray, Y: np.ndarray, Y_base: np.ndarray, V: np.ndarray,
                     cfg_f: np.ndarray, cfg_i: np.ndarray, state_f: np.ndarray, state_i: np.ndarray) -> bool:
    """One cycle of :meth:`~anycontact.common.estimation.detection.ContactDetector.update`: the
    regressor, the statistics, both latches and the baseline's tracking. Returns ``detected``."""
    state_f[DF_ELAPSED] += dt if dt > 0.0 else 0.0
    tracking = cfg_f[DC_BASELINE_T] > 0.0
    onset = tracking and state_f[DF_ELAPSED] > cfg_f[DC_WARMUP]
    mass_error_regressor(chain, com, mass, cfg_f[DC_G0], qdd, M, cfg_i[DCI_DYNAMIC] != 0, Y, V[DV_MQDD])
    detection_statistics(r, Y, V[DV_MQDD], V[DV_BASE], V[DV_ONSET_BASE], cfg_f[DC_EPS], cfg_f[DC_KAPPA],
                         cfg_i[DCI_BOUND] != 0, cfg_i[DCI_MODE], onset, tracking and not onset, cfg_f[DC_ISO],
                         V[DV_BASELINE], Y_base, V[DV_BASELINE_MQDD], V[DV_G_SENS], V[DV_THR_ON], V[DV_THR_ONSET],
                         V[DV_CONTACT], state_f[DF_RATIO_ABS:DF_RATIO_RELEASE + 1], cfg_f[DC_RELEASE],
                         cfg_i[DCI_EXCESS] != 0)
    ra, ro = state_f[DF_RATIO_ABS], state_f[DF_RATIO_ONSET]
    state_f[DF_RATIO] = ra if ra > ro else ro
    was = state_i[DI_DETECTED] != 0
    n = r.shape[0]
    edges = cfg_f[DC_EDGE_T] > 0.0 and tracking
    x_off = state_f[DF_RATIO_RELEASE] if cfg_i[DCI_RELEASE_BASE] else -1.0
    released = False
    for i in range(n):
        released = released or V[DV_RELEASE_SEEN, i] != 0.0
    if x_off >= 0.0 and edges and onset and was and released and cfg_i[DCI_RELEASE_REF]:
        # once an edge went back towards the level before the onset (the contact's release seen),
        # the contact is also gone when r is back at that level: a baseline that held an offset at
        # the onset (drift it had not followed, an undetectable step it had) keeps that offset in c
        # after the release, and c alone would hold the latch for as long as the offset lasts
        x_ref = release_statistic(r, V[DV_ONSET_REF], V[DV_THR_ONSET], cfg_f[DC_RELEASE], cfg_i[DCI_MODE])
        x_off = x_ref if x_ref < x_off else x_off
    a = latch_update(state_i, DI_LATCH_ABS, ra, 1.0, cfg_i[DCI_ON], cfg_i[DCI_OFF])
    o = latch_update(state_i, DI_LATCH_ONSET, ro, cfg_f[DC_RELEASE], cfg_i[DCI_ON], cfg_i[DCI_OFF], x_off)
    detected = a or o
    state_i[DI_DETECTED] = 1 if detected else 0
    if detected and not was:
        state_i[DI_ONSETS] += 1
    track = ro
    if cfg_i[DCI_EXCESS]:  # the baseline freezes on the per-joint ratio |c_i| / θ_onset,i, as without it: the
        # pooled excess stays 0 while c is within the bound, and a step too small to detect would be absorbed
        track = 0.0
        for i in range(r.shape[0]):
            v = abs(V[DV_CONTACT, i]) / V[DV_THR_ONSET, i]
            track = v if v > track else track
    if edges and onset and was and not detected and cfg_i[DCI_REANCHOR]:
        # the contact is gone: r is the model error again, but the baseline frozen since the onset
        # still holds r of then, and c the mass error's drift since (within the bound, yet a next
        # step lands on it and looks like nothing, or its release like a step). Where the edge test
        # holds no edge (the contact's onset edge was undone by its release, or never showed on
        # that joint) re-anchor b_i and row i of Ȳ, M̄q̈ on this cycle's r, Y, M q̈: one weighted
        # past of all three, so the onset bound stays exact. A joint still holding an edge may still
        # carry the contact (the latch clears on the whole model-error bound): it keeps its baseline.
        for i in range(n):
            if V[DV_EDGE_HOLD, i] == 0.0:
                V[DV_BASELINE, i] = r[i]
                V[DV_BASELINE_MQDD, i] = V[DV_MQDD, i]
                for l in range(n):  # noqa: E741
                    Y_base[i, l] = Y[i, l]
    if edges:  # Y_base is (2n, n): rows n.. the edge test's fast filter of Y
        for i in range(n):
            V[DV_EDGE_WAS, i] = V[DV_EDGE_ON, i]
        edge_hold(r, dt, not onset, detected, Y, Y_base[n:], V, cfg_f)
        if detected and not was:
            # the level before the onset: the fast filter before the edge where the edge test fires
            # on this contact, its present value (r 40 ms smoothed) on a quiet joint
            for i in range(n):
                V[DV_ONSET_REF, i] = V[DV_PRE_EDGE, i]
                V[DV_RELEASE_SEEN, i] = 0.0
        elif detected:
            for i in range(n):  # an edge starting now that goes back towards the onset level: the release
                away = V[DV_PRE_EDGE, i] - V[DV_ONSET_REF, i]
                if (V[DV_EDGE_ON, i] != 0.0 and V[DV_EDGE_WAS, i] == 0.0
                        and V[DV_EDGE_SIGN, i] * away < -cfg_f[DC_EDGE_RATIO] * V[DV_ONSET_BASE, i]):
                    V[DV_RELEASE_SEEN, i] = 1.0
    if onset and not detected and track <= cfg_f[DC_TRACK] and dt > 0.0:
        # track slow model errors only while nothing is going on (frozen from the first cycle above)
        gain = 1.0 - math.exp(-dt / cfg_f[DC_BASELINE_T])
        if edges:
            for i in range(n):  # a joint whose residual jumped faster than a model error can keeps its baseline
                if V[DV_EDGE_HOLD, i] == 0.0:
                    track_baseline_row(i, gain, r, V[DV_BASELINE], Y, Y_base, V[DV_MQDD], V[DV_BASELINE_MQDD])
        else:
            track_baseline(gain, r, V[DV_BASELINE], Y, Y_base, V[DV_MQDD], V[DV_BASELINE_MQDD])
    return detected


#: ContactEstimator scalars: float [t_prev, dt], int [has a previous sample, velocity ready at the
#: previous sample, residual input valid, the single contact's link last cycle (0: none), its rank]
EF_T_PREV, EF_DT = 0, 1
EI_HAS_PREV, EI_READY_PREV, EI_VALID, EI_SMOOTH_LINK, EI_RANK_PREV = 0, 1, 2, 3, 4
#: its config: float [sigma_min, damping, τ_r, smoothing σ_ref, τ_max, noise, gate, fit tol abs, rel, period_s,
#: σ a direction needs to become observable again, σ above which a direction beyond the rank is smoothed too],
#: int [lag compensation, damped, smoothing, compensate bias, force only when detected, discretisation,
#: max point age ns, quadratic velocity, velocity max_gap, the model computes the Coriolis matrix,
#: the acceleration torque from M's diagonal]
EC_SIGMA_MIN, EC_DAMPING, EC_TAU_R, EC_SMOOTH_SIGMA, EC_SMOOTH_MAX, EC_SMOOTH_NOISE, EC_SMOOTH_GATE = range(7)
EC_FIT_ABS, EC_FIT_REL, EC_PERIOD, EC_SIGMA_REGAIN, EC_HIDDEN_SIGMA = 7, 8, 9, 10, 11
ECI_LAG, ECI_DAMPED, ECI_SMOOTH, ECI_BIAS, ECI_FORCE_ONLY, ECI_DISC, ECI_MAX_AGE, ECI_QUADRATIC, ECI_MAX_GAP = range(9)
ECI_WITH_C = 9
ECI_ACC_DIAGONAL = 10  # the acceleration torque is β_i M_ii q̈_i (1) or β_i (M q̈)_i (0)
#: the point report: int [count, valid, oldest stamp ns]
PM_COUNT, PM_VALID, PM_OLDEST = 0, 1, 2
#: the cycle's scalar results: float [detection_ratio, point_age_s, fit_error_norm], int [detected,
#: isolated_link, point_status, n_contacts, force_valid, rank, link_consistent, fit_consistent,
#: several contacts (the caller solves their forces)]
OF_RATIO, OF_AGE, OF_FIT = 0, 1, 2
OI_DETECTED, OI_ISOLATED, OI_STATUS, OI_N, OI_VALID, OI_RANK, OI_LINK_OK, OI_FIT_OK, OI_MULTI = range(9)
#: PointStatus values
P_OK, P_MISSING, P_STALE, P_INVALID = 0, 1, 2, 3
#: rows of the estimator's (S3_ROWS, 3) scratch: ẋ, J̇q̇, F̂ (one contact), smoothed F̂, [‖fit‖, ‖r‖, -],
#: every direction's own estimate (single_contact_force's ``coef``), the smoothing's whole state
S3_XD, S3_JDQD, S3_FORCE, S3_SMOOTHED, S3_NORMS, S3_COEF, S3_STATE = range(7)
S3_ROWS = 7


@nb.njit(**JIT)
def estimator_prepare(t: float, q: np.ndarray, qd_in: np.ndarray, cfg_f: np.ndarray, cfg_i: np.ndarray,
                      vel_hist: np.ndarray, vel_qd: np.ndarray, vel_qdd: np.ndarray, vel_f: np.ndarray,
                      vel_i: np.ndarray, model_q: np.ndarray, model_qd: np.ndarray, est_qd: np.ndarray,
                      state_f: np.ndarray, state_i: np.ndarray) -> None:
    """The part of :meth:`~anycontact.common.estimation.estimator.ContactEstimator.step` before the
    dynamics: Δt, q̇ (the parabola's, or ``qd_in``), whether the residual may use it, and the model's
    (q, q̇) inputs. q̈ for the detector is ``vel_qdd`` (zeros while the parabola restarts; set to
    zeros with an input q̇)."""
    dt = t - state_f[EF_T_PREV] if state_i[EI_HAS_PREV] else 0.0
    state_f[EF_T_PREV] = t
    state_f[EF_DT] = dt
    state_i[EI_HAS_PREV] = 1
    n = q.shape[0]
    if cfg_i[ECI_QUADRATIC]:
        periods = 0
        if dt > 0.0:
            periods = int(np.rint(dt / cfg_f[EC_PERIOD]))  # Python's round: half to even
            if periods < 1:
                periods = 1
        velocity_advance(q, periods, cfg_f[EC_PERIOD], cfg_i[ECI_MAX_GAP], vel_hist, vel_qd, vel_qdd, vel_f, vel_i)
        ready = vel_i[0] >= 3
        state_i[EI_VALID] = 1 if ready and state_i[EI_READY_PREV] else 0
        state_i[EI_READY_PREV] = 1 if ready else 0
        for i in range(n):  # (q̈ is 0 while not ready: fewer than three positions)
            est_qd[i] = vel_qd[i]
    else:
        state_i[EI_VALID] = 1
        for i in range(n):
            est_qd[i] = qd_in[i]
            vel_qdd[i] = 0.0
    for i in range(n):
        model_q[i] = q[i]
        model_qd[i] = est_qd[i]


@nb.njit(**JIT)
def estimator_cycle(t: float, now_ns: int, tau: np.ndarray, cfg_f: np.ndarray, cfg_i: np.ndarray,
                    state_f: np.ndarray, state_i: np.ndarray,
                    M_pin: np.ndarray, C_pin: np.ndarray, g_pin: np.ndarray, nle_pin: np.ndarray, model_q: np.ndarray,
                    model_qd: np.ndarray, added_inertia: np.ndarray, z_offset: np.ndarray, axis: np.ndarray,
                    M: np.ndarray, C: np.ndarray, g: np.ndarray, nle: np.ndarray, cq: np.ndarray, chain: np.ndarray,
                    rot: np.ndarray,
                    K: np.ndarray, res_cfg_f: np.ndarray, res_cfg_i: np.ndarray, RS: np.ndarray, res_f: np.ndarray,
                    res_i: np.ndarray, A_now: np.ndarray, B_now: np.ndarray, A_prev: np.ndarray,
                    B_prev: np.ndarray, A_f: np.ndarray, B_f: np.ndarray,
                    qdd: np.ndarray, com: np.ndarray, mass: np.ndarray, Y: np.ndarray, Y_base: np.ndarray,
                    DV: np.ndarray, det_cfg_f: np.ndarray, det_cfg_i: np.ndarray, det_f: np.ndarray,
                    det_i: np.ndarray,
                    pt_link: np.ndarray, pt_p: np.ndarray, pt_meta: np.ndarray,
                    out_r: np.ndarray, out_thr: np.ndarray, out_link: np.ndarray, out_point_link: np.ndarray,
                    out_point_world: np.ndarray, out_force: np.ndarray, basis: np.ndarray, sigma: np.ndarray,
                    out_f: np.ndarray, out_i: np.ndarray,
                    jacs: np.ndarray, s3: np.ndarray, fit: np.ndarray, tq: np.ndarray) -> None:
    """The estimator's cycle after Pinocchio's dynamics (M, C, g of (q, q̇) in ``*_pin``), in one
    call: the model's terms and chain (:func:`~anycontact.common.kernels.model_terms`), the residual
    (:func:`residual_advance`), the residual-filtered link Jacobians, the detector
    (:func:`detector_advance`), the point policy and, for one contact, F̂ with its smoothing; the
    results go into the estimate's arrays and ``out_f`` / ``out_i`` (OF_* / OI_*). With several
    contacts the kinematics are done here and ``out_i[OI_MULTI]`` asks the caller for the forces.
    ``A_*``, ``B_*``: the arrays of :func:`filter_link_jacobians`; ``jacs`` (2, N, 3, n):
    the points' Jacobians and their filtered ones. ``tq`` (2, n): row 0 the acceleration torque
    gain β, row 1 the torque the residual uses, τ + β ⊙ diag(M) ⊙ q̈ (``cfg_i[ECI_ACC_DIAGONAL]``, the
    default) or τ + β ⊙ (M q̈) [Nm] (:class:`~.estimator.EstimatorConfig`)."""
    ck.model_terms(M_pin, C_pin, g_pin, nle_pin, model_q, model_qd, added_inertia, cfg_i[ECI_WITH_C] != 0, z_offset,
                axis, M, C, g, nle, cq, chain, rot)
    dt = state_f[EF_DT]
    n = tau.shape[0]
    diagonal = cfg_i[ECI_ACC_DIAGONAL] != 0
    for i in range(n):
        s = 0.0
        b = tq[0, i]
        if b != 0.0:
            if diagonal:  # the joint's own inertial torque M_ii q̈_i
                s = M[i, i] * qdd[i]
            else:
                for j in range(n):
                    s += M[i, j] * qdd[j]
        tq[1, i] = tau[i] + b * s
    residual_advance(M, C, g, model_qd, tq[1], t, state_i[EI_VALID] != 0, K, res_cfg_f, res_cfg_i, RS, res_f, res_i)
    last_step = res_i[RI_LAST_STEP]
    lag = cfg_i[ECI_LAG] != 0
    if last_step >= 0 and lag:
        filter_link_jacobians(chain, K, res_f[RF_LAST_DT], cfg_i[ECI_DISC], last_step, A_now, B_now, A_prev, B_prev,
                              A_f, B_f)
    r = RS[RS_R]
    detected = detector_advance(r, dt, qdd, chain, com, mass, M, Y, Y_base, DV, det_cfg_f, det_cfg_i, det_f, det_i)
    for i in range(n):
        out_r[i] = r[i]
        out_thr[i] = DV[DV_THR_ON, i]
    out_i[OI_DETECTED] = 1 if detected else 0
    out_f[OF_RATIO] = det_f[DF_RATIO]
    iso = int(det_f[DF_ISOLATED])
    out_i[OI_ISOLATED] = iso
    out_i[OI_MULTI] = 0
    # the contact point and F̂ (see ContactEstimator._contact)
    c = DV[DV_CONTACT] if cfg_i[ECI_BIAS] else r
    out_f[OF_AGE] = np.inf
    m = pt_meta[PM_COUNT]
    if m == 0:
        status = P_MISSING
    elif not pt_meta[PM_VALID]:
        status = P_INVALID
    else:
        out_f[OF_AGE] = (now_ns - pt_meta[PM_OLDEST]) * 1e-9
        status = P_STALE if now_ns - pt_meta[PM_OLDEST] > cfg_i[ECI_MAX_AGE] else P_OK
    out_i[OI_STATUS] = status
    for k in range(out_force.shape[0]):
        for i in range(3):
            out_force[k, i] = 0.0
    out_i[OI_VALID] = 0
    compensated = lag and last_step >= 0
    if status != P_OK:
        out_i[OI_N] = 0
        out_i[OI_RANK] = 0
        for i in range(sigma.shape[0]):
            sigma[i] = 0.0
        out_i[OI_LINK_OK] = 1
        out_i[OI_FIT_OK] = 1
        s = 0.0
        for i in range(n):
            s += c[i] * c[i]
        out_f[OF_FIT] = math.sqrt(s)
        state_i[EI_SMOOTH_LINK] = 0
        return
    out_i[OI_N] = m
    top = 0
    for k in range(m):
        out_link[k] = pt_link[k]
        if pt_link[k] > top:
            top = pt_link[k]
        for i in range(3):
            out_point_link[k, i] = pt_p[k, i]
        ck.point_kinematics(chain, model_qd, pt_link[k], out_point_link[k], out_point_world[k], jacs[0, k],
                         s3[S3_XD], s3[S3_JDQD])
        if compensated:
            filtered_point_jacobian(A_f, B_f, pt_link[k], out_point_link[k], jacs[1, k])
    out_i[OI_LINK_OK] = 1 if top >= iso else 0
    if m > 1:
        state_i[EI_SMOOTH_LINK] = 0
        out_i[OI_MULTI] = 1
        return
    J = jacs[1, 0] if compensated else jacs[0, 0]
    damped = cfg_i[ECI_DAMPED] != 0
    force = s3[S3_FORCE]
    norms = s3[S3_NORMS]
    restart = out_link[0] != state_i[EI_SMOOTH_LINK] or last_step == JF_START  # a new contact: no rank history
    rank = single_contact_force(J, c, cfg_f[EC_SIGMA_MIN], damped, cfg_f[EC_DAMPING], force, basis, sigma, fit, norms,
                                s3[S3_COEF], cfg_f[EC_SIGMA_REGAIN], 3 if restart else state_i[EI_RANK_PREV])
    state_i[EI_RANK_PREV] = rank
    out_i[OI_RANK] = rank
    state_i[EI_SMOOTH_LINK] = out_link[0]
    if cfg_i[ECI_SMOOTH]:
        sdt = res_f[RF_LAST_DT] if last_step == JF_ADVANCE else 0.0
        smooth_force(s3[S3_COEF], basis, sigma, 3 if damped else rank, sdt, cfg_f[EC_TAU_R], cfg_f[EC_SMOOTH_SIGMA],
                     cfg_f[EC_SMOOTH_MAX], cfg_f[EC_SMOOTH_NOISE], cfg_f[EC_SMOOTH_GATE], restart, s3[S3_STATE],
                     s3[S3_SMOOTHED], cfg_f[EC_HIDDEN_SIGMA])
        force = s3[S3_SMOOTHED]
    fit_norm = norms[0]
    out_f[OF_FIT] = fit_norm
    out_i[OI_FIT_OK] = 1 if fit_norm <= cfg_f[EC_FIT_ABS] + cfg_f[EC_FIT_REL] * norms[1] else 0
    if detected or not cfg_i[ECI_FORCE_ONLY]:
        for i in range(3):
            out_force[0, i] = force[i]
        out_i[OI_VALID] = 1


# --------------------------------------------------------------------------- the cycle over address tables
#: the arrays of estimator_prepare / estimator_cycle, in the order of their address tables
#: (anycontact.common.array_table; ContactEstimator builds them once)
_PREPARE_NAMES = (
    "cfg_f cfg_i vel_hist vel_qd vel_qdd vel_f vel_i model_q model_qd est_qd state_f state_i")
PREPARE_ARRAYS = tuple(_PREPARE_NAMES.split())
_CYCLE_NAMES = (
    "cfg_f cfg_i state_f state_i M_pin C_pin g_pin nle_pin model_q model_qd added_inertia z_offset axis M "
    "C g nle cq chain rot K res_cfg_f res_cfg_i RS res_f res_i A_now B_now A_prev B_prev A_f B_f qdd com "
    "mass Y Y_base DV det_cfg_f det_cfg_i det_f det_i out_r out_thr out_link out_point_link "
    "out_point_world out_force out_f out_i jacs s3 fit tq")
CYCLE_ARRAYS = tuple(_CYCLE_NAMES.split())


@nb.njit(**JIT)
def estimator_prepare_at(t: float, q: np.ndarray, qd_in: np.ndarray, tab: np.ndarray) -> None:
    """:func:`estimator_prepare` with its state arrays read from the address table ``tab``
    (:data:`PREPARE_ARRAYS`): one typed argument instead of twelve (see :mod:`anycontact.common.array_table`)."""
    estimator_prepare(t, q, qd_in, at.f64_1d(tab, 0), at.i64_1d(tab, 1), at.f64_2d(tab, 2), at.f64_1d(tab, 3),
                      at.f64_1d(tab, 4), at.f64_1d(tab, 5), at.i64_1d(tab, 6), at.f64_1d(tab, 7), at.f64_1d(tab, 8),
                      at.f64_1d(tab, 9), at.f64_1d(tab, 10), at.i64_1d(tab, 11))


@nb.njit(**JIT)
def estimator_cycle_at(t: float, now_ns: int, tau: np.ndarray, tab: np.ndarray, pt_link: np.ndarray,
                       pt_p: np.ndarray, pt_meta: np.ndarray, basis: np.ndarray, sigma: np.ndarray) -> None:
    """:func:`estimator_cycle` with every array that is never replaced read from the address table
    ``tab`` (:data:`CYCLE_ARRAYS`); the contact report (replaced by perception) and the basis and
    sigma (resized for several contacts) stay arguments."""
    estimator_cycle(t, now_ns, tau, at.f64_1d(tab, 0), at.i64_1d(tab, 1), at.f64_1d(tab, 2), at.i64_1d(tab, 3),
                    at.f64_2d_f(tab, 4), at.f64_2d_f(tab, 5), at.f64_1d(tab, 6), at.f64_1d(tab, 7), at.f64_1d(tab, 8),
                    at.f64_1d(tab, 9), at.f64_1d(tab, 10), at.f64_1d(tab, 11), at.f64_2d(tab, 12), at.f64_2d(tab, 13),
                    at.f64_2d(tab, 14), at.f64_1d(tab, 15), at.f64_1d(tab, 16), at.f64_1d(tab, 17), at.f64_3d(tab, 18),
                    at.f64_2d(tab, 19), at.f64_1d(tab, 20), at.f64_1d(tab, 21), at.i64_1d(tab, 22), at.f64_2d(tab, 23),
                    at.f64_1d(tab, 24), at.i64_1d(tab, 25), at.f64_3d(tab, 26), at.f64_4d(tab, 27), at.f64_3d(tab, 28),
                    at.f64_4d(tab, 29), at.f64_3d(tab, 30), at.f64_4d(tab, 31), at.f64_1d(tab, 32), at.f64_2d(tab, 33),
                    at.f64_1d(tab, 34), at.f64_2d(tab, 35), at.f64_2d(tab, 36), at.f64_2d(tab, 37), at.f64_1d(tab, 38),
                    at.i64_1d(tab, 39), at.f64_1d(tab, 40), at.i64_1d(tab, 41), pt_link, pt_p, pt_meta,
                    at.f64_1d(tab, 42), at.f64_1d(tab, 43), at.i64_1d(tab, 44), at.f64_2d(tab, 45), at.f64_2d(tab, 46),
                    at.f64_2d(tab, 47), basis, sigma, at.f64_1d(tab, 48), at.i64_1d(tab, 49), at.f64_4d(tab, 50),
                    at.f64_2d(tab, 51), at.f64_1d(tab, 52), at.f64_2d(tab, 53))
