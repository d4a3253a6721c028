"""One FRI period of the emulated arm in compiled code: physics, KRC torque loop, human forces.

:func:`run_period` does in one call what the reference integrator does with a Python loop around
``mujoco.mj_step`` (:class:`anycontact.hal.sim.integrators.ReferenceIntegrator`): for each of the
period's torque-loop ticks the KRC's joint law or Cartesian law (:mod:`anycontact.hal.sim.cartesian`)
and torque loop with its friction observer (:mod:`anycontact.hal.sim.torque_loop`) write the rotor
torques τ_m, the virtual human's contact forces are re-evaluated at its rate, and the elastic-joint
arm is integrated over the tick's physics steps.

Physics (:func:`physics_step`): the same discrete equations as MuJoCo's ``implicitfast`` step of
the model of :mod:`anycontact.hal.sim.mjcf` (checked against ``mj_step`` to round-off in
tests/test_sim_fast_path.py), written out for this one model:

* links: M(q) q̈ = τ_J − (C q̇ + g) + Σ J_cᵀ F_human, τ_J = K(θ − q) + D(θ̇ − q̇) (the spring tendons);
  rotors (each its own body hung from the world, inertia B + the body's 1e-6 kg m²):
  B θ̈ = τ_m − τ_J − b θ̇ + f, with f the motor's Coulomb friction;
* friction: MuJoCo's soft ``frictionloss`` constraint. Each rotor's row is decoupled (its own body),
  so the solver's answer has a closed form: f = clip(−(a₀ − a_ref)/(1/B + R), ±τ_c), a₀ the rotor's
  unconstrained acceleration, a_ref = −β θ̇, R and β the constraint's regularisation and reference
  from MuJoCo's own model (read once from ``efc_R`` / ``efc_aref``);
* implicit damping: (M − Δt ∂f/∂v) a = f_smooth + f_constraint, where MuJoCo's ∂f/∂v keeps only the
  entries of the mass matrix's sparsity: the tendon damping D on the link and on the rotor diagonal
  and the rotors' viscous friction b, not the tendon's link-rotor coupling (MuJoCo 4.0, measured);
  link and rotor blocks therefore solve separately. Then v += Δt a, x += Δt v (semi-implicit Euler).

The contact force of the virtual human is applied as MuJoCo's ``xfrc_applied`` is: at the link's
centre of mass, with the moment about it computed from the link pose of the previous physics step
(what the reference's ``mj_data`` holds when the human code runs), and its spring profile uses the
velocity of that step; both integrators therefore see exactly the same forces.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.hal.sim import rigid_body as rb
from anycontact.hal.sim import scratch as sb
from anycontact.hal.sim.cartesian import cartesian_torque

# rotor/spring table columns (n, ROT_COLS)
RT_K, RT_D, RT_VISC, RT_MR, RT_RFRIC, RT_BOBS, RT_BIAS, RT_KPHYS, RT_DPHYS = 0, 1, 2, 3, 4, 5, 6, 7, 8
ROT_COLS = 9
# scalar constants
SC_A, SC_KT, SC_KS, SC_L, SC_GRAV, SC_DT, SC_TICK, SC_AREF, SC_FLANGE = range(9)
SC_SIZE = 9
# joint targets rows (6, n)
JT_FROM, JT_TO, JT_K, JT_D, JT_TAU, JT_QDSET = range(6)
# flags
FL_TICKS, FL_DEC, FL_HUMAN_DEC, FL_LAW, FL_BRAKED, FL_CLAMPED, FL_CONTACT, FL_BODY0 = range(8)
FL_SIZE = 8
LAW_JOINT, LAW_CARTESIAN = 0, 1
# human contact columns (nc, HC_COLS)
HC_LINK, HC_PROFILE, HC_POINT, HC_DIR, HC_FORCE, HC_T0, HC_RAMP, HC_HOLD, HC_RELEASE = 0, 1, 2, 5, 8, 9, 10, 11, 12
HC_STIFF, HC_DAMP, HC_DEPTH, HC_ALONG = 13, 14, 15, 16
HC_COLS = 17
PROFILE_FORCE, PROFILE_SPRING = 0, 1


def workspace_size(n: int) -> int:
    """Floats of :class:`Workspace`'s buffer for ``n`` joints (:func:`workspace_views`)."""
    return 2 * 9 * n + 6 * 3 * n + n * n + (n + 1) * 16 + 9 * n + 8 * 2 * n + (n + 6) * (n + 6)


