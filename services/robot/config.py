"""The robot service's configuration (``[services.robot.config]``), typed; defaults live here.

Per-joint values (``fallback_damping``, ``hold_stiffness``) default to the robot parameter file's
``[fallback]`` table (the braking and holding figures sized for that arm); a profile may override
them with one value for every joint or one per joint (the length is checked against the robot).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

from anycontact.common.config import ConfigError, ConfigStruct, NonNegInt, PerJoint, PosFloat, per_joint

#: default deadline as a fraction of the period: the fallback of a missed cycle still reaches the
#: KRC inside its answer window (the emulated KRC's is 0.7 T), so the KRC never bridges a period
DEADLINE_FRACTION = 0.55


class RobotConfig(ConfigStruct):
    """``[services.robot.config]``. Units: s, Hz, Nm s/rad, Nm/rad; FRI damping is normalised."""

    deadline_s: PosFloat | None = None  # [s] after the measurement; None: DEADLINE_FRACTION * period
    producer: str = "controller"  # whose torque commands are obeyed (its liveliness is watched)
    qd_cutoff_hz: Annotated[float, msgspec.Meta(ge=0.0)] = 40.0  # [Hz] joint-velocity low-pass, 0 = none
    fallback_damping: PerJoint | None = None  # [Nm s/rad] level-1 fallback; None: parameter file
    hold_stiffness: PerJoint | None = None  # [Nm/rad] level-2 hold; None: parameter file
    hold_damping: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.7  # FRI normalised damping
    hold_after: Annotated[int, msgspec.Meta(ge=1)] = 3  # consecutive misses before the hold
    hold_ramp_s: PosFloat = 0.5  # [s] stiffness ramp of the hold
    start_guard: bool = True  # command mode only while the producer is alive
    auto_command: bool = True  # request command mode by itself
    mode_retry_s: PosFloat = 12.0  # [s] > the KRL program's own start timeout
    stop_timeout_s: PosFloat = 3.0  # [s] to leave command mode at stop
    send_in_callback: bool | Literal["auto"] = "auto"  # send from the command's Zenoh callback
    publish_ground_truth: NonNegInt = 0  # in-process sim: ground truth every N cycles, 0 = off
    #: kind = "sim" | "fri" and its keys (anycontact.hal.backends)
    backend: dict[str, Any] = msgspec.field(default_factory=dict)

    def deadline_ns(self, period_s: float) -> int:
        d = self.deadline_s if self.deadline_s is not None else DEADLINE_FRACTION * period_s
        return round(d * 1e9)

    def joint_arrays(self, params: Any, where: str = "[services.robot.config]") -> tuple[list[float], list[float]]:
        """(fallback damping, hold stiffness) per joint: the profile's values or the robot's."""
        d = self.fallback_damping if self.fallback_damping is not None else list(params.fallback_damping)
        k = self.hold_stiffness if self.hold_stiffness is not None else list(params.hold_stiffness)
        return per_joint(d, params.n, f"{where}: fallback_damping"), per_joint(k, params.n, f"{where}: hold_stiffness")

    def check(self, params: Any, period_s: float, where: str) -> None:
        """Cross-checks against the robot and the period (the launcher runs them before any start)."""
        if not 0 < self.deadline_ns(period_s) < round(period_s * 1e9):
            raise ConfigError(f"{where}: deadline_s: {self.deadline_s} s must lie inside the sample period "
                              f"({period_s} s)")
        _, hold = self.joint_arrays(params, where)
        if max(hold) > params.fri_stiffness_max:
            raise ConfigError(f"{where}: hold_stiffness: at most {params.fri_stiffness_max} Nm/rad (FRI's range), "
                              f"got {max(hold)}")
        from anycontact.hal.backends import BackendConfigError, check_backend_config

        try:
            check_backend_config(self.backend, robot=getattr(params, "name", None))
        except BackendConfigError as exc:
            raise ConfigError(f"{where[:-1]}.backend]: {exc}" if where.endswith("]") else f"{where}: {exc}") from None
