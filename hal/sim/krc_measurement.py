"""The measurement the emulated KRC fills every period (MSR_k+1), field by field.

* ``msr_jnt_pos``: link position q + white noise, quantised to ``encoder_resolution``;
* ``msr_jnt_trq``: joint torque sensors = true transmitted torque τ_J = K(θ−q) + D(θ̇−q̇)
  (what acts on the link, gravity included) + bias + white noise;
* ``gravity``, ``mass_matrix``, ``msr_cart_pos`` (flange, 3x4 row-major), ``jacobian`` (flange, 6x7,
  world-aligned, rows X Y Z RZ RY RX): the KRC's NOMINAL model at msrJntPos (the parameter file's
  masses, :func:`anycontact.hal.sim.rigid_body` compiled, equal to Pinocchio's
  :class:`~anycontact.common.lwr_model.LwrModel` to round-off) — differs from the physics when the
  mass mismatch is on;
* ``est_ext_jnt_trq``: the KRC's own estimate, the momentum residual of
  :class:`anycontact.common.estimation.residual.MomentumResidual` (De Luca's, as in the KRC; its
  DIAG form ``backward_euler`` with gain ``est_ext_gain``) on the nominal model with the noisy sensor
  torques (``torque_quadrature="interval"``: τ_k counts for the interval ending at sample k) and the
  true joint velocity, its Cᵀ q̇ computed in O(n) as ∂T/∂q
  (:func:`anycontact.hal.sim.rigid_body.coriolis_transpose_qd`, Pinocchio's Christoffel-consistent C
  to round-off); ``est_ext_tcp_ft`` = (J Jᵀ + λ I)⁻¹ J r (damped least squares, λ = 1e-6), order
  Fx Fy Fz Tz Ty Tx, base frame (the emulator's task frame);
* ``cmd_jnt_pos`` (the KRL position before FRI) and ``cmd_jnt_pos_fri_offset`` (commanded FRI
  position − cmd_jnt_pos, strategies 10 and 30 with JNTPOS); ``cmd_cart_pos`` = the flange frame
  at cmd_jnt_pos, ``cmd_cart_pos_fri_offset`` = the relative frame to the commanded ``cartPos``
  in strategy 20 (R_off = R_fri R_cmdᵀ, p_off = p_fri − p_cmd; identity otherwise,
  :meth:`anycontact.hal.interface.Measurement.mirrored_cart_pos` undoes it);
* ``temperature``: first-order drive heating, T' = (T_amb + 40 K (τ_m/τ_max)² − T)/600 s (ASSUMED);
* interface fields (``timestamp``, ``state``, ``quality``, ``stats``, ``power``, ``control``,
  ``error``, ``warning``, ``krl.int``) are written by :meth:`anycontact.hal.sim.emulator.LwrEmulator._fill_measurement`.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.common.array_table import AddressTable
from anycontact.common.estimation import kernels as ek
from anycontact.common.estimation.residual import MomentumResidual, ResidualConfig
from anycontact.common.lwr_model import LwrModel
from anycontact.common.robot_params import RobotParams
from anycontact.hal.interface import IDENTITY_FRAME, MSR_FLOAT_FIELDS, Measurement, float_offsets
from anycontact.hal.sim import rigid_body as rb
from anycontact.hal.sim import scratch as sb
from anycontact.hal.sim.safety import within_limits

#: λ of the damped least-squares TCP wrench estimate [Nm²]
TCP_DLS_LAMBDA = 1e-6
#: periods of sensor noise drawn from the generator at once (one numpy call instead of one or two a period)
NOISE_BANK_PERIODS = 64


#: where each float array of a :class:`Measurement` starts in its wire-order float block
MSR_OFFSETS = float_offsets(MSR_FLOAT_FIELDS)
MSR_TEMP, MSR_POS, MSR_CART = MSR_OFFSETS["temperature"], MSR_OFFSETS["msr_jnt_pos"], MSR_OFFSETS["msr_cart_pos"]
MSR_CMD_CART, MSR_TRQ = MSR_OFFSETS["cmd_cart_pos"], MSR_OFFSETS["msr_jnt_trq"]
MSR_JAC, MSR_MASS, MSR_GRAV = MSR_OFFSETS["jacobian"], MSR_OFFSETS["mass_matrix"], MSR_OFFSETS["gravity"]
MSR_EXT, MSR_EXT_TCP = MSR_OFFSETS["est_ext_jnt_trq"], MSR_OFFSETS["est_ext_tcp_ft"]
MSR_CMD_POS, MSR_CMD_OFF = MSR_OFFSETS["cmd_jnt_pos"], MSR_OFFSETS["cmd_jnt_pos_fri_offset"]
MSR_CMD_CART_OFF = MSR_OFFSETS["cmd_cart_pos_fri_offset"]


@nb.njit(cache=True)
def nominal_terms(chain, gravity, flange_z, q, q_cmd, M, g, pose, J_fri, pose_cmd, ws_R, ws_o, ws_w, ws_c, Iw, work):
    """The KRC's nominal M(q), g(q), flange pose and FRI-ordered Jacobian at q; the flange pose at q_cmd."""
    n = q.shape[0]
    rb.forward_kinematics(chain, q_cmd, ws_R, ws_o, ws_w, ws_c)
    J6 = np.empty((6, n))
    rb.flange_jacobian(ws_R, ws_o, ws_w, flange_z, pose_cmd, J6)
    rb.forward_kinematics(chain, q, ws_R, ws_o, ws_w, ws_c)
    rb.world_inertias(chain, ws_R, Iw)
    rb.mass_matrix(chain, rb.C_MASS_NOM, ws_o, ws_w, ws_c, Iw, M, work)
    rb.gravity_torques(chain, rb.C_MASS_NOM, gravity, ws_o, ws_w, ws_c, g)
    rb.flange_jacobian(ws_R, ws_o, ws_w, flange_z, pose, J6)
    for j in range(n):
        J_fri[0, j], J_fri[1, j], J_fri[2, j] = J6[0, j], J6[1, j], J6[2, j]
        J_fri[3, j], J_fri[4, j], J_fri[5, j] = J6[5, j], J6[4, j], J6[3, j]  # RZ RY RX


