"""The KRC's check of every command in command mode: which fields it reads, their ranges, the step.

A command is refused (the emulator then stops command mode with a controlled stop, as the KRC
does) when, in command mode:

* ``cmdFlags`` changed since friStart (flags may only change in monitor mode);
* a field the strategy reads is not finite or out of range:
  - strategy 10: ``jntPos`` within the position limits;
  - strategy 30: with JNTPOS ``jntPos`` as above, JNTTRQ ``|addJntTrq| ≤ τ_max``, JNTSTIFF
    ``0 ≤ jntStiffness ≤ fri_stiffness_max``, JNTDAMP ``0 ≤ jntDamping ≤ fri_damping_max``;
  - strategy 20: CARTPOS ``cartPos`` a proper frame (rotation orthonormal within
    ``FRAME_TOLERANCE`` per element, determinant +1), CARTSTIFF ``0 ≤ cartStiffness ≤
    fri_cart_stiffness_max`` (per axis), CARTDAMP ``0 ≤ cartDamping ≤ fri_cart_damping_max``,
    TCPFT ``|F| ≤ tcp_wrench_max`` (force, torque per component), JNTPOS (null space) within the
    position limits;
* the commanded position jumps further in one period than the velocity limits allow (joints:
  ``q̇_max T`` per joint, whenever the position is stiffly followed; Cartesian: ``cart_velocity_max T``
  for the translation and the rotation angle).

Limits come from the robot-parameter file (``[limits]``).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.common.array_table import AddressTable
from anycontact.common.robot_params import RobotParams
from anycontact.hal.interface import Command, Strategy
from anycontact.hal.sim import command_layout as cl

#: largest |RᵀR − I| element of an acceptable commanded rotation (float32 on the wire gives ~1e-7)
FRAME_TOLERANCE = 1e-4


@nb.njit(cache=True)
def joint_command_in_range(position, flags, jnt_pos, add_jnt_trq, jnt_stiffness, jnt_damping, q_target, lo, hi,
                           step_max):  # fmt: skip
    """Every joint field the KRC reads within its bounds and the position step within the velocity
    limits (strategy 10 or 30 with a stiffness > 0); False for NaN. Bounds ``lo``/``hi`` (4n,)."""
    n = jnt_pos.shape[0]
    reads_pos = position or (flags & 0x0001) != 0
    stiff = position
    for i in range(n):
        if reads_pos and not (lo[i] <= jnt_pos[i] <= hi[i]):
            return False
        if not position:
            if flags & 0x0004 and not (lo[n + i] <= add_jnt_trq[i] <= hi[n + i]):
                return False
            if flags & 0x0010:
                if not (lo[2 * n + i] <= jnt_stiffness[i] <= hi[2 * n + i]):
                    return False
                if jnt_stiffness[i] > 0.0:
                    stiff = True
            if flags & 0x0020 and not (lo[3 * n + i] <= jnt_damping[i] <= hi[3 * n + i]):
                return False
    if reads_pos and stiff:
        for i in range(n):
            if not abs(jnt_pos[i] - q_target[i]) <= step_max[i]:
                return False
    return True


@nb.njit(cache=True)
def joint_command_in_range_at(tab, position, flags):
    """:func:`joint_command_in_range` with its arrays read from the address table ``tab``: [command
    float block (Command.floats), q_target, lo, hi, step_max] (:meth:`CommandCheck.bind`)."""
    cmd = at.f64_1d(tab, 0)
    n = at.f64_1d(tab, 1).shape[0]
    pos, trq, stiff, damp = cl.CMD_POS, cl.CMD_TRQ, cl.CMD_STIFF, cl.CMD_DAMP
    return joint_command_in_range(position, flags, cmd[pos:pos + n], cmd[trq:trq + n], cmd[stiff:stiff + n],
                                  cmd[damp:damp + n], at.f64_1d(tab, 1), at.f64_1d(tab, 2), at.f64_1d(tab, 3),
                                  at.f64_1d(tab, 4))  # fmt: skip


class CommandCheck:
    """Latches the flags at friStart and checks each command of the period (module docstring)."""

    def __init__(self, params: RobotParams, period_s: float) -> None:
        n = params.n
        self.n = n
        self.q_min, self.q_max = np.array(params.q_min), np.array(params.q_max)
        self.tau_max = np.array(params.tau_max)
        self.stiffness_max, self.damping_max = float(params.fri_stiffness_max), float(params.fri_damping_max)
        self.cart_stiffness_max = np.array(params.fri_cart_stiffness_max)
        self.cart_damping_max = float(params.fri_cart_damping_max)
        self.force_max, self.torque_max = params.tcp_wrench_max
        self.step_max = np.array(params.qd_max) * period_s * 1.0001  # largest joint step per period [rad]
        v, w = params.cart_velocity_max
        self.cart_step_max = (v * period_s * 1.0001, w * period_s * 1.0001)  # [m], [rad]
        # bounds of [jntPos, addJntTrq, jntStiffness, jntDamping]
        self._lo = np.concatenate([self.q_min, -self.tau_max, np.zeros(n), np.zeros(n)])
        self._hi = np.concatenate(
            [self.q_max, self.tau_max, np.full(n, self.stiffness_max), np.full(n, self.damping_max)]
        )
        self.latched: int | None = None
        self._table: AddressTable | None = None  # joint_command_in_range_at's (bind)
        self._bound: tuple[np.ndarray, np.ndarray] | None = None  # (command floats, q_target) of the table
        z = np.zeros(n)
        joint_command_in_range_at(AddressTable([Command().floats, z, self._lo, self._hi, self.step_max], "fffff").table,
                                  True, 0)  # load the compiled check now, not in the first command-mode period

    def bind(self, cmd_floats: np.ndarray, q_target: np.ndarray) -> None:
        """Build :func:`joint_command_in_range_at`'s address table for commands whose float block is
        ``cmd_floats`` (the emulator's own last command, copied into in place) checked against
        ``q_target``: :meth:`check` with exactly these arrays then makes one array argument per
        period; any other command takes the 10-argument call (the same check)."""
        self._table = AddressTable([cmd_floats, q_target, self._lo, self._hi, self.step_max], "fffff")
        self._bound = (cmd_floats, q_target)

    @property
    def table(self) -> np.ndarray:
        """:func:`joint_command_in_range_at`'s address table (built by :meth:`bind`)."""
        if self._table is None:
            raise RuntimeError("CommandCheck.table before bind()")
        return self._table.table

    def start(self) -> None:
        """friStart: the next command's flags are latched."""
        self.latched = None

    def check(self, cmd: Command, strategy: int, q_target: np.ndarray, cart_target: np.ndarray) -> str:
        """'' when ``cmd`` is acceptable, else the reason. ``q_target`` / ``cart_target`` (3,4): the
        setpoints the previous period ended on (for the step check)."""
        flags = int(cmd.flags)
        if self.latched is None:
            self.latched = flags
        elif flags != self.latched:
            return f"cmdFlags changed in command mode ({self.latched:#x} -> {flags:#x})"
        if strategy == cl.CARTESIAN_IMPEDANCE:
            return self._cartesian(cmd, flags, cart_target)
        bound = self._bound  # the emulator's own command: the address-table call, inline (one Python call less)
        if bound is not None and cmd.floats is bound[0] and q_target is bound[1]:
            if joint_command_in_range_at(self._table.table, strategy == cl.JOINT_POSITION, flags):
                return ""
        elif self._joint_in_range(cmd, flags, strategy, q_target):
            return ""
        return self._joint_fault(cmd, flags, strategy, q_target)

    # -- joint strategies -------------------------------------------------------------------------
    def _joint_in_range(self, cmd: Command, flags: int, strategy: int, q_target: np.ndarray) -> bool:
        """Fast path: every field the KRC reads within its bounds in one compiled pass (NaN fails)."""
        return joint_command_in_range(strategy == cl.JOINT_POSITION, flags, cmd.jnt_pos, cmd.add_jnt_trq,
                                      cmd.jnt_stiffness, cmd.jnt_damping, q_target, self._lo, self._hi,
                                      self.step_max)  # fmt: skip

    def _joint_fault(self, cmd: Command, flags: int, strategy: int, q_target: np.ndarray) -> str:
        """Slow path: the reason a joint command is refused ('' if it is acceptable after all)."""
        position = strategy == cl.JOINT_POSITION
        if position or flags & cl.JNTPOS:
            q = cmd.jnt_pos
            if not np.all(np.isfinite(q)):
                return "non-finite jntPos"
            if np.any(q < self.q_min) or np.any(q > self.q_max):
                return "jntPos beyond the position limits"
            stiff = position or (flags & cl.JNTSTIFF and np.any(cmd.jnt_stiffness > 0))
            if stiff and np.any(np.abs(q - q_target) > self.step_max):
                return "jntPos step beyond the velocity limits"
        if strategy == int(Strategy.JOINT_IMPEDANCE):
            if flags & cl.JNTTRQ:
                t = cmd.add_jnt_trq
                if not np.all(np.isfinite(t)):
                    return "non-finite addJntTrq"
                if np.any(np.abs(t) > self.tau_max):
                    return "addJntTrq beyond the torque limits"
            if flags & cl.JNTSTIFF and _out_of_range(cmd.jnt_stiffness, 0.0, self.stiffness_max):
                return "jntStiffness out of range"
            if flags & cl.JNTDAMP and _out_of_range(cmd.jnt_damping, 0.0, self.damping_max):
                return "jntDamping out of range"
        return ""

    # -- Cartesian impedance ----------------------------------------------------------------------
    def _cartesian(self, cmd: Command, flags: int, cart_target: np.ndarray) -> str:
        if flags & cl.CARTPOS:
            reason = frame_fault(cmd.cart_pos)
            if reason:
                return f"cartPos {reason}"
            f = cmd.cart_pos.reshape(3, 4)
            dp = f[:, 3] - cart_target[:, 3]
            if math.sqrt(float(dp @ dp)) > self.cart_step_max[0]:
                return "cartPos translation step beyond the Cartesian velocity limit"
            c = 0.5 * (float(np.sum(f[:, :3] * cart_target[:, :3])) - 1.0)  # cos of the relative angle
            if math.acos(min(1.0, max(-1.0, c))) > self.cart_step_max[1]:
                return "cartPos rotation step beyond the Cartesian velocity limit"
        if flags & cl.CARTSTIFF and _out_of_range(cmd.cart_stiffness, 0.0, self.cart_stiffness_max):
            return "cartStiffness out of range"
        if flags & cl.CARTDAMP and _out_of_range(cmd.cart_damping, 0.0, self.cart_damping_max):
            return "cartDamping out of range"
        if flags & cl.TCPFT:
            ft = cmd.add_tcp_ft
            if not np.all(np.isfinite(ft)):
                return "non-finite addTcpFT"
            if np.any(np.abs(ft[0:3]) > self.force_max) or np.any(np.abs(ft[3:6]) > self.torque_max):
                return "addTcpFT beyond the TCP wrench limits"
        if flags & cl.JNTPOS and _out_of_range(cmd.jnt_pos, self.q_min, self.q_max):
            return "null-space jntPos non-finite or beyond the position limits"
        return ""


def _out_of_range(x: np.ndarray, lo: float | np.ndarray, hi: float | np.ndarray) -> bool:
    """True when any element of ``x`` is not finite or outside [lo, hi] (bounds scalar or per element)."""
    return bool(not np.all(np.isfinite(x)) or np.any(x < lo) or np.any(x > hi))


def frame_fault(frame: np.ndarray) -> str:
    """'' if ``frame`` (12, 3x4 row-major [R | p]) is a finite proper rigid frame, else what is wrong."""
    if not np.all(np.isfinite(frame)):
        return "not finite"
    f = frame.reshape(3, 4)
    R = f[:, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > FRAME_TOLERANCE:
        return "rotation not orthonormal"
    if np.linalg.det(R) < 0.0:
        return "rotation is a reflection"
    return ""
