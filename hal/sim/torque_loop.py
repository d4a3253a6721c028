"""The KRC's joint torque loop and joint-level control laws, run at every physics step.

Control law (joint level, produces the link-side torque setpoint u [Nm]) — KUKA's FRI
joint-impedance law (README, "FRI 1.x facts"), one law for both strategies:
    u = k (q_set − q) − d_phys ⊙ (q̇ − q̇_set) + τ_FRI + g_nom(q)
* strategy 30 (joint impedance): k, d_j, τ_FRI from the command, q̇_set = 0 (KUKA's damping acts
  against the joint velocity). k = 0 (and d_j = 0) is the paper's torque mode: the arm floats
  under its own gravity compensation plus τ_FRI;
* strategy 10 (joint position), monitor mode and controlled stops: the same law with the KRC's
  stiff gains (``EmulatorConfig.position_stiffness``/``position_damping``), τ_FRI = 0 and
  q̇_set = (q_to − q_from)/T (velocity feed-forward of the interpolated setpoint).
Normalized damping d_j → physical damping (our documented mapping; KUKA's is not published):
    d_phys,i = 2 d_j,i √(k_i · M_ii(q))      [Nm s/rad]
i.e. d_j is the damping ratio of each joint seen as an isolated mass-spring with the link inertia
M_ii of the KRC's nominal model (refreshed every FRI period, zero-order hold within it).
q_set is interpolated linearly over the period from the previous to the new commanded position
(the KRC interpolates when the period is > 1 ms). g_nom(q) is the KRC's NOMINAL model (Pinocchio),
evaluated at every physics step.

Torque loop (Albu-Schäffer, Ott, Hirzinger, IJRR 2007), every physics step (4 kHz at 0.25 ms):
    τ_ctrl = u + K_T (u − τ_J,msr) − K_S τ̇_J,    K_T = B/B_θ − 1 = ``inertia_shaping`` − 1
with τ_J,msr = τ_J + sensor bias (the loop regulates what its sensor reads; the sensor's white
noise is left out of the loop — at 4 kHz through the rotor inertia it has no visible effect) and
τ̇_J = K (θ̇ − q̇), the derivative of the elastic part.

Friction compensation (the DLR/KUKA LWR's friction observer, Le Tien, Albu-Schäffer, Hirzinger,
IROS 2008), ``friction_observer_hz`` = L/2π > 0: a momentum observer of the motor equation
B θ̈ = τ_m − τ_J − τ_f,
    r = L (B θ̇ − z),  ż = τ_m − τ_J,msr + r   → r → −τ_f,     τ_m = τ_ctrl − r.
Substituting τ_m shows ż = τ_ctrl − τ_J,msr: the observer is an integral action on the torque
error with gain L, on top of the proportional shaping. Without it, motor friction reaches the
link divided by the shaping factor (stiction band up to 11.9/8 ≈ 1.5 Nm on A1): too coarse for
the contact-force work. Figures measured with it: tests/test_sim_physics.py.

Strategy 20 (Cartesian impedance): u is the Cartesian law of :mod:`anycontact.hal.sim.cartesian`
(evaluated at every tick, nonlinear in q), followed by the same torque loop and observer.

Implementation: :class:`KrcTorqueControl` holds the period's targets in plain arrays
(:attr:`~KrcTorqueControl.joint_targets`, :attr:`~KrcTorqueControl.cart_targets`,
:attr:`~KrcTorqueControl.null_targets`, the observer state :attr:`~KrcTorqueControl.y`) that the
compiled integrator (:mod:`anycontact.hal.sim.period_kernel`) reads directly. Its own :meth:`tick`
is the reference integrator's: the joint law is linear in the MuJoCo state (qpos, qvel) except
g_nom(q), so per FRI period the gains are folded into two 14x14 matrices (rows 0..6: τ_m; rows
7..13: ż), rebuilt only when the gains change, and a per-tick table of the state-independent part
(the setpoint ramp); per tick that is two mat-vecs, one Pinocchio gravity call and six vector
operations, built on the first tick of a period only when the reference integrator runs. The tick
rate is the parameter file's ``torque_loop.rate_hz`` (4 kHz = every physics step) unless
``EmulatorConfig.torque_loop_hz`` says otherwise (≥ 1 kHz).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
import pinocchio as pin

from anycontact.hal.sim import rigid_body as rb
from anycontact.hal.sim.cartesian import CT_SIZE, cartesian_torque
from anycontact.hal.sim.period_kernel import JT_D, JT_FROM, JT_K, JT_QDSET, JT_TAU, JT_TO, LAW_CARTESIAN, LAW_JOINT
from anycontact.hal.sim.physics import ElasticArm


@nb.njit(cache=True)
def joint_targets(jt, q_from, q_to, stiffness, damping_norm, tau_add, has_tau, m_diag, period_s):
    """Fill the joint-law rows (JT_*): d_phys = 2 d √(k M_ii), q̇_set = (q_to − q_from)/T (T > 0)."""
    for i in range(jt.shape[1]):
        jt[JT_FROM, i] = q_from[i]
        jt[JT_TO, i] = q_to[i]
        k = stiffness[i]
        jt[JT_K, i] = k
        jt[JT_D, i] = math.sqrt(k * m_diag[i]) * damping_norm[i] * 2.0
        jt[JT_QDSET, i] = (q_to[i] - q_from[i]) * (1.0 / period_s) if period_s > 0.0 else 0.0
        jt[JT_TAU, i] = tau_add[i] if has_tau else 0.0


class KrcTorqueControl:
    """Joint / Cartesian controller + torque loop + friction observer of the KRC, writing ``arm``'s rotor torques."""

    def __init__(self, arm: ElasticArm) -> None:
        self.arm = arm
        n = arm.params.n
        self.n = n
        self.a = 1.0 + arm.K_T
        self.L = arm.observer_gain
        self.tick_dt = arm.dt  # [s] time between ticks (the physics step unless decimated)
        # static parts: tau_J = K theta - K q + D thetad - D qd
        K, D, KT, KS = arm.K, arm.D, arm.K_T, arm.K_S
        self._Kmat = np.zeros((n, 2 * n))
        self._Dmat = np.zeros((n, 2 * n))
        idx = np.arange(n)
        self._idx = idx
        self._Kmat[idx, idx], self._Kmat[idx, n + idx] = -K, K
        self._Dmat[idx, idx], self._Dmat[idx, n + idx] = -D, D
        self._loop_dtheta = KT * D + KS * K  # coefficient on (θ̇ − q̇) of K_T τ_J + K_S τ̇_J
        self._P = np.zeros((2 * n, 2 * n))
        self._V = np.zeros((2 * n, 2 * n))
        # period targets: which law, joint-law rows (JT_*), Cartesian target (cartesian.CT_*) and
        # null-space rows (q_n, k_n, d_n)
        self.law = LAW_JOINT
        self.joint_targets = np.zeros((6, n))
        self.q_from, self.q_to = self.joint_targets[JT_FROM], self.joint_targets[JT_TO]
        self.k, self.d_phys = self.joint_targets[JT_K], self.joint_targets[JT_D]
        self.tau_add, self.qd_set = self.joint_targets[JT_TAU], self.joint_targets[JT_QDSET]
        self.cart_targets = np.zeros(CT_SIZE)
        self.null_targets = np.zeros((3, n))
        self._n_ticks = 1
        self._tables_valid = False
        self._delta = np.zeros(n)
        self._c0 = np.zeros(n)
        self._slope = np.zeros(n)
        # per-step buffers and the observer state y = L z (rotor momentum integral, scaled)
        self._w = np.zeros(n)
        self._t = np.zeros(2 * n)
        self._t2 = np.zeros(2 * n)
        self._tmp = np.zeros(n)
        self._u = np.zeros(n)
        self.y = np.zeros(n)
        self._out = arm.data.qfrc_applied[n : 2 * n]
        self._k_built = np.zeros(n)
        self._d_built = np.zeros(n)
        self._gains_valid = False
        self._W = np.zeros((0, n))
        self._alphas = np.zeros(0)
        self._pin = (arm.pin_model, arm.pin_data)
        self._bias_on = bool(np.any(arm.sensor_bias))
        self._chain = rb.chain_constants(arm.params, arm.params_physics)
        self._kin = (np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))
        self._scratch = np.zeros((n + 6, n + 6))
        self.reset_observer()

    def set_sensor_bias(self, bias: np.ndarray) -> None:
        """The joint torque sensors' bias [Nm] that the loop sees (it regulates the measured value)."""
        self.arm.sensor_bias[:] = bias
        self._bias_on = bool(np.any(self.arm.sensor_bias))
        self._gains_valid = False
        self._tables_valid = False

    def reset_observer(self) -> None:
        """Start the friction observer with r = 0 at the current rotor momentum (z = B θ̇)."""
        np.multiply(self.arm.B, self.arm.thetad, out=self.y)
        self.y *= self.L

    def set_targets(
        self,
        q_from: np.ndarray,
        q_to: np.ndarray,
        stiffness: np.ndarray,
        damping_norm: np.ndarray,
        tau_add: np.ndarray | None,
        m_diag: np.ndarray,
        period_s: float = 0.0,
        n_ticks: int = 1,
    ) -> None:
        """Joint-law targets for one FRI period of ``n_ticks`` torque-loop ticks; ``m_diag`` = diag
        of the nominal M(q) [kg m²].

        ``period_s`` > 0 makes the damping act on the velocity error (q̇_set − q̇) with
        q̇_set = (q_to − q_from)/period (position mode); 0 damps q̇ itself (impedance mode).
        """
        has_tau = tau_add is not None
        joint_targets(self.joint_targets, q_from, q_to, stiffness, damping_norm, tau_add if has_tau else self._tmp,
                      has_tau, m_diag, float(period_s))  # fmt: skip
        self.joint_targets_written(n_ticks)

    def joint_targets_written(self, n_ticks: int) -> None:
        """:attr:`joint_targets` were just filled for a period of ``n_ticks`` ticks (by :meth:`set_targets`
        or by a compiled caller, :func:`anycontact.hal.sim.setpoints.joint_command_targets`)."""
        self.law = LAW_JOINT
        self._n_ticks = n_ticks
        self._tables_valid = False

    def set_cartesian_targets(self, cart_target: np.ndarray, null_target: np.ndarray, n_ticks: int = 1) -> None:
        """Cartesian-law targets for one period of ``n_ticks`` ticks: ``cart_target`` packed as
        :mod:`anycontact.hal.sim.cartesian` (CT_*), ``null_target`` (3, n) = null-space position
        [rad], stiffness [Nm/rad], damping [Nm s/rad]."""
        self.law = LAW_CARTESIAN
        self._n_ticks = n_ticks
        self.cart_targets[:] = cart_target
        self.null_targets[:] = null_target
        self._tables_valid = False

    def _build_tables(self) -> None:
        """The reference tick's tables of the joint law for the period (module docstring)."""
        arm, a, idx, tmp, n = self.arm, self.a, self._idx, self._tmp, self.n
        n_ticks = self._n_ticks
        # tau_ctrl = c0 + alpha*slope + a*g - P[:7] qpos - V[:7] qvel,
        # c0 = a (k q_from + d qd_set + tau_add) - K_T b
        c0 = self._c0
        np.multiply(self.k, self.q_from, out=c0)
        np.multiply(self.d_phys, self.qd_set, out=tmp)
        c0 += tmp
        c0 += self.tau_add
        c0 *= a
        if self._bias_on:
            c0 -= arm.K_T * arm.sensor_bias
        np.subtract(self.q_to, self.q_from, out=self._delta)
        np.multiply(self.k, self._delta, out=self._slope)
        self._slope *= a
        # the state-independent part of tau_ctrl for every tick of the period (setpoint ramp)
        if self._W.shape[0] != n_ticks:
            self._W = np.zeros((n_ticks, n))
            self._alphas = (np.arange(n_ticks, dtype=float) + 1.0) / n_ticks
        np.multiply(self._alphas[:, None], self._slope[None, :], out=self._W)
        self._W += c0
        self._tables_valid = True
        if self._gains_valid and (self.k == self._k_built).all() and (self.d_phys == self._d_built).all():
            return  # same gains as last period (e.g. torque mode): the matrices stand
        P, V = self._P, self._V
        P[idx, idx] = a * self.k - arm.K_T * arm.K
        P[idx, n + idx] = arm.K_T * arm.K
        V[idx, idx] = a * self.d_phys - self._loop_dtheta
        V[idx, n + idx] = self._loop_dtheta + self.L * arm.B  # + L B θ̇ of the observer
        # observer rows: z' = tau_ctrl - tau_J - b = c - (P + Kmat) qpos - (V + Dmat) qvel - b
        P[n:, :] = P[:n, :] + self._Kmat
        V[n:, :] = V[:n, :] + self._Dmat
        V[n + idx, n + idx] -= self.L * arm.B
        self._k_built[:] = self.k
        self._d_built[:] = self.d_phys
        self._gains_valid = True

    def tick(self, s: int) -> None:
        """Tick ``s`` (0-based) of the period set by :meth:`set_targets` / :meth:`set_cartesian_targets`:
        writes the rotor torques τ_m (reference integrator)."""
        arm = self.arm
        out = self._out
        if arm.braked:
            out[:] = 0.0
            return
        if self.law == LAW_CARTESIAN:
            self._tick_cartesian((s + 1.0) / self._n_ticks)
            return
        if not self._tables_valid:
            self._build_tables()
        n = self.n
        w, t, t2, tmp = self._w, self._t, self._t2, self._tmp
        g = pin.computeGeneralizedGravity(self._pin[0], self._pin[1], arm.q)  # the KRC's nominal model
        np.multiply(g, self.a, out=tmp)
        np.add(self._W[s], tmp, out=w)
        np.dot(self._P, arm.data.qpos, out=t)
        np.dot(self._V, arm.data.qvel, out=t2)
        t += t2
        np.subtract(w, t[:n], out=out)
        if self.L > 0.0:
            out += self.y  # − r = L z − L B θ̇ (the L B θ̇ part is in V)
            np.subtract(w, t[n:], out=tmp)
            if self._bias_on:
                tmp -= arm.sensor_bias
            tmp *= self.L * self.tick_dt
            self.y += tmp

    def _tick_cartesian(self, alpha: float) -> None:
        """The Cartesian law, then τ_m = a u − K_T τ_J,msr − K_S τ̇_J − L B θ̇ + y (module docstring)."""
        arm, u = self.arm, self._u
        R, o, w, c = self._kin
        cartesian_torque(self._chain, arm.params.gravity, arm.params.flange_z_offset, arm.q, arm.qd,
                         self.cart_targets, self.null_targets, alpha, R, o, w, c, u, self._scratch)  # fmt: skip
        dth = arm.thetad - arm.qd
        tau_msr = arm.K * (arm.theta - arm.q) + arm.D * dth + arm.sensor_bias
        tau_ctrl = self.a * u - arm.K_T * tau_msr - arm.K_S * arm.K * dth
        self._out[:] = tau_ctrl - self.L * arm.B * arm.thetad + self.y
        if self.L > 0.0:
            self.y += self.L * self.tick_dt * (tau_ctrl - tau_msr)

    def setpoint(self, alpha: float = 1.0) -> np.ndarray:
        """u [Nm] for the current state (diagnostics and tests; allocates)."""
        arm = self.arm
        if self.law == LAW_CARTESIAN:
            u = np.zeros(self.n)
            R, o, w, c = self._kin
            cartesian_torque(self._chain, arm.params.gravity, arm.params.flange_z_offset, arm.q, arm.qd,
                             self.cart_targets, self.null_targets, alpha, R, o, w, c, u, self._scratch)  # fmt: skip
            return u
        q_set = self.q_from + alpha * (self.q_to - self.q_from)
        return (
            self.k * (q_set - arm.q) - self.d_phys * (arm.qd - self.qd_set) + self.tau_add + arm.update_gravity().copy()
        )