@nb.njit(cache=True)
def dls_wrench(J, r, lam, out):
    """out (6,) = (J Jᵀ + λ I)⁻¹ J r."""
    m, n = J.shape
    A = np.empty((m, m))
    b = np.empty(m)
    for a in range(m):
        s = 0.0
        for j in range(n):
            s += J[a, j] * r[j]
        b[a] = s
        for c in range(m):
            s = 0.0
            for j in range(n):
                s += J[a, j] * J[c, j]
            A[a, c] = s + (lam if a == c else 0.0)
    rb.cholesky_solve(A, b, out)


@nb.njit(cache=True)
def sensor_values(q, tau_J, q_noise, enc_res, trq_bias, trq_noise, out_q, out_trq):
    """msrJntPos = round((q + noise) / res) res (res > 0), msrJntTrq = τ_J + bias + noise."""
    for i in range(q.shape[0]):
        v = q[i] + q_noise[i]
        if enc_res > 0.0:
            v = np.round(v / enc_res) * enc_res
        out_q[i] = v
        out_trq[i] = tau_J[i] + trq_bias[i] + trq_noise[i]


@nb.njit(cache=True)
def drive_temperature(T, tau_m, tau_max, ambient, dt):
    """T += dt/600 (T_amb + 40 (τ_m/τ_max)² − T) in place (first-order drive heating, ASSUMED)."""
    for i in range(T.shape[0]):
        r = tau_m[i] / tau_max[i]
        T[i] += (dt / 600.0) * (ambient + 40.0 * r * r - T[i])