@nb.njit(cache=True)
def workspace_views(buf, n):
    """:func:`run_period`'s scratch arrays as views on one buffer of :func:`workspace_size` floats (one
    argument instead of thirteen: :mod:`anycontact.hal.sim.scratch`): R (n, 3, 3), o, w, c (n, 3),
    then Rs, os, ws, cs the same (the previous step's kinematics, human forces), M (n, n), work
    (n + 1, 16), Iw (n, 3, 3), vec (8, 2n), big (n + 6, n + 6)."""
    R, k = sb.take3(buf, 0, n, 3, 3)
    o, k = sb.take2(buf, k, n, 3)
    w, k = sb.take2(buf, k, n, 3)
    c, k = sb.take2(buf, k, n, 3)
    Rs, k = sb.take3(buf, k, n, 3, 3)
    os, k = sb.take2(buf, k, n, 3)
    ws, k = sb.take2(buf, k, n, 3)
    cs, k = sb.take2(buf, k, n, 3)
    M, k = sb.take2(buf, k, n, n)
    work, k = sb.take2(buf, k, n + 1, 16)
    Iw, k = sb.take3(buf, k, n, 3, 3)
    vec, k = sb.take2(buf, k, 8, 2 * n)
    big, k = sb.take2(buf, k, n + 6, n + 6)
    return R, o, w, c, Rs, os, ws, cs, M, work, Iw, vec, big


class Workspace:
    """Preallocated scratch arrays of :func:`run_period` for an arm of ``n`` joints: views on one
    buffer ``buf`` (:func:`workspace_views`), which is what run_period takes."""

    def __init__(self, n: int) -> None:
        self.buf = np.zeros(workspace_size(n))
        (self.R, self.o, self.w, self.c, self.Rs, self.os, self.ws, self.cs, self.M, self.work, self.Iw, self.vec,
         self.big) = workspace_views(self.buf, n)  # fmt: skip
        if not np.shares_memory(self.R, self.buf):
            raise RuntimeError("Workspace: the views do not share the buffer")


@nb.njit(cache=True)
def envelope(tau, ramp, hold, release):
    """:func:`anycontact.hal.sim.human.contact_envelope`, compiled."""
    if tau < 0.0 or tau > ramp + hold + release:
        return 0.0
    if tau < ramp:
        return 0.5 * (1.0 - math.cos(math.pi * tau / ramp))
    tau -= ramp
    if tau <= hold:
        return 1.0
    tau -= hold
    if release > 0.0:
        return 0.5 * (1.0 + math.cos(math.pi * min(tau / release, 1.0)))
    return 0.0


