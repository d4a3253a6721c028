"""Deploy profiles: which services run, how, and with which (typed) configuration tables.

Layout of ``deploy/profiles/<name>.toml``::

    [profile]
    name = "sim"
    robot = "lwr4-sim"          # robot instance name (topics: anycontact/<robot>/...)
    robot_params = "lwr4"       # common/robots/<robot_params>.toml
    period_s = 0.005            # FRI sample period the stack is configured for [s], 0.001..0.1
    run_dir = ".run/sim"        # logs, pid files, the resolved profile (relative: the work root, common/paths.py)

    [zenoh]
    router = "tcp/127.0.0.1:0"  # the launcher's hub endpoint; port 0 = pick a free one
    # mode / connect / listen / multicast_scouting / gossip / config_file / extra: ZenohSettings

    [services.<name>]           # fields of ServiceSpec below
    module = "anycontact.services.robot"   # a package or module with run(ctx) -> int
    after = ["sim_bridge"]
    rt_priority = 80
    [services.<name>.config]    # the service's own typed configuration (its ``config_type()``)
    ...

Every table is typed (:mod:`anycontact.common.config`). A service package declares its
configuration type with a function ``config_type()`` (kept light: importing the package must not
import Zenoh, Pinocchio or MuJoCo), so the launcher validates every service's table before it
starts anything (:func:`check_service_configs`); a service reads its typed configuration with
:meth:`anycontact.services.runtime.ServiceContext.typed_config`.

A profile can be given as a path or a name (``sim`` -> ``deploy/profiles/sim.toml``). The launcher
writes the profile it actually runs (ports resolved) as JSON into ``run_dir``; services load that.
"""

from __future__ import annotations

import importlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec

from anycontact.common.compat import tomllib
from anycontact.common.config import (
    ConfigError,
    ConfigStruct,
    NonNegFloat,
    NonNegInt,
    PosFloat,
    convert_config,
    to_builtins,
)
from anycontact.common.paths import PROFILES_DIR, WORK_ROOT, named_file, run_path
from anycontact.common.topics import check_segment
from anycontact.common.zenoh_session import ZenohSettings

RESTART_POLICIES = ("always", "on-failure", "never")

#: FRI's sample period range [s] (the KRC's friOpen accepts 1..100 ms)
PERIOD_MIN_S, PERIOD_MAX_S = 0.001, 0.1

class ProfileSection(ConfigStruct):
    """The ``[profile]`` table."""

    name: str
    robot: str  # robot instance name (a key segment)
    robot_params: str = "lwr4"  # common/robots/<robot_params>.toml
    period_s: Annotated[float, msgspec.Meta(ge=PERIOD_MIN_S, le=PERIOD_MAX_S)] = 0.005  # [s]
    run_dir: str | None = None  # default .run/<name>; relative to paths.WORK_ROOT
    source: str = ""  # the file the profile came from (set by the loader)
    #: services to run together in one process (the composed deployment, see
    #: anycontact.services.container), e.g. ["robot", "estimator", "controller"]; [] = one each
    compose: list[str] = msgspec.field(default_factory=list)


def cpu_latency_request_us(cpu_latency_us: int | None, rt_priority: int | None) -> int | None:
    """The PM QoS wake-up latency [µs] a service with these settings asks for, or None (no request):
    ``cpu_latency_us`` None means 0 for a real-time service (``rt_priority`` set), else none; < 0 never."""
    if cpu_latency_us is None:
        return 0 if rt_priority else None
    return None if cpu_latency_us < 0 else int(cpu_latency_us)


class ServiceSpec(ConfigStruct):
    """One ``[services.<name>]`` table: how the launcher runs a service."""

    module: str  # package/module with run(ctx) -> int (and optionally config_type())
    name: str = ""  # the table's name (set by the loader)
    restart: Literal["always", "on-failure", "never"] = "on-failure"
    max_restarts: NonNegInt = 5
    restart_delay_s: NonNegFloat = 0.5  # [s]
    start_timeout_s: PosFloat = 60.0  # [s] imports (Pinocchio, MuJoCo) are slow on a loaded machine
    stop_timeout_s: PosFloat = 5.0  # [s] SIGTERM -> SIGKILL
    after: list[str] = msgspec.field(default_factory=list)  # start after these are alive
    cpus: list[NonNegInt] | None = None  # CPU affinity
    rt_priority: Annotated[int, msgspec.Meta(ge=1, le=99)] | None = None  # SCHED_FIFO when permitted
    cpu_latency_us: int | None = None  # None: 0 when rt_priority is set, else no request; < 0: never
    enabled: bool = True
    liveliness: bool = True  # the launcher waits for its token (False: a process that only runs)
    #: optional dependencies (importable modules): while one is missing the service is skipped, loudly
    requires: list[str] = msgspec.field(default_factory=list)
    stop_first: bool = False  # stopped before the others (the robot: leaves command mode first)
    #: stopped after every other service (the recorder: it records the others' stop, then writes
    #: its queue with the machine to itself; give it a ``stop_timeout_s`` long enough to drain)
    stop_last: bool = False
    config: dict[str, Any] = msgspec.field(default_factory=dict)  # the service's table, see config_type()

    def to_dict(self) -> dict[str, Any]:
        d = to_builtins(self)
        d.pop("name", None)
        return d

    @property
    def cpu_latency_request_us(self) -> int | None:
        """The PM QoS wake-up latency this service asks for [µs], or None (no request)."""
        return cpu_latency_request_us(self.cpu_latency_us, self.rt_priority)