@nb.njit(cache=True)
def measurement_kernel(chain, gravity, flange_z, q, qd, tau_J, bank, row, enc_noise, enc_res, trq_bias, noise,
                       trq_noise, q_cmd, tau_m, tau_max, ambient, dt, T, floats, q_msr, qd_out, M, g, pose, pose_cmd,
                       m_diag, R, o, w, c, Iw, work, t, ctqd, res_K, res_cfg_f, res_cfg_i, res_S, res_state_f,
                       res_state_i):  # fmt: skip
    """Every field of the measurement that the KRC computes, in one call, written into its wire-order
    float block ``floats`` (:data:`anycontact.hal.interface.MSR_FLOAT_FIELDS`, offsets :data:`MSR_OFFSETS`):
    :func:`sensor_values` with the standard normal draws of ``bank[row]`` (encoders' first when
    ``enc_noise`` > 0) scaled by ``enc_noise`` and ``trq_noise`` (``noise`` holds the torque
    sensors' noise; the encoders' is 0 without encoder noise), :func:`nominal_terms` at
    msrJntPos (kept in ``q_msr``; ``M``, ``g``, ``pose``, ``pose_cmd`` keep the model's values) and
    :func:`drive_temperature`; ``qd_out`` := q̇, ``m_diag`` := diag(M). Then the KRC's residual at
    sample time ``t`` [s] (:func:`~anycontact.common.estimation.kernels.residual_advance_ct` on the
    ``res_*`` arrays of :meth:`MomentumResidual.kernel_arrays`, with Cᵀ q̇ of the nominal model at
    (msrJntPos, q̇) from :func:`~anycontact.hal.sim.rigid_body.coriolis_transpose_qd` into ``ctqd``)
    into estExtJntTrq and its TCP wrench (:func:`dls_wrench`) into estExtTcpFT."""
    n = q.shape[0]
    q_noise = np.zeros(n)
    k = 0
    if enc_noise > 0.0:
        for i in range(n):
            q_noise[i] = bank[row, 0, i] * enc_noise
        k = 1
    for i in range(n):
        noise[i] = bank[row, k, i] * trq_noise
    tau_msr = floats[MSR_TRQ : MSR_TRQ + n]
    sensor_values(q, tau_J, q_noise, enc_res, trq_bias, noise, q_msr, tau_msr)
    floats[MSR_POS : MSR_POS + n] = q_msr
    qd_out[:] = qd
    J_fri = floats[MSR_JAC : MSR_JAC + 6 * n].reshape((6, n))
    nominal_terms(chain, gravity, flange_z, q_msr, q_cmd, M, g, pose, J_fri, pose_cmd, R, o, w, c, Iw, work)
    for i in range(n):
        floats[MSR_GRAV + i] = g[i]
        m_diag[i] = M[i, i]
        for j in range(n):
            floats[MSR_MASS + n * i + j] = M[i, j]
    for a in range(3):
        for b in range(4):
            floats[MSR_CART + 4 * a + b] = pose[a, b]
            floats[MSR_CMD_CART + 4 * a + b] = pose_cmd[a, b]
    drive_temperature(T, tau_m, tau_max, ambient, dt)
    floats[MSR_TEMP : MSR_TEMP + n] = T
    # the KRC's external torque estimate: R, o, w, c, Iw hold the kinematics at msrJntPos
    rb.coriolis_transpose_qd(chain, rb.C_MASS_NOM, o, w, c, Iw, qd_out, ctqd, work)
    ek.residual_advance_ct(M, ctqd, g, qd_out, tau_msr, t, True, res_K, res_cfg_f, res_cfg_i, res_S, res_state_f,
                           res_state_i)  # fmt: skip
    ext = floats[MSR_EXT : MSR_EXT + n]
    ext[:] = res_S[ek.RS_R]
    dls_wrench(J_fri, ext, TCP_DLS_LAMBDA, floats[MSR_EXT_TCP : MSR_EXT_TCP + 6])


def scratch_size(n: int) -> int:
    """Floats of :func:`measurement_scratch`'s buffer for ``n`` joints."""
    return 4 * n + 24 + 9 * n + 3 * 3 * n + 9 * n + (n + 1) * 16


@nb.njit(cache=True)
def measurement_scratch(buf, n):
    """The measurement's work arrays as views on one buffer of :func:`scratch_size` floats (one argument
    instead of twelve: :mod:`anycontact.hal.sim.scratch`):
    noise, q_msr, qd_out, ctqd (n); pose, pose_cmd (3, 4); R (n, 3, 3); o, w, c (n, 3); Iw (n, 3, 3);
    work (n + 1, 16)."""
    noise, k = sb.take1(buf, 0, n)
    q_msr, k = sb.take1(buf, k, n)
    qd_out, k = sb.take1(buf, k, n)
    ctqd, k = sb.take1(buf, k, n)
    pose, k = sb.take2(buf, k, 3, 4)
    pose_cmd, k = sb.take2(buf, k, 3, 4)
    R, k = sb.take3(buf, k, n, 3, 3)
    o, k = sb.take2(buf, k, n, 3)
    w, k = sb.take2(buf, k, n, 3)
    c, k = sb.take2(buf, k, n, 3)
    Iw, k = sb.take3(buf, k, n, 3, 3)
    work, k = sb.take2(buf, k, n + 1, 16)
    return noise, q_msr, qd_out, ctqd, pose, pose_cmd, R, o, w, c, Iw, work


