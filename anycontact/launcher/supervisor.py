"""The launcher: start a profile's services as OS processes, watch them, restart them, stop them.

- Resolves the profile (a free port for the Zenoh hub when ``router`` ends in ``:0``, free UDP
  ports for config values ``"$free_udp_port:<name>"``), writes it as
  ``<run_dir>/profile.json`` (what every service loads) and ``<run_dir>/launcher.pid``.
- Opens the Zenoh hub (a ``router`` session on the loopback endpoint) and watches every
  service's liveliness token ``anycontact/<robot>/<service>/alive``.
- Starts services in dependency order (``after``), each as ``python -m anycontact.services.run_service
  <name> --config <run_dir>/profile.json`` in its own process group (``start_new_session``) with
  ``PYTHONPATH`` = project root, its log in ``<run_dir>/logs/<name>.log``, and
  ``PR_SET_PDEATHSIG`` (the child gets SIGTERM if the launcher dies). It waits until each is
  alive (its token appears) before starting the ones that depend on it.
- Before anything starts, every service's configuration table is checked against its declared
  type (:func:`anycontact.common.profile.check_service_configs`): a bad key, value or a service
  module that cannot be imported stops the launch with the file, table and key named. Only a
  service whose *declared* optional dependency (``requires``) is missing is skipped, and the
  launcher says so loudly; a child that exits 3 (its module cannot be imported) has failed.
- Readiness barrier (:meth:`Launcher.wait_ready`): alive is not ready. Every service of the
  profile that runs here (a composed process: each of its members) publishes a ServiceStatus with
  the counter ``ready`` (:meth:`anycontact.services.runtime.Service.is_ready`: perception once it
  locates, the recorder once its file is written, the others once they run); the barrier holds
  until the latest status of every one of them says ready at the same time and — when the
  profile closes the control loop (robot and its command producer) — the robot has been in torque
  command mode for :data:`LOOP_CLOSED_CYCLES` cycles in a row. Then
  :meth:`Launcher.start_scenario` starts the virtual human's scenario (the sim bridge's
  ``scenario_start = "on_request"``): nothing of the experiment happens before everything that
  observes it is ready.
- Supervises: a process that exits is restarted per its policy (``always`` / ``on-failure`` /
  ``never``) up to ``max_restarts`` times, after ``restart_delay_s``.
- Stops the ``stop_first`` services (the robot: it takes the KRC out of command mode while the
  controller still answers), then the others in reverse start order, the ``stop_last`` ones (the
  recorder: it drains its queue once nothing feeds it) at the end: SIGTERM to the process group,
  SIGKILL after ``stop_timeout_s``; nothing is left behind.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from anycontact.common import messages as m
from anycontact.common import rt
from anycontact.common.fabric_auth import FabricAuth, FabricKeyError, key_path, new_run_key
from anycontact.common.fabric_watch import AliveSet
from anycontact.common.paths import WORK_ROOT, child_cwd
from anycontact.common.profile import CONTAINER, Profile, ServiceSpec, check_service_configs, importable
from anycontact.common.topics import LAUNCHER, Topics
from anycontact.common.zenoh_session import ZenohSession, ZenohSettings, peer_settings, router_settings
from anycontact.launcher.pidfile import PID_FILE_NAME, PidFile

log = logging.getLogger("anycontact.launcher")

EXIT_CONFIG = 2  # the child's configuration error (run_service)
EXIT_NOT_RUNNABLE = 3  # the child's module cannot be imported (run_service)
#: consecutive commanding cycles (robot in torque mode, the producer's commands used) that make the
#: loop count as closed for the readiness barrier: 0.1 s at 5 ms
LOOP_CLOSED_CYCLES = 20
#: [s] default bound of the readiness barrier (a slow host importing MuJoCo/Pinocchio, EGL start)
READY_TIMEOUT_S = 180.0
#: [s] how long the scenario's start query may take (the sim bridge answers once it is installed)
SCENARIO_QUERY_TIMEOUT_S = 10.0
#: SCHED_FIFO priority of the hub's router threads when the services are its clients (routed
#: fabric: secure profiles); below the robot (80), like deploy/systemd's router unit
HUB_RT_PRIORITY = 70
#: below this sample period [s] the launcher warns when the control chain is not composed: at 1 ms
#: the three-process chain's end-to-end p50 (524 µs) was at its 0.55 T deadline (27 % misses, 14
#: command-mode losses in 20 s of `bench loop --configs chain`), composed 5 misses in 20 000
FAST_PERIOD_S = 0.002


def fast_period_warning(profile: Any, started: Iterable[str]) -> str | None:
    """The launcher's warning when ``profile`` runs below :data:`FAST_PERIOD_S` with the estimator or
    the controller among the ``started`` services as processes of their own (not composed)."""
    separate = {"estimator", "controller"} & (set(started) - set(profile.compose))
    if profile.period_s >= FAST_PERIOD_S or not separate:
        return None
    return (f"WARNING: period {profile.period_s * 1e3:g} ms with {', '.join(sorted(separate))} in processes of their "
            "own: the chain's Zenoh hops take most of the deadline (at 1 ms on a 2-core host: 27 % misses); "
            "--composed runs robot, estimator and controller in one process (README: the composed deployment)")


def free_tcp_port() -> int:
    """A TCP port free on loopback now (bind to port 0, read what the kernel chose)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_udp_port() -> int:
    """A UDP port free on loopback now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def resolve_router(endpoint: str) -> str:
    """``tcp/127.0.0.1:0`` -> ``tcp/127.0.0.1:<free port>``."""
    if endpoint.endswith(":0"):
        return endpoint[:-1] + str(free_tcp_port())
    return endpoint


FREE_PORT_PREFIX = "$free_udp_port:"


def resolve_free_ports(obj: Any, chosen: dict[str, int] | None = None) -> Any:
    """Replace every string ``"$free_udp_port:<name>"`` in a config tree by a free UDP port on
    loopback, the same number for the same name (e.g. the FRI port the sim bridge sends to and
    the robot's backend binds)."""
    chosen = {} if chosen is None else chosen
    if isinstance(obj, dict):
        return {k: resolve_free_ports(v, chosen) for k, v in obj.items()}
    if isinstance(obj, list):
        return [resolve_free_ports(v, chosen) for v in obj]
    if isinstance(obj, str) and obj.startswith(FREE_PORT_PREFIX):
        name = obj[len(FREE_PORT_PREFIX):]
        if name not in chosen:
            chosen[name] = free_udp_port()
        return chosen[name]
    return obj


class LaunchError(RuntimeError):
    """The profile cannot be started here (e.g. no certificates yet), with what to do."""


def _deployment_of(profile: Profile) -> Any:
    """The secure/multi-host sections of the profile's TOML source (None if it has no [security])."""
    src = Path(profile.source) if profile.source else None
    if src is None or src.suffix != ".toml" or not src.exists():
        return None
    from anycontact.common.compat import tomllib
    from anycontact.security.deployment import parse_deployment

    raw = tomllib.loads(src.read_text())
    if "security" not in raw:
        return None
    dep = parse_deployment(raw, source=src)
    dep.robot = profile.robot  # --robot overrides: the access control must name the robot that runs
    return dep


def start_order(services: dict[str, ServiceSpec], process_of=lambda name: name) -> list[str]:
    """Topological order over ``after`` (stable w.r.t. the profile order); raises on a cycle.
    ``process_of`` maps a dependency to the service whose process runs it (a composed service's
    dependents wait for its container)."""
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(n: str, path: tuple[str, ...]) -> None:
        if state.get(n) == 2:
            return
        if state.get(n) == 1:
            raise ValueError(f"services start after each other in a cycle: {' -> '.join((*path, n))}")
        state[n] = 1
        for d in services[n].after:
            d = process_of(d)
            if d == n:
                continue
            visit(d, (*path, n))
        state[n] = 2
        order.append(n)

    for n in services:
        visit(n, ())
    return order


@dataclass
class Proc:
    spec: ServiceSpec
    popen: subprocess.Popen | None = None
    log_file: IO[bytes] | None = None
    starts: int = 0
    restarts: int = 0
    state: str = "pending"  # pending, skipped, starting, alive, exited, failed, stopped
    reason: str = ""
    exit_codes: list[int] = field(default_factory=list)
    next_start: float = 0.0

    @property
    def pid(self) -> int | None:
        return self.popen.pid if self.popen else None

    def running(self) -> bool:
        return self.popen is not None and self.popen.poll() is None


@dataclass
class Readiness:
    """What the readiness barrier found: ``ok`` when everything was ready at once after ``waited_s``
    [s]; otherwise ``waiting`` names what was not ready and why (service name or ``loop``)."""

    ok: bool
    waited_s: float
    waiting: dict[str, str]

    def describe(self) -> str:
        return ", ".join(f"{n} ({why})" for n, why in self.waiting.items()) or "nothing"


class LoopWatch:
    """Counts the robot's consecutive commanding cycles from its timing stream (the loop is closed
    when the robot is in torque mode and uses its producer's commands)."""

    def __init__(self) -> None:
        self.decoder = m.Decoder(m.CycleTiming)
        self.run = 0  # consecutive commanding cycles with the command used
        self.cycles = 0

    def on_sample(self, sample: Any) -> None:
        t = self.decoder.decode_sample(sample)
        if t is None:
            return
        self.cycles += 1
        self.run = self.run + 1 if (t.commanding and t.deadline_met) else 0



def stop_order(procs: dict[str, Proc]) -> list[str]:
    """The order :meth:`Launcher.shutdown` stops services in: ``stop_first`` ones, the rest in
    reverse start order, ``stop_last`` ones at the end (each group in reverse start order)."""
    names = list(reversed(procs))
    first = [n for n in names if procs[n].spec.stop_first]
    last = [n for n in names if procs[n].spec.stop_last and n not in first]
    return first + [n for n in names if n not in first and n not in last] + last

class Launcher:
    """Starts and supervises the services of one profile (or of one host of a multi-host profile).

    ``remote``: services of the profile that run elsewhere (other hosts): never started here; a
    local service that starts ``after`` one of them waits for its liveliness token instead.
    ``hub``: open the profile's router here (True: single host, or the host with ``router = true``)
    or join the fabric as a client of the profile's router (False: the other hosts).
    """

    def __init__(self, profile: Profile, only: list[str] | None = None, quiet: bool = False,
                 remote: set[str] | None = None, hub: bool = True) -> None:
        self.profile = profile
        self.remote = set(remote or ())
        self.hub = hub
        self.topics = Topics(profile.robot)
        self.quiet = quiet
        self.run_dir = Path(profile.run_dir)
        self.log_dir = self.run_dir / "logs"
        self.profile_path = self.run_dir / "profile.json"
        self.pid_path = self.run_dir / PID_FILE_NAME
        self._pidfile = PidFile(self.run_dir, profile.name)
        # composed services run inside the container's process, not as processes of their own
        names = [n for n in start_order(profile.services, profile.process_of)
                 if profile.services[n].enabled and n not in profile.compose]
        if only:
            unknown = set(only) - set(profile.services)
            if unknown:
                raise ValueError(f"--only: unknown services {sorted(unknown)}")
            wanted = {profile.process_of(o) for o in only}
            names = [n for n in names if n in wanted]
        self.procs: dict[str, Proc] = {n: Proc(profile.services[n]) for n in names}
        self.alive = AliveSet()  # the services whose liveliness token is up
        self.statuses: dict[str, m.ServiceStatus] = {}  # latest ServiceStatus per service name
        self._status_decoder = m.Decoder(m.ServiceStatus)
        self.scenario: dict[str, Any] | None = None  # the sim bridge's answer when it started the scenario
        self.zs: ZenohSession | None = None
        self.stop = threading.Event()
        self._stopped = False

    # ---------------------------------------------------------------- output
    def say(self, text: str) -> None:
        log.info(text)
        if not self.quiet:
            print(f"[launcher] {text}", flush=True)

    # ---------------------------------------------------------------- liveliness
    def wait_alive(self, name: str, timeout_s: float, proc: Proc | None = None) -> bool:
        """``name`` alive within ``timeout_s`` [s]; False early when ``proc`` exits or on stop."""
        return self.alive.wait(name, timeout_s,
                               lambda: self.stop.is_set() or (proc is not None and not proc.running()))

    def _on_status(self, sample: Any) -> None:
        st = self._status_decoder.decode_sample(sample)
        if st is not None:
            self.statuses[st.name] = st  # one dict assignment: atomic for the reader

    # ---------------------------------------------------------------- readiness
    def barrier_services(self) -> list[str]:
        """The services the readiness barrier waits for: every started service of this launcher
        that publishes a status (liveliness on; a composed process: its members)."""
        out: list[str] = []
        for name, p in self.procs.items():
            if p.state in ("skipped", "failed", "pending") or not p.spec.liveliness:
                continue
            if name == CONTAINER:
                out += [n for n in self.profile.compose if n in self.profile.services]
            else:
                out.append(name)
        return out

    def closes_loop(self) -> bool:
        """True when the robot and the producer whose commands it obeys run here."""
        names = set(self.barrier_services())
        robot = self.profile.services.get("robot")
        producer = str(robot.config.get("producer", "controller")) if robot is not None else ""
        return "robot" in names and (producer in names or producer in self.remote)

    def not_ready(self, loop: LoopWatch | None = None) -> dict[str, str]:
        """Per service that is not ready now: why ({} = every one is ready)."""
        out: dict[str, str] = {}
        for name in self.barrier_services():
            st = self.statuses.get(name)
            if name not in self.alive:
                out[name] = "not alive"
            elif st is None:
                out[name] = "no status yet"
            elif st.counters.get("ready", 0) != 1:
                out[name] = st.message or f"state {st.state}, not ready"
        if loop is not None and loop.run < LOOP_CLOSED_CYCLES:
            out["loop"] = ("no robot timing yet" if not loop.cycles
                           else "robot not commanding yet" if not loop.run
                           else f"{loop.run}/{LOOP_CLOSED_CYCLES} commanding cycles")
        return out

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S,
                   on_wait: Any = None) -> Readiness:
        """The readiness barrier (module docstring): block until every service is ready at once
        (and the loop is closed), supervising meanwhile. ``on_wait(waiting: dict, waited_s)`` is
        called about every 0.25 s while something is not ready (the progress line)."""
        assert self.zs is not None, "start() first"
        t0 = time.monotonic()
        loop = LoopWatch() if self.closes_loop() else None
        sub = self.zs.subscriber(self.topics.timing, loop.on_sample) if loop is not None else None
        try:
            while True:
                waiting = self.not_ready(loop)
                waited = time.monotonic() - t0
                if not waiting:
                    return Readiness(True, waited, {})
                if self.stop.is_set() or waited >= timeout_s:
                    return Readiness(False, waited, waiting)
                if on_wait is not None:
                    on_wait(waiting, waited)
                self.supervise_once()
                self.stop.wait(0.25)
        finally:
            if sub is not None:
                with contextlib.suppress(Exception):
                    sub.undeclare()

    def holds_scenario(self) -> bool:
        """True when the profile's emulator runs here and waits for the barrier's start: the sim
        bridge's, or the robot service's in-process one (backend ``scenario_start = "on_request"``)."""
        p = self.procs.get("sim_bridge")
        if p is not None and p.state not in ("skipped", "failed"):
            return p.spec.config.get("scenario_start") == "on_request"
        r = self.procs.get("robot")
        backend = r.spec.config.get("backend", {}) if r is not None else {}
        return (r is not None and r.state not in ("skipped", "failed") and backend.get("kind") == "sim"
                and backend.get("scenario_start") == "on_request")

    def query_scenario(self, start: bool = False) -> dict[str, Any]:
        """Ask the sim bridge's scenario queryable (status, or start); its JSON answer, or
        ``{"ok": False, "error": ...}`` when nobody answered."""
        import json

        assert self.zs is not None
        payload = json.dumps({"start": True} if start else {}).encode()
        try:
            for reply in self.zs.session.get(self.topics.scenario, payload=payload,
                                             timeout=SCENARIO_QUERY_TIMEOUT_S):
                r = reply.ok if reply.ok is not None else reply.err
                return json.loads(r.payload.to_bytes())
        except Exception as exc:
            return {"ok": False, "error": f"scenario query failed: {exc}"}
        return {"ok": False, "error": f"no answer from the sim bridge in {SCENARIO_QUERY_TIMEOUT_S:g} s"}

    def start_scenario(self) -> dict[str, Any]:
        """Start the virtual human's scenario (after the barrier); the sim bridge's answer (t0 =
        the KRC time [s] it started at, its contacts) is kept in ``self.scenario``."""
        reply = self.query_scenario(start=True)
        if reply.get("ok"):
            self.scenario = reply
        return reply

    # ---------------------------------------------------------------- processes
    def _child_env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["ANYCONTACT_HOME"] = str(WORK_ROOT)  # the children resolve run data where the launcher does
        env["ANYCONTACT_PDEATHSIG"] = "1"
        env.setdefault("MUJOCO_GL", "egl")
        env["PYTHONUNBUFFERED"] = "1"
        return env

    def _spawn(self, p: Proc) -> None:
        self.log_dir.mkdir(parents=True, exist_ok=True)
        if p.log_file is None:
            p.log_file = open(self.log_dir / f"{p.spec.name}.log", "ab")  # noqa: SIM115 - kept open
        p.log_file.write(f"\n===== start {p.starts + 1} at {time.strftime('%H:%M:%S')} =====\n".encode())
        p.log_file.flush()
        cmd = [sys.executable, "-m", "anycontact.services.run_service", p.spec.name, "--config", str(self.profile_path)]
        p.popen = subprocess.Popen(
            cmd, cwd=str(child_cwd()), env=self._child_env(), stdin=subprocess.DEVNULL,
            stdout=p.log_file, stderr=subprocess.STDOUT, start_new_session=True,
        )
        p.starts += 1
        p.state = "starting"

    def _skip_reason(self, spec: ServiceSpec) -> str:
        missing = [mod for mod in spec.requires if not importable(mod)]
        return f"its optional dependency {', '.join(missing)} is not installed" if missing else ""

    def fabric_settings(self) -> ZenohSettings:
        """How the launcher joins the fabric.

        Hub (single host, or the router's host): a router on ``[zenoh].router`` (secure profiles:
        on ``[security].router_listen``, with the router's JSON5 — TLS certificate, mTLS, access
        control — from ``config_file`` with ``{service}`` = ``router``, regenerated from the profile
        first). Otherwise a client of the profile's router with the ``launcher`` identity."""
        z = self.profile.zenoh
        if not z.config_file:
            return router_settings(self.profile.router) if self.hub else peer_settings(self.profile.router)
        if not self.hub:
            return z.for_identity(LAUNCHER)
        listen: list[str] = [self.profile.router]
        dep = _deployment_of(self.profile)
        if dep is not None:
            from anycontact.security.deployment import write_zenoh_configs

            missing = [p for p in (dep.certs_dir / "ca.pem", dep.certs_dir / "router.pem") if not p.exists()]
            if missing:
                raise LaunchError(f"missing {', '.join(map(str, missing))}: a new installation first runs "
                                  f"'anycontact certs init --profile {self.profile.source or self.profile.name}'")
            write_zenoh_configs(dep)  # router.json5 + client files, current with this profile
            listen = list(dep.router_listen)
        return router_settings(listen, z.config_file)

    def _await_remote(self, name: str, dep: str) -> bool:
        """``name`` starts after ``dep``, which runs on another host: wait for its token."""
        timeout = self.profile.services[dep].start_timeout_s
        if dep not in self.alive:
            self.say(f"{name}: waiting up to {timeout:g} s for {dep} (another host) to be alive")
        if self.wait_alive(dep, timeout):
            self.say(f"{dep} alive (another host)")
            return True
        return False

    def start_one(self, name: str) -> bool:
        p = self.procs[name]
        reason = self._skip_reason(p.spec)
        if reason:
            p.state, p.reason = "skipped", reason
            self.say(f"WARNING: {name} NOT STARTED: {reason} (declared in its 'requires')")
            return True
        for dep in p.spec.after:
            if dep in self.remote and not self._await_remote(name, dep):
                p.state, p.reason = "failed", f"{dep} (another host) not alive"
                self.say(f"{name} not started: {p.reason}")
                return False
        for dep in p.spec.after:
            dp = self.procs.get(self.profile.process_of(dep))
            if dp is not None and dp.state == "failed":
                p.state, p.reason = "skipped", f"dependency {dep} failed"
                self.say(f"skip {name}: {p.reason}")
                return False
        self._spawn(p)
        if not p.spec.liveliness:
            p.state = "alive"
            return True
        ok = self.wait_alive(name, p.spec.start_timeout_s, p)
        if ok:
            p.state = "alive"
            self.say(f"{name} alive (pid {p.pid})")
            return True
        code = p.popen.poll() if p.popen else None
        p.state = "failed"
        p.reason = f"exited with {code}" if code is not None else f"not alive after {p.spec.start_timeout_s} s"
        self.say(f"{name} FAILED to start: {p.reason} (log: {self.log_dir / (name + '.log')})")
        if code is None:
            self._terminate(p)
        return False

    def prepare_run_files(self) -> None:
        """Before any service starts: the pid file (locked for the launcher's life, see
        :mod:`anycontact.launcher.pidfile`) and, with ``[zenoh] auth = "mac"``, the run key every
        service tags its control messages with (:mod:`anycontact.common.fabric_auth`): a fresh one
        in ``<run_dir>/fabric.key`` (0600) per run, or the provisioned ``auth_key`` (checked, never
        replaced). Raises :class:`LaunchError` with what to do."""
        try:
            self._pidfile.acquire()
        except RuntimeError as exc:
            raise LaunchError(str(exc)) from None
        z = self.profile.zenoh
        if z.auth != "mac":
            if not z.config_file:
                self.say(f"WARNING: [zenoh] auth = {z.auth!r}: control streams are not authenticated")
            return
        path = key_path(self.run_dir, z.auth_key)
        try:
            if z.auth_key:
                fp = FabricAuth.from_file(path).fingerprint
            else:
                fp = FabricAuth.from_file(new_run_key(path)).fingerprint
        except FabricKeyError as exc:
            self._pidfile.release()
            hint = (" (a key shared by several hosts is provisioned with 'anycontact certs init --profile ...' "
                    "and copied to each host)") if z.auth_key else ""
            raise LaunchError(f"{exc}{hint}") from None
        log.info("run key %s (%s)", path, fp)

    def _terminate(self, p: Proc) -> None:
        """One stop sequence for one service: SIGTERM to its process group once, then wait up to
        ``stop_timeout_s`` for the service's own safe stop (the robot leaves command mode through
        the KRL handshake, the recorder closes its file), and only then SIGKILL, the last resort,
        to whatever is left of the group."""
        if p.popen is None:
            return
        pg = p.popen.pid
        if p.popen.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(pg, signal.SIGTERM)
            try:
                p.popen.wait(p.spec.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.say(f"{p.spec.name} still running {p.spec.stop_timeout_s} s after SIGTERM: SIGKILL")
        # whatever is left in the group (the service's own children too)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(pg, signal.SIGKILL)
        with contextlib.suppress(Exception):
            p.popen.wait(2.0)
        if p.popen.returncode is not None:
            p.exit_codes.append(p.popen.returncode)

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> bool:
        """Write the run files, open the hub, start every service; False if one failed."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.profile.router = resolve_router(self.profile.router)
        ports: dict[str, int] = {}
        for spec in self.profile.services.values():
            spec.config = resolve_free_ports(spec.config, ports)
        # every table, the composed services' too; ConfigError: nothing has started
        check_service_configs(self.profile, [*self.procs, *self.profile.compose])
        self.prepare_run_files()  # pid file and run key first: profile.json announces a complete run dir
        self.profile.save_json(self.profile_path)
        self.zs = ZenohSession(self.fabric_settings(), handle_signals=False, stop=self.stop)
        self.zs.open()
        if self.hub and self.profile.zenoh.mode == "client":
            # every message of the control chain passes this router: its threads get the priority
            # a standalone router gets from its systemd unit (this thread, which forks, stays normal)
            self.say(rt.set_fifo_other_threads(HUB_RT_PRIORITY))
        self.zs.liveliness_subscriber(self.topics.all_alive, self.alive.on_sample, history=True)
        self.zs.subscriber(self.topics.all_status, self._on_status)
        self.zs.declare_token(self.topics.alive(LAUNCHER))
        role = f"hub {self.profile.router}" if self.hub else f"client of {self.profile.router}"
        self.say(f"profile {self.profile.name!r}, robot {self.profile.robot!r}, {role}, logs {self.log_dir}")
        warning = fast_period_warning(self.profile, self.procs)
        if warning:
            self.say(warning)
        ok = True
        for name in self.procs:
            if self.stop.is_set():
                return False
            ok = self.start_one(name) and ok
        return ok

    def supervise_once(self) -> None:
        now = time.monotonic()
        for name, p in self.procs.items():
            if p.state in ("skipped", "stopped", "failed", "pending"):
                continue
            if p.state == "restarting":
                if now >= p.next_start:
                    self._spawn(p)
                    p.restarts += 1
                continue
            if p.state == "starting" and name in self.alive:
                p.state = "alive"
                self.say(f"{name} alive again (pid {p.pid}, restart {p.restarts})")
            if p.popen is not None and p.popen.poll() is not None:
                code = p.popen.returncode
                p.exit_codes.append(code)
                pol = p.spec.restart
                want = pol == "always" or (pol == "on-failure" and code != 0)
                if code in (EXIT_CONFIG, EXIT_NOT_RUNNABLE):  # restarting cannot help
                    want = False
                if want and p.restarts < p.spec.max_restarts:
                    p.state = "restarting"
                    p.next_start = now + p.spec.restart_delay_s
                    self.say(f"{name} exited ({code}); restarting in {p.spec.restart_delay_s} s "
                             f"({p.restarts + 1}/{p.spec.max_restarts})")
                else:
                    p.state = "exited" if code == 0 else "failed"
                    p.reason = f"exited with {code}"
                    self.say(f"{name} exited ({code}); not restarted (policy {pol}, restarts {p.restarts})")

    def supervise(self, until: float | None = None) -> None:
        """Supervise until ``stop`` is set (or monotonic time ``until``)."""
        while not self.stop.is_set():
            if until is not None and time.monotonic() >= until:
                return
            self.supervise_once()
            self.stop.wait(0.05)

    def shutdown(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self.stop.set()
        names = stop_order(self.procs)
        for name in names:
            p = self.procs[name]
            if p.popen is not None:
                self._terminate(p)
                p.state = "stopped"
            if p.log_file is not None:
                with contextlib.suppress(Exception):
                    p.log_file.close()
        if self.zs is not None:
            self.zs.close()
        self._pidfile.release()
        self.say("all services stopped")

    def summary(self) -> dict[str, Any]:
        return {
            n: {"state": p.state, "pid": p.pid, "starts": p.starts, "restarts": p.restarts,
                "exit_codes": p.exit_codes, "reason": p.reason}
            for n, p in self.procs.items()
        }
