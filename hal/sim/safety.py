"""The KRC's safety monitoring of the measured state: position, velocity and joint-torque limits.

A violation makes the emulator brake-stop the arm (:meth:`anycontact.hal.sim.emulator.LwrEmulator`):
drives off, rotor brakes closed, ``robot.error`` gets the bit below. A non-finite state counts as
a torque-limit violation (the comparison fails). Limits from the robot-parameter file.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from anycontact.common.robot_params import RobotParams

# robot.error bits (the emulator's; KUKA's codes are not public)
ERR_POSITION_LIMIT = 0x01
ERR_VELOCITY_LIMIT = 0x02
ERR_TORQUE_LIMIT = 0x04
ERR_BAD_COMMAND = 0x08
ERR_QUALITY = 0x10


@nb.njit(cache=True)
def within_limits(q, qd, tau, lo, hi):
    """True when lo <= [q, q̇, τ] <= hi element-wise (False for NaN)."""
    n = q.shape[0]
    for i in range(n):
        if not (lo[i] <= q[i] <= hi[i]) or not (lo[n + i] <= qd[i] <= hi[n + i]):
            return False
        if not (lo[2 * n + i] <= tau[i] <= hi[2 * n + i]):
            return False
    return True


class LimitMonitor:
    """``check(q, q̇, τ_J)`` -> (error bit, reason), (0, '') when everything is within the limits."""

    def __init__(self, params: RobotParams) -> None:
        n = params.n
        self.n = n
        self.q_min, self.q_max = np.array(params.q_min), np.array(params.q_max)
        self.qd_max = np.array(params.qd_max)
        #: [q_min, −q̇_max, −τ_max] and [q_max, q̇_max, τ_max]: the bounds of :func:`within_limits`
        self.lo = np.concatenate([self.q_min, -self.qd_max, -np.asarray(params.tau_max)])
        self.hi = np.concatenate([self.q_max, self.qd_max, np.asarray(params.tau_max)])

    def check(self, q: np.ndarray, qd: np.ndarray, tau_J: np.ndarray) -> tuple[int, str]:
        if within_limits(q, qd, tau_J, self.lo, self.hi):  # fast path: one compiled comparison
            return 0, ""
        if np.any(q < self.q_min) or np.any(q > self.q_max):
            return ERR_POSITION_LIMIT, "joint position limit"
        if np.any(np.abs(qd) > self.qd_max):
            return ERR_VELOCITY_LIMIT, "joint velocity limit"
        return ERR_TORQUE_LIMIT, "joint torque limit"  # torque, or a non-finite state