@dataclass
class Profile:
    name: str
    robot: str
    robot_params: str = "lwr4"
    period_s: float = 0.005
    run_dir: Path = field(default_factory=lambda: WORK_ROOT / ".run")
    router: str = "tcp/127.0.0.1:0"
    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    services: dict[str, ServiceSpec] = field(default_factory=dict)
    source: str = ""
    #: the composed services (run inside :data:`CONTAINER`), [] = every service its own process
    compose: list[str] = field(default_factory=list)

    def process_of(self, name: str) -> str:
        """The service that runs ``name``'s process: the container for a composed service."""
        return CONTAINER if name in self.compose else name

    def service(self, name: str) -> ServiceSpec:
        if name not in self.services:
            raise ConfigError(f"profile {self.name!r} has no service {name!r} (has {sorted(self.services)})")
        return self.services[name]

    def where(self, service: str | None = None, sub: str = "config") -> str:
        """``<file> [services.<name>.<sub>]`` for error messages."""
        table = f"[services.{service}.{sub}]" if service else "[profile]"
        return f"{self.source or self.name} {table}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "profile": {
                "name": self.name,
                "robot": self.robot,
                "robot_params": self.robot_params,
                "period_s": self.period_s,
                "run_dir": str(self.run_dir),
                "source": self.source,
                "compose": list(self.compose),
            },
            "zenoh": {"router": self.router, **self.zenoh.to_dict()},
            "services": {n: s.to_dict() for n, s in self.services.items()},
        }

    def save_json(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1))
        tmp.replace(path)
        return path


def parse_profile(raw: dict[str, Any], source: str = "") -> Profile:
    """Build and validate a :class:`Profile` from a parsed TOML/JSON document."""
    where = source or "profile"
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: not a table")
    # [security], [hosts], [systemd]: the secure/multi-host deployment sections (anycontact.security)
    unknown = sorted(set(raw) - {"profile", "zenoh", "services", "security", "hosts", "systemd"})
    if unknown:
        raise ConfigError(f"{where}: unknown top-level table(s) {unknown}")
    if "profile" not in raw:
        raise ConfigError(f"{where}: missing [profile] table")
    p = convert_config(ProfileSection, raw["profile"], f"{where} [profile]")
    try:
        check_segment(p.robot)
    except ValueError as exc:
        raise ConfigError(f"{where} [profile]: robot: {exc}") from None
    z = dict(raw.get("zenoh", {}))
    router = z.pop("router", "tcp/127.0.0.1:0")
    try:
        zenoh_settings = ZenohSettings.from_dict(z)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where} [zenoh]: {exc}") from None
    services: dict[str, ServiceSpec] = {}
    for name, table in dict(raw.get("services", {})).items():
        try:
            check_segment(name)
        except ValueError as exc:
            raise ConfigError(f"{where} [services.{name}]: {exc}") from None
        spec = convert_config(ServiceSpec, table, f"{where} [services.{name}]")
        spec.name = name
        services[name] = spec
    run_dir = run_path(p.run_dir or f".run/{p.name}")
    prof = Profile(
        name=p.name, robot=p.robot, robot_params=p.robot_params, period_s=float(p.period_s), run_dir=run_dir,
        router=router, zenoh=zenoh_settings, services=services, source=source or p.source,
    )
    if p.compose:
        compose_services(prof, p.compose)
    for s in prof.services.values():
        for dep in s.after:
            if dep not in prof.services:
                raise ConfigError(f"{where} [services.{s.name}]: after: unknown service {dep!r}")
    return prof


#: the name of the composed process's service (a profile's ``compose`` list runs inside it)
CONTAINER = "composed"
CONTAINER_MODULE = "anycontact.services.container"
#: the services a composed deployment usually puts in one process: the control chain
COMPOSED_CHAIN = ("robot", "estimator", "controller")


