"""The KRC's commanded positions and how a command becomes the torque loop's targets for a period.

State (what the KRC holds between periods): ``cmd_jnt_pos`` (the KRL position before FRI),
``offset`` (commanded FRI position − cmd_jnt_pos), ``q_target`` (the joint setpoint the previous
period ended on), the last commanded joint stiffness / damping / torque (strategy 30 keeps them
until they are commanded again), and for strategy 20 the commanded frame ``cart_target`` (3x4,
base frame), stiffness, damping and TCP wrench and the null-space position.

Per period :meth:`KrcSetpoints.hold` (monitor mode, controlled stops, the first period of command
mode) or :meth:`KrcSetpoints.from_command` give :class:`~anycontact.hal.sim.torque_loop.KrcTorqueControl`
its targets:

* hold / strategy 10: the joint law with the KRC's stiff position gains, the setpoint ramping
  linearly over the period from ``q_target`` to the new position, velocity feed-forward;
* strategy 30: the joint law with the commanded (or last commanded) stiffness, damping, torque;
* strategy 20: the Cartesian law (:mod:`anycontact.hal.sim.cartesian`) towards the commanded frame
  (translation ramped linearly over the period, rotation held), physical damping from the
  Cartesian inertia at the period's start, null-space spring towards the commanded JNTPOS or the
  position held when command mode started.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.common.array_table import AddressTable
from anycontact.common.robot_params import RobotParams
from anycontact.hal.interface import Command
from anycontact.hal.sim import cartesian as cz
from anycontact.hal.sim import command_layout as cl
from anycontact.hal.sim import rigid_body as rb
from anycontact.hal.sim.config import EmulatorConfig
from anycontact.hal.sim.torque_loop import KrcTorqueControl, joint_targets


@nb.njit(cache=True)
def joint_command_targets(cmd, flags, position, q_target, cmd_jnt_pos, offset, q_next, k_cmd, d_cmd, tau_cmd, k_pos,
                          d_pos, jt, m_diag, period_s):  # fmt: skip
    """A joint strategy's period targets from a command's float block ``cmd`` (Command.floats) in one
    call (:meth:`KrcSetpoints.from_command`): ``position`` (strategy 10) takes jntPos with the stiff
    gains ``k_pos``/``d_pos`` and the velocity feed-forward over ``period_s``; joint impedance (30)
    takes jntPos, jntStiffness, jntDamping, addJntTrq where ``flags`` has them (stiffness and
    damping otherwise stay, the torque is 0, the position holds ``q_target``). Writes the FRI offset
    (commanded − cmdJntPos), the joint-law rows ``jt`` (torque_loop.joint_targets, from ``q_target``
    to the new position) and then ``q_target`` := the new position [rad]."""
    n = q_target.shape[0]
    take_pos = position or (flags & cl.JNTPOS) != 0
    for i in range(n):
        if take_pos:
            q_next[i] = cmd[cl.CMD_POS + i]
            offset[i] = q_next[i] - cmd_jnt_pos[i]
        else:
            q_next[i] = q_target[i]
        if not position:
            if flags & cl.JNTSTIFF:
                k_cmd[i] = cmd[cl.CMD_STIFF + i]
            if flags & cl.JNTDAMP:
                d_cmd[i] = cmd[cl.CMD_DAMP + i]
            tau_cmd[i] = cmd[cl.CMD_TRQ + i] if flags & cl.JNTTRQ else 0.0
    if position:
        joint_targets(jt, q_target, q_next, k_pos, d_pos, tau_cmd, False, m_diag, period_s)
    else:
        joint_targets(jt, q_target, q_next, k_cmd, d_cmd, tau_cmd, True, m_diag, 0.0)
    for i in range(n):
        q_target[i] = q_next[i]


#: the arrays :func:`joint_command_targets_at` reads from its address table, in table order
#: (:meth:`KrcSetpoints.bind`): all float64, never rebound by their owners
TARGET_ARRAYS = ("cmd", "q_target", "cmd_jnt_pos", "offset", "q_next", "k_cmd", "d_cmd", "tau_cmd", "k_pos", "d_pos",
                 "jt", "m_diag")  # fmt: skip


@nb.njit(cache=True)
def joint_command_targets_at(tab, flags, position, period_s):
    """:func:`joint_command_targets` with its 12 arrays read from the address table ``tab``
    (:data:`TARGET_ARRAYS`): one array argument to type per period instead of 12."""
    joint_command_targets(at.f64_1d(tab, 0), flags, position, at.f64_1d(tab, 1), at.f64_1d(tab, 2),
                          at.f64_1d(tab, 3), at.f64_1d(tab, 4), at.f64_1d(tab, 5), at.f64_1d(tab, 6),
                          at.f64_1d(tab, 7), at.f64_1d(tab, 8), at.f64_1d(tab, 9), at.f64_2d(tab, 10),
                          at.f64_1d(tab, 11), period_s)  # fmt: skip


class KrcSetpoints:
    """The KRC's commanded positions and the period targets (module docstring)."""

    def __init__(self, params: RobotParams, config: EmulatorConfig, controller: KrcTorqueControl, n_ticks: int) -> None:
        n = params.n
        self.n, self.params, self.config, self.controller = n, params, config, controller
        self.period = float(config.period_s)
        self.n_ticks = n_ticks
        self.chain = rb.chain_constants(params, params)
        self.cmd_jnt_pos = np.zeros(n)
        self.offset = np.zeros(n)
        self.q_target = np.zeros(n)
        self._q_next = np.zeros(n)
        self.k_pos = np.full(n, config.position_stiffness)
        self.d_pos = np.full(n, config.position_damping)
        self.k_cmd, self.d_cmd, self.tau_cmd = np.zeros(n), np.zeros(n), np.zeros(n)
        # strategy 20 ([x y z rx ry rz] inside, see cartesian.py)
        self.cart_target = np.zeros((3, 4))
        self.cart_k, self.cart_d, self.cart_f = np.zeros(6), np.zeros(6), np.zeros(6)
        self.q_null = np.zeros(n)
        self.cart_offset = np.zeros(12)
        self._ct = np.zeros(cz.CT_SIZE)
        self._nt = np.zeros((3, n))
        self._tmp6 = np.zeros(6)
        self._pose, self._J = np.zeros((3, 4)), np.zeros((6, n))
        self._M, self._Lam = np.zeros((n, n)), np.zeros((6, 6))
        self._scratch = np.zeros((n + 6, n + 6))
        self._d_phys6 = np.zeros(6)
        self._table: AddressTable | None = None  # joint_command_targets_at's (bind)
        self._bound: tuple[np.ndarray, np.ndarray] | None = None  # (command floats, m_diag) of the table
        # load the compiled joint targets now (numba's cache: 0.1-0.3 s here), not in the first
        # command-mode period of a real-time run, where it costs a burst of missed periods
        z = np.zeros(n)
        joint_command_targets(Command().floats, 0, False, z.copy(), z, z.copy(), z.copy(), z.copy(), z.copy(),
                              z.copy(), z, z, np.zeros((6, n)), z, self.period)  # fmt: skip
        scratch = AddressTable([Command().floats] + [z.copy() for _ in range(9)] + [np.zeros((6, n)), z.copy()],
                               "f" * 12)  # fmt: skip
        joint_command_targets_at(scratch.table, 0, False, self.period)

    def bind(self, cmd_floats: np.ndarray, m_diag: np.ndarray) -> None:
        """Build :func:`joint_command_targets_at`'s address table for commands whose float block is
        ``cmd_floats`` (the emulator's own last command, copied into in place) and the mass-matrix
        diagonal ``m_diag``: :meth:`from_command` with exactly these arrays then makes one array
        argument per period; any other command takes the 12-argument call (same arithmetic)."""
        ctrl = self.controller
        arrays = (cmd_floats, self.q_target, self.cmd_jnt_pos, self.offset, self._q_next, self.k_cmd, self.d_cmd,
                  self.tau_cmd, self.k_pos, self.d_pos, ctrl.joint_targets, m_diag)  # fmt: skip
        self._table = AddressTable(arrays, "f" * len(TARGET_ARRAYS))
        self._bound = (cmd_floats, m_diag)

    @property
    def table(self) -> np.ndarray:
        """:func:`joint_command_targets_at`'s address table (built by :meth:`bind`)."""
        if self._table is None:
            raise RuntimeError("KrcSetpoints.table before bind()")
        return self._table.table

    def reset(self, q0: np.ndarray) -> None:
        cfg = self.config
        self.cmd_jnt_pos[:] = q0
        self.offset[:] = 0.0
        self.q_target[:] = q0
        self.k_cmd[:] = cfg.impedance_default_stiffness
        self.d_cmd[:] = cfg.impedance_default_damping
        self.tau_cmd[:] = 0.0
        cz.fri_to_xyz(np.asarray(cfg.cartesian_default_stiffness, dtype=float), self.cart_k)
        self.cart_d[:] = cfg.cartesian_default_damping
        self.cart_f[:] = 0.0
        self.start(q0)

    def hold_at(self, q: np.ndarray) -> None:
        """Controlled stop: hold ``q`` (cmdJntPos := q, offset := 0)."""
        self.cmd_jnt_pos[:] = q
        self.offset[:] = 0.0
        self.q_target[:] = q

    def start(self, q: np.ndarray | None = None) -> None:
        """friStart: the setpoints start where the arm is held (cmdJntPos + offset)."""
        np.add(self.cmd_jnt_pos, self.offset, out=self.q_target)
        self.q_null[:] = self.q_target
        self.flange_frame(self.q_target, self.cart_target)
        self._update_cart_offset()

    def _update_cart_offset(self) -> None:
        """cmdCartPosFriOffset: the commanded frame relative to cmdCartPos (base frame)."""
        c = self.flange_frame(self.cmd_jnt_pos, self._pose)
        off = self.cart_offset.reshape(3, 4)
        np.matmul(self.cart_target[:, :3], c[:, :3].T, out=off[:, :3])
        np.subtract(self.cart_target[:, 3], c[:, 3], out=off[:, 3])

    def flange_frame(self, q: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The nominal flange frame (3,4) at q."""
        cz.flange_state(self.chain, self.params.flange_z_offset, np.ascontiguousarray(q), out, self._J, self._M,
                        self._Lam, self._scratch)  # fmt: skip
        return out

    # -- per period -----------------------------------------------------------------------------
    def hold(self, m_diag: np.ndarray) -> None:
        """Monitor mode / stop / first period: stiff joint position hold at cmdJntPos + offset."""
        np.add(self.cmd_jnt_pos, self.offset, out=self._q_next)
        self.controller.set_targets(self.q_target, self._q_next, self.k_pos, self.d_pos, None, m_diag, self.period,
                                    self.n_ticks)  # fmt: skip
        self.q_target[:] = self._q_next

    def from_command(self, cmd: Command, strategy: int, m_diag: np.ndarray, q_msr: np.ndarray) -> None:
        flags = int(cmd.flags)
        if strategy == cl.CARTESIAN_IMPEDANCE:
            self._cartesian(cmd, flags, m_diag, q_msr)
            return
        ctrl = self.controller
        bound = self._bound
        if bound is not None and cmd.floats is bound[0] and m_diag is bound[1]:
            joint_command_targets_at(self._table.table, flags, strategy == cl.JOINT_POSITION, self.period)
        else:
            joint_command_targets(cmd.floats, flags, strategy == cl.JOINT_POSITION, self.q_target, self.cmd_jnt_pos,
                                  self.offset, self._q_next, self.k_cmd, self.d_cmd, self.tau_cmd, self.k_pos,
                                  self.d_pos, ctrl.joint_targets, m_diag, self.period)  # fmt: skip
        ctrl.joint_targets_written(self.n_ticks)

    def _cartesian(self, cmd: Command, flags: int, m_diag: np.ndarray, q_msr: np.ndarray) -> None:
        ct, nt = self._ct, self._nt
        p_from = self.cart_target[:, 3].copy()
        if flags & cl.CARTPOS:
            self.cart_target[:] = cmd.cart_pos.reshape(3, 4)
        if flags & cl.CARTSTIFF:
            cz.fri_to_xyz(cmd.cart_stiffness, self.cart_k)
        if flags & cl.CARTDAMP:
            cz.fri_to_xyz(cmd.cart_damping, self.cart_d)
        if flags & cl.TCPFT:
            cz.fri_to_xyz(cmd.add_tcp_ft, self.cart_f)
        else:
            self.cart_f[:] = 0.0
        if flags & cl.JNTPOS:
            self.q_null[:] = cmd.jnt_pos
        # damping from the Cartesian inertia of the nominal model at the measured position
        cz.flange_state(self.chain, self.params.flange_z_offset, np.ascontiguousarray(q_msr), self._pose, self._J,
                        self._M, self._Lam, self._scratch)  # fmt: skip
        cz.cartesian_damping(self.cart_k, self.cart_d, np.diagonal(self._Lam), self._d_phys6)
        ct[cz.CT_R : cz.CT_R + 9] = self.cart_target[:, :3].reshape(9)
        ct[cz.CT_P : cz.CT_P + 3] = self.cart_target[:, 3]
        ct[cz.CT_PFROM : cz.CT_PFROM + 3] = p_from
        ct[cz.CT_K : cz.CT_K + 6] = self.cart_k
        ct[cz.CT_D : cz.CT_D + 6] = self._d_phys6
        ct[cz.CT_F : cz.CT_F + 6] = self.cart_f
        k_n = self.config.cartesian_nullspace_stiffness
        nt[0] = self.q_null
        nt[1] = k_n
        np.multiply(k_n, m_diag, out=nt[2])
        np.sqrt(nt[2], out=nt[2])
        nt[2] *= 2.0 * self.config.cartesian_nullspace_damping
        self.controller.set_cartesian_targets(ct, nt, self.n_ticks)
        self._update_cart_offset()
