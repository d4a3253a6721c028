"""The container's configuration (``[services.<container>.config]``), typed. The launcher writes it
when a profile composes services (``[profile] compose = [...]``); it is rarely written by hand."""

from __future__ import annotations

from typing import Any

import msgspec

from anycontact.common.config import ConfigError, ConfigStruct


class ContainerConfig(ConfigStruct):
    #: the services this process hosts, in start order (each keeps its own profile table)
    members: list[str] = msgspec.field(default_factory=list)
    #: the member whose loop runs on the process's main thread (the robot: it is the clock)
    main: str = "robot"
    #: the CPU set of the main member's loop thread (its own ``cpus``): that thread alone is pinned,
    #: so the robot's loop shares the emulated KRC's CPU as in its own process, while the Zenoh
    #: threads that run the other members' callbacks stay free (None: not pinned)
    main_cpus: list[int] | None = None

    def check(self, params: Any, period_s: float, where: str) -> None:
        if not self.members:
            raise ConfigError(f"{where}: members: at least one service")
        if self.main not in self.members:
            raise ConfigError(f"{where}: main: {self.main!r} is not one of the members {self.members}")
        if len(set(self.members)) != len(self.members):
            raise ConfigError(f"{where}: members: listed twice in {self.members}")