def compose_services(prof: Profile, members: list[str]) -> None:
    """Run ``members`` (in this order: the robot last) as one process: adds the container service
    ``composed`` built from the members' specs (highest ``rt_priority``; the union of their CPU sets
    if every member has one, else none, with the main member's loop thread on its own; the union
    of their outside dependencies, the robot's restart policy) unless the profile defines it; the
    members keep their own tables and are no longer started as processes of their own."""
    where = f"{prof.source or prof.name} [profile] compose"
    unknown = [m for m in members if m not in prof.services]
    if unknown:
        raise ConfigError(f"{where}: unknown service(s) {unknown}")
    if len(set(members)) != len(members):
        raise ConfigError(f"{where}: a service is listed twice in {members}")
    specs = [prof.services[m] for m in members]
    main = "robot" if "robot" in members else members[0]
    order = [m for m in members if m != main] + [main]  # the clock's subscribers exist first
    prof.compose = list(members)
    if CONTAINER in prof.services:
        return
    prios = [s.rt_priority for s in specs if s.rt_priority]
    # the process is pinned only where every member is (a member with no CPU set may run anywhere);
    # the main member's loop thread keeps its own CPU set (the container pins that thread alone)
    pinned = all(s.cpus for s in specs)
    cpus = sorted({c for s in specs for c in s.cpus}) if pinned else None
    lead = prof.services[main]
    after = []
    for s in specs:
        after += [d for d in s.after if d not in members and d not in after]
    prof.services[CONTAINER] = ServiceSpec(
        module=CONTAINER_MODULE, name=CONTAINER, restart=lead.restart, max_restarts=lead.max_restarts,
        restart_delay_s=lead.restart_delay_s, start_timeout_s=max(s.start_timeout_s for s in specs),
        stop_timeout_s=max(s.stop_timeout_s for s in specs), after=after, cpus=cpus,
        rt_priority=max(prios) if prios else None, stop_first=any(s.stop_first for s in specs),
        stop_last=all(s.stop_last for s in specs),
        config={"members": order, "main": main, "main_cpus": list(lead.cpus) if lead.cpus else None},
    )


def resolve_profile_path(name_or_path: str | Path) -> Path:
    path = named_file(name_or_path, PROFILES_DIR, suffixes=(".toml", ".json"))
    if path is not None:
        return path
    raise ConfigError(f"no profile {name_or_path!r} (not a file, not in {PROFILES_DIR}; "
                      f"profiles: {', '.join(profile_names())})")


def profile_names() -> list[str]:
    """The shipped profiles (``deploy/profiles/*.toml``)."""
    return sorted(p.stem for p in PROFILES_DIR.glob("*.toml"))


def load_profile(name_or_path: str | Path) -> Profile:
    """Load a profile by name (``deploy/profiles/<name>.toml``) or path (``.toml`` or ``.json``)."""
    path = resolve_profile_path(name_or_path)
    try:
        if path.suffix == ".json":
            raw = json.loads(path.read_text())
        else:
            with open(path, "rb") as f:
                raw = tomllib.load(f)
    except (OSError, ValueError) as exc:  # tomllib.TOMLDecodeError and JSONDecodeError are ValueErrors
        raise ConfigError(f"{path}: {exc}") from None
    return parse_profile(raw, source=str(raw.get("profile", {}).get("source") or path))


# --------------------------------------------------------------------------- service tables

def service_config_type(spec: ServiceSpec) -> type[msgspec.Struct] | None:
    """The configuration type a service declares (``config_type()`` of its module), or None.

    Importing the module must be light; a module that cannot be imported raises ConfigError (a
    service that fails to import fails the launch: never a silent skip)."""
    try:
        module = importlib.import_module(spec.module)
    except ImportError as exc:
        raise ConfigError(f"[services.{spec.name}] module {spec.module!r} cannot be imported: {exc}") from None
    fn = getattr(module, "config_type", None)
    return fn() if callable(fn) else None


def service_config(profile: Profile, name: str, params: Any = None) -> Any:
    """The typed configuration of service ``name`` (checked against the robot when the type has
    ``check(params, period_s, where)``); the raw dict when the service declares no type."""
    spec = profile.service(name)
    cls = service_config_type(spec)
    if cls is None:
        return dict(spec.config)
    where = profile.where(name)
    cfg = convert_config(cls, spec.config, where)
    check = getattr(cfg, "check", None)
    if callable(check):
        if params is None:
            from anycontact.common.robot_params import load_robot_params

            params = load_robot_params(profile.robot_params)
        check(params, profile.period_s, where)
    return cfg


def check_service_configs(profile: Profile, names: list[str] | None = None) -> list[str]:
    """Validate every (enabled) service's table before anything starts; returns the services
    skipped because a *declared* optional dependency (``requires``) is missing. Raises
    :class:`ConfigError` on the first bad table or non-importable service module."""
    skipped = []
    params = None
    for name in names if names is not None else list(profile.services):
        spec = profile.services[name]
        if not spec.enabled:
            continue
        missing = [mod for mod in spec.requires if not importable(mod)]
        if missing:
            skipped.append(name)
            continue
        if params is None:
            from anycontact.common.robot_params import load_robot_params

            try:
                params = load_robot_params(profile.robot_params)
            except (OSError, KeyError, ValueError) as exc:
                raise ConfigError(f"{profile.where()}: robot_params {profile.robot_params!r}: {exc}") from None
        service_config(profile, name, params)
    return skipped


def importable(module: str) -> bool:
    """True when ``module`` can be found (without importing it)."""
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False
