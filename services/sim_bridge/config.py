"""The sim bridge's configuration (``[services.sim_bridge.config]``), typed."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec

from anycontact.common.config import ConfigStruct

#: the ground truth's default rate bound [Hz]: every period at 5 ms. Every period at 1 ms (1 kHz) cost
#: the sim bridge ~86 µs per period and the recorder 1 000 more messages/s: in the full sim profile
#: composed at 1 ms (`bench loop --periods 0.001 --configs full-composed`, 20 s) 146 deadline misses
#: and 5 command-mode losses, against 6 misses and none at every 5th period
GROUND_TRUTH_MAX_HZ = 200.0


class SimBridgeConfig(ConfigStruct):
    #: "fri": a KRC with FRI 1.x (LWR 4); "sunrise": a Sunrise cabinet with Sunrise FRI (LBR iiwa / Med);
    #: the arm is always the profile's ``robot_params`` (one source of truth)
    protocol: Literal["fri", "sunrise"] = "fri"
    fri_port: Annotated[int, msgspec.Meta(ge=1, le=65535)] = 49938  # the robot backend's UDP port
    fri_host: str = "127.0.0.1"  # where the robot service's FRI backend listens
    #: the emulated KRC's own UDP port (0 = any free one); the sim profile gives the robot's backend
    #: the same number as its krc_address, so the robot accepts measurements from this KRC only
    krc_port: Annotated[int, msgspec.Meta(ge=0, le=65535)] = 0
    pacing: Literal["realtime", "lockstep"] = "realtime"
    answer_window: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.7  # of the period
    #: publish the ground truth every N emulator periods; None: every period, but at most
    #: :data:`GROUND_TRUTH_MAX_HZ` (every 5th period at 1 ms, see :meth:`ground_truth_stride`)
    ground_truth_every: Annotated[int, msgspec.Meta(ge=1)] | None = None
    scenario: str | None = None  # shortcut for emulator.scenario (hal/sim/scenarios/<name>.toml)
    #: "immediate": the scenario's times are KRC times (it runs from the emulator's start);
    #: "on_request": the virtual human waits until the scenario queryable is asked to start it
    #: (the launcher's readiness barrier does), its times then count from that moment's KRC time
    scenario_start: Literal["immediate", "on_request"] = "immediate"
    emulator: dict[str, Any] = msgspec.field(default_factory=dict)  # EmulatorConfig fields
    #: protocol "sunrise": the emulated robot application (SunriseAppConfig fields: command_mode,
    #: joint_stiffness, joint_damping, start_hold_s, ...)
    sunrise: dict[str, Any] = msgspec.field(default_factory=dict)

    def ground_truth_stride(self, period_s: float) -> int:
        """Emulator periods [-] between two ground-truth messages at sample period ``period_s`` [s]."""
        if self.ground_truth_every is not None:
            return self.ground_truth_every
        return max(1, math.ceil(1.0 / (GROUND_TRUTH_MAX_HZ * period_s) - 1e-9))

    def emulator_table(self, period_s: float, robot_params: str | None = None) -> dict[str, Any]:
        """The EmulatorConfig table: the profile's period and robot, this table's emulator keys."""
        emu = {"period_s": period_s, **self.emulator}
        if robot_params is not None:
            if emu.get("robot", robot_params) != robot_params:
                raise ValueError(f"emulator.robot {emu['robot']!r} differs from the profile's robot_params "
                                 f"{robot_params!r} (give the robot once, in [profile])")
            emu["robot"] = robot_params
        if self.scenario is not None:
            emu.setdefault("scenario", self.scenario)
        return emu

    def check(self, params: Any, period_s: float, where: str) -> None:
        from anycontact.common.config import ConfigError
        from anycontact.hal.sim.emulator import EmulatorConfig

        try:
            EmulatorConfig.from_dict(self.emulator_table(period_s, getattr(params, "name", None)))
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"{where}: emulator: {exc}") from None
        if self.protocol == "sunrise":
            from anycontact.hal.sim.sunrise_cabinet import SunriseAppConfig

            try:
                SunriseAppConfig.from_dict(self.sunrise)
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"{where}: sunrise: {exc}") from None
        elif self.sunrise:
            raise ConfigError(f"{where}: a [sunrise] table needs protocol = \"sunrise\"")