@nb.njit(cache=True)
def apply_human(t, chain, flags, qpos_prev, qvel_prev, hc, hout, xfrc, Rs, os, ws, cs, kinematics_known):
    """The human's forces at time t into ``xfrc`` (body rows, [F; moment about the CoM]) (human.apply).

    Rs, os, ws, cs: the physics' kinematics at ``qpos_prev``, computed here unless ``kinematics_known``."""
    n = chain.shape[0]
    xfrc[:, :] = 0.0
    nc = hc.shape[0]
    if nc == 0:
        return
    if not kinematics_known:
        rb.forward_kinematics(chain, qpos_prev[:n], Rs, os, ws, cs)
    body0 = flags[FL_BODY0]
    for k in range(nc):
        li = int(hc[k, HC_LINK]) - 1
        dx, dy, dz = hc[k, HC_DIR], hc[k, HC_DIR + 1], hc[k, HC_DIR + 2]
        pl0, pl1, pl2 = hc[k, HC_POINT], hc[k, HC_POINT + 1], hc[k, HC_POINT + 2]
        px = Rs[li, 0, 0] * pl0 + Rs[li, 0, 1] * pl1 + Rs[li, 0, 2] * pl2 + os[li, 0]
        py = Rs[li, 1, 0] * pl0 + Rs[li, 1, 1] * pl1 + Rs[li, 1, 2] * pl2 + os[li, 1]
        pz = Rs[li, 2, 0] * pl0 + Rs[li, 2, 1] * pl1 + Rs[li, 2, 2] * pl2 + os[li, 2]
        hout[k, 0], hout[k, 1], hout[k, 2] = px, py, pz
        e = envelope(t - hc[k, HC_T0], hc[k, HC_RAMP], hc[k, HC_HOLD], hc[k, HC_RELEASE])
        if hc[k, HC_PROFILE] == PROFILE_FORCE:
            mag = hc[k, HC_FORCE] * e
        else:
            # velocity of the link frame's origin and angular velocity, previous step
            w0 = w1 = w2 = 0.0
            v0 = v1 = v2 = 0.0
            for j in range(li + 1):
                qdj = qvel_prev[j]
                w0 += ws[j, 0] * qdj
                w1 += ws[j, 1] * qdj
                w2 += ws[j, 2] * qdj
                r0, r1, r2 = os[li, 0] - os[j, 0], os[li, 1] - os[j, 1], os[li, 2] - os[j, 2]
                v0 += (ws[j, 1] * r2 - ws[j, 2] * r1) * qdj
                v1 += (ws[j, 2] * r0 - ws[j, 0] * r2) * qdj
                v2 += (ws[j, 0] * r1 - ws[j, 1] * r0) * qdj
            r0, r1, r2 = px - os[li, 0], py - os[li, 1], pz - os[li, 2]
            x0 = w1 * r2 - w2 * r1
            x1 = w2 * r0 - w0 * r2
            x2 = w0 * r1 - w1 * r0
            v_d = (v0 + x0) * dx + (v1 + x1) * dy + (v2 + x2) * dz
            depth = hc[k, HC_ALONG] + hc[k, HC_DEPTH] * e - (px * dx + py * dy + pz * dz)
            mag = hc[k, HC_STIFF] * depth - hc[k, HC_DAMP] * v_d if depth > 0.0 else 0.0
            mag = max(mag, 0.0)
        fx, fy, fz = dx * mag, dy * mag, dz * mag
        hout[k, 3], hout[k, 4], hout[k, 5] = fx, fy, fz
        if mag != 0.0:
            b = body0 + li
            xfrc[b, 0] += fx
            xfrc[b, 1] += fy
            xfrc[b, 2] += fz
            r0, r1, r2 = px - cs[li, 0], py - cs[li, 1], pz - cs[li, 2]
            xfrc[b, 3] += r1 * fz - r2 * fy
            xfrc[b, 4] += r2 * fx - r0 * fz
            xfrc[b, 5] += r0 * fy - r1 * fx


