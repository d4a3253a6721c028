"""The controller service's configuration (``[services.controller.config]``), typed.

- ``input``: ``"estimate"`` (the pipeline robot → estimator → controller: the
  :class:`ContactEstimate` carries the state it answers) or ``"state"`` (no estimator: the
  :class:`RobotState` directly);
- ``law``: which control law runs (``contact`` = the paper's controller, ``joint_damping``, or a
  law another package installs, see :mod:`anycontact.common.control.law`);
- ``[laws.<name>]``: each law's own table (e.g. ``[services.controller.config.laws.contact]``
  ``mode = "impedance"``); only installed laws may appear, the selected one is checked against
  its type;
- ``[safety]``: the safety layer every law's torque passes
  (:class:`~anycontact.common.control.safety.SafetyConfig`);
- ``model_rotor_inertia``: add the torque loop's apparent rotor inertia to M (default true, see
  :func:`anycontact.common.control.stage.apparent_rotor_inertia`).
"""

from __future__ import annotations

from typing import Any, Literal

import msgspec

from anycontact.common.config import ConfigError, ConfigStruct
from anycontact.common.control.gains import SafetyConfig


class ControllerServiceConfig(ConfigStruct):
    input: Literal["state", "estimate"] = "state"
    law: str = "joint_damping"
    laws: dict[str, dict[str, Any]] = msgspec.field(default_factory=dict)
    safety: SafetyConfig = msgspec.field(default_factory=SafetyConfig)
    model_rotor_inertia: bool = True

    def law_table(self) -> dict[str, Any]:
        return dict(self.laws.get(self.law, {}))

    def check(self, params: Any, period_s: float, where: str) -> None:
        from anycontact.common.control.law import law_config, law_specs

        installed = law_specs()
        for name in [self.law, *self.laws]:
            if name not in installed:
                raise ConfigError(f"{where}: law {name!r} is not installed; installed: {sorted(installed)}")
        sub = f"{where[:-1]}.laws.{self.law}]" if where.endswith("]") else f"{where} laws.{self.law}"
        law_config(self.law, self.law_table(), sub)