@nb.njit(cache=True)
def period_end_kernel(check, consts, scratch, cmd_jnt_pos, offset, cart_offset, krl_int, krl_real, chain, gravity,
                      flange_z, q, qd, tau_J, bank, row, enc_noise, enc_res, trq_noise, q_cmd, tau_m, ambient, dt, T,
                      floats, M, g, m_diag, t, res_K, res_cfg_f, res_cfg_i, res_S, res_state_f,
                      res_state_i):  # fmt: skip
    """The period's end in one compiled call: with ``check``, the KRC's limit check of the true state
    (:func:`anycontact.hal.sim.safety.within_limits`) first — a violation returns False at once and
    changes nothing, so the caller can brake-stop and call again with ``check=False``; then
    :func:`measurement_kernel`, the commanded fields (cmdJntPos, its FRI offset, the 12 of
    cmdCartPosFriOffset) into ``floats`` and the KRL channel's ints and reals zeroed (the program
    writes its outputs after). True when measured. ``consts`` = [trq_bias, tau_max, lo, hi] (n, n,
    3n, 3n: the sensor bias [Nm], torque limits [Nm] and the limit monitor's bounds), ``scratch`` the
    work buffer of :func:`measurement_scratch`."""
    n = q.shape[0]
    trq_bias, tau_max = consts[0:n], consts[n : 2 * n]
    lo, hi = consts[2 * n : 5 * n], consts[5 * n : 8 * n]
    if check and not within_limits(q, qd, tau_J, lo, hi):
        return False
    noise, q_msr, qd_out, ctqd, pose, pose_cmd, R, o, w, c, Iw, work = measurement_scratch(scratch, n)
    measurement_kernel(chain, gravity, flange_z, q, qd, tau_J, bank, row, enc_noise, enc_res, trq_bias, noise,
                       trq_noise, q_cmd, tau_m, tau_max, ambient, dt, T, floats, q_msr, qd_out, M, g, pose, pose_cmd,
                       m_diag, R, o, w, c, Iw, work, t, ctqd, res_K, res_cfg_f, res_cfg_i, res_S, res_state_f,
                       res_state_i)  # fmt: skip
    for i in range(n):
        floats[MSR_CMD_POS + i] = cmd_jnt_pos[i]
        floats[MSR_CMD_OFF + i] = offset[i]
    for i in range(12):
        floats[MSR_CMD_CART_OFF + i] = cart_offset[i]
    for i in range(krl_int.shape[0]):
        krl_int[i] = 0
    for i in range(krl_real.shape[0]):
        krl_real[i] = 0.0
    return True


#: the arrays of :func:`period_end_kernel` that never change between periods, in the order of the address
#: table :func:`period_end_at` reads (:meth:`MeasurementBuilder.bind` builds it once); ``scalars`` = [gravity,
#: flange_z, enc_noise, enc_res, trq_noise, ambient, dt] (the SCL_* offsets)
END_ARRAYS = ("consts", "scratch", "cmd_jnt_pos", "offset", "chain", "q", "qd", "tau_J", "bank", "q_cmd", "tau_m", "T",
              "M", "g", "m_diag", "res_K", "res_cfg_f", "res_cfg_i", "res_S", "res_state_f", "res_state_i", "scalars")
SCL_GRAV, SCL_FLANGE, SCL_ENC_NOISE, SCL_ENC_RES, SCL_TRQ_NOISE, SCL_AMBIENT, SCL_DT = range(7)
SCL_SIZE = 7