@nb.njit(cache=True)
def torque_tick(s, chain, rot, sc, flags, qpos, qvel, jt, ct, nt, y, tau_m, R, o, w, c, u, big):
    """Tick s of the period: the KRC's law u, torque loop and friction observer -> τ_m (torque_loop.py).

    R, o, w, c hold the kinematics of the current state (the Cartesian law recomputes them)."""
    n = chain.shape[0]
    if flags[FL_BRAKED]:
        tau_m[:] = 0.0
        return
    q, qd = qpos[:n], qvel[:n]
    if flags[FL_LAW] == LAW_CARTESIAN:
        alpha = (s + 1.0) / flags[FL_TICKS]
        cartesian_torque(chain, sc[SC_GRAV], sc[SC_FLANGE], q, qd, ct, nt, alpha, R, o, w, c, u, big)
    else:
        rb.gravity_torques(chain, rb.C_MASS_NOM, sc[SC_GRAV], o, w, c, u)  # g_nom(q)
        alpha = (s + 1.0) / flags[FL_TICKS]
        for i in range(n):
            q_set = jt[JT_FROM, i] + alpha * (jt[JT_TO, i] - jt[JT_FROM, i])
            u[i] += jt[JT_K, i] * (q_set - q[i]) - jt[JT_D, i] * (qd[i] - jt[JT_QDSET, i]) + jt[JT_TAU, i]
    a, KT, KS, L, dt = sc[SC_A], sc[SC_KT], sc[SC_KS], sc[SC_L], sc[SC_TICK]
    for i in range(n):
        K, D = rot[i, RT_K], rot[i, RT_D]
        dth = qvel[n + i] - qd[i]
        tau_msr = K * (qpos[n + i] - q[i]) + D * dth + rot[i, RT_BIAS]
        tau_ctrl = a * u[i] - KT * tau_msr - KS * K * dth
        tau_m[i] = tau_ctrl - L * rot[i, RT_BOBS] * qvel[n + i] + y[i]
        if L > 0.0:
            y[i] += L * dt * (tau_ctrl - tau_msr)


@nb.njit(cache=True)
def physics_step(chain, rot, sc, flags, frictionloss, qpos, qvel, qpos_prev, qvel_prev, tau_m, xfrc, clamp_q, ws, v):
    """One ``implicitfast`` physics step of the elastic arm (module docstring); ``ws`` = (R, o, w, c, M,
    work, Iw) with the kinematics R, o, w, c of the current state already computed."""
    n = chain.shape[0]
    R, o, w, c, M, work, Iw = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5], ws[6]
    dt = sc[SC_DT]
    qpos_prev[:] = qpos
    qvel_prev[:] = qvel
    q, qd = qpos[:n], qvel[:n]
    rb.world_inertias(chain, R, Iw)
    rb.mass_matrix(chain, rb.C_MASS_PHYS, o, w, c, Iw, M, work)
    bias = v[0, :n]
    rb.bias_forces(chain, rb.C_MASS_PHYS, sc[SC_GRAV], o, w, c, Iw, qd, bias, work)
    rhs = v[1]
    # human forces (xfrc rows of the link bodies) at the current centres of mass
    body0 = flags[FL_BODY0]
    for j in range(n):
        rhs[j] = -bias[j]
    for i in range(n):
        b = body0 + i
        fx, fy, fz = xfrc[b, 0], xfrc[b, 1], xfrc[b, 2]
        tx, ty, tz = xfrc[b, 3], xfrc[b, 4], xfrc[b, 5]
        if fx == 0.0 and fy == 0.0 and fz == 0.0 and tx == 0.0 and ty == 0.0 and tz == 0.0:
            continue
        for j in range(i + 1):
            r0, r1, r2 = c[i, 0] - o[j, 0], c[i, 1] - o[j, 1], c[i, 2] - o[j, 2]
            m0 = tx + (r1 * fz - r2 * fy)
            m1 = ty + (r2 * fx - r0 * fz)
            m2 = tz + (r0 * fy - r1 * fx)
            rhs[j] += w[j, 0] * m0 + w[j, 1] * m1 + w[j, 2] * m2
    # springs, rotor friction, implicit damping
    mrp = v[2, :n]
    for i in range(n):
        K, D, bv, Mr = rot[i, RT_KPHYS], rot[i, RT_DPHYS], rot[i, RT_VISC], rot[i, RT_MR]
        th, thd = qpos[n + i], qvel[n + i]
        f_t = -K * (th - q[i]) - D * (thd - qd[i])  # tendon force (θ − q), MuJoCo's sign
        rhs[i] += -f_t
        f_rot = f_t - bv * thd + tau_m[i]
        fl = frictionloss[i]
        if fl > 0.0:
            a0 = f_rot / Mr
            f = -(a0 + sc[SC_AREF] * thd) / (1.0 / Mr + rot[i, RT_RFRIC])
            f = min(max(f, -fl), fl)
            f_rot += f
        rhs[n + i] = f_rot
        mrp[i] = Mr + dt * (D + bv)
    # implicit damping on the diagonal only: MuJoCo's qDeriv keeps the sparsity of the mass matrix,
    # so the tendon damping's link-rotor coupling terms are dropped (measured against mj_step)
    for i in range(n):
        M[i, i] += dt * rot[i, RT_DPHYS]
    qdd = v[4, :n]
    rb.cholesky_solve(M, rhs[:n], qdd)
    for i in range(n):
        qvel[i] += dt * qdd[i]
        qvel[n + i] += dt * rhs[n + i] / mrp[i]
    for j in range(2 * n):
        qpos[j] += dt * qvel[j]
    if flags[FL_CLAMPED]:
        for i in range(n):
            qpos[i] = clamp_q[i]
            qvel[i] = 0.0


