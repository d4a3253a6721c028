"""Choose the robot backend by configuration only: ``make_backend({"kind": "sim" | "fri", ...})``.

* ``{"kind": "sim", ...}`` -> :class:`anycontact.hal.sim.backend.SimBackend` (the emulator in this process);
  the other keys are :meth:`SimBackend.from_config`'s (``pacing``, ``answer_latency_s`` and the
  :class:`anycontact.hal.sim.emulator.EmulatorConfig` fields, flat or in an ``emulator`` table); ``realtime``
  (bool) is accepted as an alias of ``pacing``.
* ``{"kind": "fri", "bind": "0.0.0.0", "port": 49938, ...}`` -> :class:`anycontact.hal.fri.remote.FriRemoteBackend`
  (UDP, the real KRC or ``anycontact emulator``); keys: see :data:`FRI_KEYS`. ``krc_address``
  may be ``"host"``, ``"host:port"`` or ``[host, port]`` (MSRs from elsewhere are dropped).
* ``{"kind": "sunrise", "bind": "0.0.0.0", "port": 30200, ...}`` ->
  :class:`anycontact.hal.sunrise.backend.SunriseBackend` (a KUKA LBR iiwa / Med over Sunrise FRI); keys:
  :data:`SUNRISE_KEYS`; ``controller_address`` is the cabinet's IP (datagrams from elsewhere are dropped).

Nothing else in the stack depends on which one it gets. Unknown kinds and keys are errors.
"""

from __future__ import annotations

from collections.abc import Mapping

from anycontact.hal.interface import RobotBackend

#: accepted keys of a ``fri`` backend configuration (the FriRemoteBackend constructor arguments)
FRI_KEYS = ("bind", "port", "disconnect_periods", "period_s", "cpu", "rt_priority", "krc_address")
#: accepted keys of a ``sunrise`` backend configuration (the SunriseBackend constructor arguments)
SUNRISE_KEYS = ("bind", "port", "period_s", "disconnect_periods", "controller_address")
KINDS = ("sim", "fri", "sunrise")


class BackendConfigError(ValueError):
    """The backend configuration names an unknown kind or contains unknown keys."""


def _with_period(config: Mapping[str, object], period_s: float | None, robot: str | None = None) -> dict:
    """``config`` with the deployment's sample period (and, for the in-process emulator, the deployment's
    robot parameter file ``robot``) filled in where the backend needs it."""
    d = dict(config)
    if robot is not None and d.get("kind") == "sim":
        emu = d.get("emulator")
        table = dict(emu) if isinstance(emu, Mapping) else d
        if table.get("robot", robot) != robot:
            raise BackendConfigError(f"backend 'sim': robot {table['robot']!r} differs from the deployment's "
                                     f"robot_params {robot!r} (give the robot once, in [profile])")
        table["robot"] = robot
        if isinstance(emu, Mapping):
            d["emulator"] = table
    if period_s is None:
        return d
    if d.get("kind") == "sim":
        emu = d.get("emulator")
        if isinstance(emu, Mapping):
            d["emulator"] = {"period_s": period_s, **emu}
        else:
            d.setdefault("period_s", period_s)
    else:
        d.setdefault("period_s", period_s)
    return d


def check_backend_config(config: Mapping[str, object], period_s: float | None = None,
                         robot: str | None = None) -> None:
    """Validate a backend table without building anything (no socket, no MuJoCo model):
    raises :class:`BackendConfigError` naming the bad key."""
    d = _with_period(config, period_s, robot)
    kind = d.pop("kind", None)
    if kind == "sim":
        from anycontact.hal.sim.emulator import EmulatorConfig

        d.pop("realtime", None)
        d.pop("answer_latency_s", None)
        pacing = d.pop("pacing", "lockstep")
        if pacing not in ("lockstep", "realtime"):
            raise BackendConfigError(f"backend 'sim': pacing must be 'lockstep' or 'realtime', not {pacing!r}")
        start = d.pop("scenario_start", "immediate")
        if start not in ("immediate", "on_request"):
            raise BackendConfigError(f"backend 'sim': scenario_start must be 'immediate' or 'on_request', "
                                     f"not {start!r}")
        emu = d.pop("emulator", None)
        if emu is not None and d:
            raise BackendConfigError(f"backend 'sim': keys {sorted(d)} next to an [emulator] table")
        try:
            EmulatorConfig.from_dict(dict(emu) if emu is not None else d)
        except (TypeError, ValueError) as exc:
            raise BackendConfigError(f"backend 'sim': {exc}") from None
    elif kind in ("fri", "sunrise"):
        keys, default_port = (FRI_KEYS, 49938) if kind == "fri" else (SUNRISE_KEYS, 30200)
        unknown = sorted(set(d) - set(keys))
        if unknown:
            raise BackendConfigError(f"backend {kind!r}: unknown keys {unknown}; accepted: {list(keys)}")
        port = d.get("port", default_port)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise BackendConfigError(f"backend {kind!r}: port must be an integer 0..65535, got {port!r}")
    else:
        raise BackendConfigError(f"unknown backend kind {kind!r}; expected one of {list(KINDS)}")


def make_backend(config: Mapping[str, object], period_s: float | None = None, robot: str | None = None) -> RobotBackend:
    """Build (not open) the backend described by ``config``; ``period_s`` is the deployment's
    sample period (filled in where the table does not give one), ``robot`` its robot parameter file
    (the in-process emulator's arm; a different ``robot`` in the table is an error)."""
    d = _with_period(config, period_s, robot)
    kind = d.pop("kind", None)
    if kind == "sim":
        from anycontact.hal.sim.backend import SimBackend

        if "realtime" in d:  # boolean alias used by the robot service's profiles
            pacing = "realtime" if d.pop("realtime") else "lockstep"
            if d.setdefault("pacing", pacing) != pacing:
                raise BackendConfigError("backend 'sim': 'realtime' and 'pacing' disagree")
        try:
            return SimBackend.from_config(d)
        except (TypeError, ValueError) as exc:
            raise BackendConfigError(f"backend 'sim': {exc}") from exc
    if kind == "fri":
        from anycontact.hal.fri.remote import FriRemoteBackend

        unknown = sorted(set(d) - set(FRI_KEYS))
        if unknown:
            raise BackendConfigError(f"backend 'fri': unknown keys {unknown}; accepted: {list(FRI_KEYS)}")
        kw = dict(d)
        bind = str(kw.pop("bind", "0.0.0.0"))
        port = int(kw.pop("port", 49938))  # type: ignore[arg-type]
        return FriRemoteBackend(bind, port, **kw)  # type: ignore[arg-type]
    if kind == "sunrise":
        from anycontact.hal.sunrise.backend import SunriseBackend

        check_backend_config({"kind": kind, **d})
        limit = None
        if robot is not None:
            from anycontact.common.robot_params import load_robot_params

            limit = load_robot_params(robot).tau_max
        return SunriseBackend(**d, torque_limit=limit)  # type: ignore[arg-type]
    raise BackendConfigError(f"unknown backend kind {kind!r}; expected one of {list(KINDS)}")