@nb.njit(cache=True)
def period_end_at(tab, check, row, t, cart_offset, krl_int, krl_real, floats):
    """:func:`period_end_kernel` with its never-changing arrays and constants read from the address table
    ``tab`` (:data:`END_ARRAYS`): what differs per period (the noise row, the sample time ``t`` [s], the
    Cartesian offset in use, the measurement object's KRL arrays and float block) stays an argument, 5
    arrays instead of 25 (why: :mod:`anycontact.common.array_table`). Same arithmetic, same results."""
    sc = at.f64_1d(tab, 21)
    enc_noise, enc_res, trq_noise = sc[SCL_ENC_NOISE], sc[SCL_ENC_RES], sc[SCL_TRQ_NOISE]
    return period_end_kernel(check, at.f64_1d(tab, 0), at.f64_1d(tab, 1), at.f64_1d(tab, 2), at.f64_1d(tab, 3),
                             cart_offset, krl_int, krl_real, at.f64_2d(tab, 4), sc[SCL_GRAV], sc[SCL_FLANGE],
                             at.f64_1d(tab, 5), at.f64_1d(tab, 6), at.f64_1d(tab, 7), at.f64_3d(tab, 8), row,
                             enc_noise, enc_res, trq_noise, at.f64_1d(tab, 9), at.f64_1d(tab, 10), sc[SCL_AMBIENT],
                             sc[SCL_DT], at.f64_1d(tab, 11), floats, at.f64_2d(tab, 12),
                             at.f64_1d(tab, 13), at.f64_1d(tab, 14), t, at.f64_1d(tab, 15), at.f64_1d(tab, 16),
                             at.i64_1d(tab, 17), at.f64_2d(tab, 18), at.f64_1d(tab, 19), at.i64_1d(tab, 20))