@nb.njit(cache=True)
def run_period(
    t0, n_ticks, law, braked, clamped, contact, chain, chain_nom, rot, sc, flags, frictionloss, qpos, qvel, qpos_prev,
    qvel_prev, tau_m, y, xfrc, jt, ct, nt, hc, hout, clamp_q, ws_buf, tau_J, sensor_bias, xmat, xpos,
):  # fmt: skip
    """All ``n_ticks`` ticks of one FRI period from KRC time ``t0`` [s] (module docstring) with the
    period's law (LAW_*), brake, clamp and human-contact switches (stored into ``flags``) and the
    torque sensors' bias ``sensor_bias`` [Nm] (into ``rot``). State arrays are updated in place;
    ``tau_J`` gets the true joint torques K(θ − q) + D(θ̇ − q̇) [Nm] at the period's end
    (:meth:`anycontact.hal.sim.physics.ElasticArm.update_tau_J`, the same arithmetic). ``xmat`` and
    ``xpos`` (``mj_data``'s, (nbody, 9) row-major and (nbody, 3)) get the link bodies' rotations and
    origins at the last physics step's start (``qpos_prev``): what ``mj_step`` leaves in ``mj_data``
    (the kernel's forward kinematics on MuJoCo's compiled geometry, equal to ``mj_kinematics`` to
    ~1e-15), so that no ``mj_kinematics`` call is needed per period; a period of no ticks writes none.

    ``chain`` is the physics (MuJoCo's compiled model), ``chain_nom`` the KRC's nominal model (the
    parameter file): the Cartesian law uses all of it, the joint law its masses for g_nom, on the
    physics' kinematics (MuJoCo stores the geometry to 10 digits: g_nom differs by ~1e-10 Nm).
    ``ws_buf``: the scratch buffer of :class:`Workspace`."""
    R, o, w, c, Rs, os, ws_, cs, M, work, Iw, v, big = workspace_views(ws_buf, chain.shape[0])
    flags[FL_TICKS] = n_ticks
    flags[FL_LAW] = law
    flags[FL_BRAKED] = braked
    flags[FL_CLAMPED] = clamped
    flags[FL_CONTACT] = contact
    for i in range(rot.shape[0]):
        rot[i, RT_BIAS] = sensor_bias[i]
    dec, hd = flags[FL_DEC], flags[FL_HUMAN_DEC]
    human = contact != 0
    cartesian = flags[FL_LAW] == LAW_CARTESIAN
    u = v[5, : chain.shape[0]]
    wsp = (R, o, w, c, M, work, Iw)
    n = chain.shape[0]
    for s in range(n_ticks):
        # the human first (it reads only the previous step's state, the law only the current one): from
        # the second tick on, R, o, w, c still hold the kinematics of the last physics step's start
        if human and s % hd == 0:
            if s > 0:
                apply_human(t0 + s * sc[SC_TICK], chain, flags, qpos_prev, qvel_prev, hc, hout, xfrc, R, o, w, c, True)
            else:
                apply_human(t0, chain, flags, qpos_prev, qvel_prev, hc, hout, xfrc, Rs, os, ws_, cs, False)
        # the joint law's g_nom: nominal masses on the physics' kinematics (MuJoCo's compiled geometry,
        # the parameter file's to ~1e-10 m), one forward kinematics for the law and the first step;
        # the Cartesian law computes the nominal model's kinematics itself
        if not cartesian:
            rb.forward_kinematics(chain, qpos[:n], R, o, w, c)
        torque_tick(s, chain_nom, rot, sc, flags, qpos, qvel, jt, ct, nt, y, tau_m, R, o, w, c, u, big)
        for d in range(dec):
            if cartesian or d > 0:
                rb.forward_kinematics(chain, qpos[:n], R, o, w, c)
            physics_step(chain, rot, sc, flags, frictionloss, qpos, qvel, qpos_prev, qvel_prev, tau_m, xfrc,
                         clamp_q, wsp, v)  # fmt: skip
    for i in range(n):
        tau_J[i] = rot[i, RT_K] * (qpos[n + i] - qpos[i]) + rot[i, RT_D] * (qvel[n + i] - qvel[i])
    if n_ticks > 0:  # R, o: the physics' kinematics at the last step's start (computed before that step)
        b0 = flags[FL_BODY0]
        for i in range(n):
            for r in range(3):
                xpos[b0 + i, r] = o[i, r]
                for k in range(3):
                    xmat[b0 + i, 3 * r + k] = R[i, r, k]