class MeasurementBuilder:
    """Fills a :class:`Measurement` from the arm's state (module docstring). One per emulator."""

    def __init__(self, params: RobotParams, period_s: float, est_ext_gain: float, rng_noise: tuple) -> None:
        n = params.n
        self.n, self.params, self.period = n, params, float(period_s)
        self.enc_res, self.enc_noise, self.trq_noise, self.trq_bias = rng_noise
        self.tau_max = np.array(params.tau_max)
        self.chain = rb.chain_constants(params, params)
        self.model = LwrModel(params)  # the KRC's nominal model's M, g (the residual's, filled by measurement_kernel)
        self.residual = MomentumResidual(
            self.model,
            ResidualConfig(
                gain=est_ext_gain,
                discretisation="backward_euler",
                torque_quadrature="interval",
                max_gap_s=1.5 * self.period,
            ),
        )
        # the sensors' standard normal draws of NOISE_BANK_PERIODS periods, drawn in one call: per
        # period the encoders' n (only with encoder noise), then the torque sensors' n, as n-sized
        # calls would draw them (the same numbers; a refill when the bank is used up or the
        # emulator's generator was replaced at reset)
        self._bank = np.zeros((NOISE_BANK_PERIODS, 2 if self.enc_noise > 0.0 else 1, n))
        self.bank_rng: np.random.Generator | None = None  # the generator the bank was drawn from
        # the next unused row of the bank, as an array so that a compiled caller can advance it
        # (:func:`anycontact.hal.sim.command_period.command_period_at`)
        self.bank_row = np.zeros(1, dtype=np.int64)
        self.temperature = np.full(n, params.temperature_ambient)
        self._scratch = np.zeros(scratch_size(n))  # period_end_kernel's work arrays (measurement_scratch)
        self._residual_arrays = self.residual.kernel_arrays()
        self._identity = IDENTITY_FRAME.copy()  # writable: one compiled specialisation for both cases
        # period_end_kernel's constants: [sensor bias, torque limits, limit-monitor lo, hi], the bounds
        # written by set_limits (the emulator's LimitMonitor; never checked before that)
        self._consts = np.zeros(8 * n)
        self._consts[0:n] = self.trq_bias
        self._consts[n : 2 * n] = self.tau_max
        self.trq_bias, self.tau_max = self._consts[0:n], self._consts[n : 2 * n]  # one copy of each
        self._table: AddressTable | None = None  # period_end_at's (bind)

    def reset(self) -> None:
        self.residual.reset()
        self.bank_rng = None  # draw anew from whatever generator comes next
        self.temperature[:] = self.params.temperature_ambient

    def set_limits(self, lo: np.ndarray, hi: np.ndarray) -> None:
        """The limit monitor's bounds ([q, q̇, τ] lower and upper, 3n each:
        :class:`~anycontact.hal.sim.safety.LimitMonitor`) for :meth:`measure`'s ``check_limits``."""
        n = self.n
        self._consts[2 * n : 5 * n] = lo
        self._consts[5 * n : 8 * n] = hi

    def bind(self, q: np.ndarray, qd: np.ndarray, tau_J: np.ndarray, tau_m: np.ndarray, q_cmd: np.ndarray,
             m_diag: np.ndarray, cmd_jnt_pos: np.ndarray, offset: np.ndarray) -> None:
        """The owner's arrays :meth:`measure` reads and writes, given once (they must live as long as this
        builder and be updated in place, never rebound: their addresses go into the kernel's address
        table, :data:`END_ARRAYS`). ``q``, ``qd`` [rad, rad/s]: the true link state; ``tau_J`` the true
        joint torques and ``tau_m`` the motor torques of the period's end [Nm]; ``q_cmd`` the joint
        position whose flange frame is cmdCartPos; ``m_diag`` gets diag(M) at msrJntPos; ``cmd_jnt_pos``
        and ``offset`` fill cmdJntPos and its FRI offset."""
        p = self.params
        scalars = np.zeros(SCL_SIZE)
        scalars[SCL_GRAV], scalars[SCL_FLANGE] = p.gravity, p.flange_z_offset
        scalars[SCL_ENC_NOISE], scalars[SCL_ENC_RES] = self.enc_noise, self.enc_res
        scalars[SCL_TRQ_NOISE] = self.trq_noise
        scalars[SCL_AMBIENT], scalars[SCL_DT] = p.temperature_ambient, self.period
        arrays = (self._consts, self._scratch, cmd_jnt_pos, offset, self.chain, q, qd, tau_J, self._bank, q_cmd, tau_m,
                  self.temperature, self.model.M, self.model.g, m_diag, *self._residual_arrays, scalars)  # fmt: skip
        self._table = AddressTable(arrays, "f" * 17 + "iffif")

    def measure(self, m: Measurement, time: float, rng: np.random.Generator, cart: np.ndarray | None,
                check_limits: bool = False) -> bool:
        """The period's physical fields from the arrays given to :meth:`bind`: msrJntPos (noise,
        quantisation), msrJntTrq (bias, noise), the nominal model at msrJntPos (massMatrix, gravity,
        msrCartPos, jacobian; its diagonal into ``m_diag``), cmdCartPos at ``q_cmd``, the drive
        temperatures (compiled, one call: :func:`period_end_at`, which also advances the KRC's residual
        and its TCP wrench). ``time`` is the KRC time of the sample [s].

        cmdJntPos, its FRI offset and cmdCartPosFriOffset (``cart``, None = identity) fill those fields
        too (in the same call), and the KRL channel's ints and reals are zeroed.
        ``check_limits``: the true state is checked against the bounds of :meth:`set_limits` first and
        a violation returns False with nothing measured or advanced (the caller stops the arm and
        measures again without the check); otherwise True."""
        if rng is not self.bank_rng or self.bank_row[0] == NOISE_BANK_PERIODS:
            self.refill(rng)
        row = int(self.bank_row[0])
        if self._table is None:
            raise RuntimeError("MeasurementBuilder.measure before bind()")
        krl = m.krl
        ok = period_end_at(self._table.table, check_limits, row, float(time), self._identity if cart is None else cart,
                           krl.int, krl.real, m.floats)  # fmt: skip
        if ok:
            self.bank_row[0] = row + 1
        return ok

    def refill(self, rng: np.random.Generator) -> None:
        """Draw the next :data:`NOISE_BANK_PERIODS` periods of sensor noise from ``rng`` (in the order they
        are used) and start at the bank's first row."""
        rng.standard_normal(out=self._bank)
        self.bank_rng = rng
        self.bank_row[0] = 0

    @property
    def end_table(self) -> np.ndarray:
        """:func:`period_end_at`'s address table (built by :meth:`bind`)."""
        if self._table is None:
            raise RuntimeError("MeasurementBuilder.end_table before bind()")
        return self._table.table