#: the arrays of :func:`run_period` that their owners never rebind, in the order of the address table
#: :func:`run_period_at` reads (:mod:`anycontact.common.array_table`; CompiledIntegrator builds one per
#: contact count, since ``hc`` and ``hout`` are passed as their first ``nc`` rows)
_PERIOD_NAMES = ("chain chain_nom rot sc flags frictionloss qpos qvel qpos_prev qvel_prev tau_m y xfrc jt ct nt hc "
                 "hout clamp_q ws_buf tau_J sensor_bias xmat xpos")
PERIOD_ARRAYS = tuple(_PERIOD_NAMES.split())
#: how :func:`run_period_at` reads each of :data:`PERIOD_ARRAYS` (AddressTable layout codes: all float64
#: C-contiguous but the int64 ``flags``)
PERIOD_LAYOUT = "ffffi" + "f" * 19


@nb.njit(cache=True)
def run_period_at(tab, t0, n_ticks, law, braked, clamped, contact):
    """:func:`run_period` with its 24 arrays read from the address table ``tab`` (:data:`PERIOD_ARRAYS`):
    one array argument instead of 24, because after each real-time sleep numba's per-argument type
    dispatch costs ~1 µs per array (:mod:`anycontact.common.array_table`). Same arithmetic, same
    results."""
    run_period(t0, n_ticks, law, braked, clamped, contact, at.f64_2d(tab, 0), at.f64_2d(tab, 1), at.f64_2d(tab, 2),
               at.f64_1d(tab, 3), at.i64_1d(tab, 4), at.f64_1d(tab, 5), at.f64_1d(tab, 6), at.f64_1d(tab, 7),
               at.f64_1d(tab, 8), at.f64_1d(tab, 9), at.f64_1d(tab, 10), at.f64_1d(tab, 11), at.f64_2d(tab, 12),
               at.f64_2d(tab, 13), at.f64_1d(tab, 14), at.f64_2d(tab, 15), at.f64_2d(tab, 16), at.f64_2d(tab, 17),
               at.f64_1d(tab, 18), at.f64_1d(tab, 19), at.f64_1d(tab, 20), at.f64_1d(tab, 21), at.f64_2d(tab, 22),
               at.f64_2d(tab, 23))
