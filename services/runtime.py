"""The skeleton every anycontact service process shares.

A service module exposes ``run(ctx: ServiceContext) -> int``; ``services/run_service.py`` builds
the context from the profile and calls it. Most services subclass :class:`Service`:

    class MyService(Service):
        def setup(self):                      # declare publishers/subscribers
            self.pub = self.publisher(self.topics.estimate)
            self.subscribe(self.topics.state, RobotState, self.on_state)
        def on_state(self, st: RobotState):   # runs in a Zenoh thread; never sees a bad payload
            ...
        def loop(self):                       # optional: main-thread work until self.stop is set
            ...

    def run(ctx): return MyService(ctx).run()

:meth:`Service.run` opens the session (signal-safe, always closed), calls ``setup``, declares the
liveliness token ``anycontact/<robot>/<name>/alive`` only once setup is done (so "alive" means
"ready"), publishes a :class:`ServiceStatus` every ``status_period_s`` and on state changes, runs
``loop`` until SIGTERM/SIGINT, then ``teardown``. Undecodable payloads and exceptions inside
callbacks are counted (``decode_errors``, ``callback_errors``) and never propagate. Every status
carries ``ready`` (:meth:`Service.is_ready`): 1 once the service does its job.

Bounded, authenticated input (:meth:`Service.subscribe`, :meth:`Service.queryable`), in the Zenoh
thread that received the sample, before anything is copied or decoded: a payload above its
stream's bound (:func:`anycontact.common.messages.max_payload_bytes`, checked on the Zenoh buffer's
length) is dropped (``oversized``); on an authenticated stream
(:data:`anycontact.common.fabric_auth.AUTH_STREAMS`, with ``[zenoh] auth = "mac"``) a sample whose
tag is missing or wrong is dropped (``unauthenticated``). Each kind is logged at most once per
status period, from the status thread, naming the key.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import msgspec

from anycontact.common import messages as m
from anycontact.common import rt
from anycontact.common.fabric_auth import FabricAuth, FabricKeyError, authenticated, key_path
from anycontact.common.profile import Profile, ServiceSpec, load_profile, service_config
from anycontact.common.timing import SpanClock
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, ZenohSettings, peer_settings

log = logging.getLogger("anycontact")
M = TypeVar("M", bound=msgspec.Struct)


@dataclass
class ServiceContext:
    """What a service gets from the deployment: its profile entry and the fabric address."""

    profile: Profile
    spec: ServiceSpec

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def robot(self) -> str:
        return self.profile.robot

    @property
    def topics(self) -> Topics:
        return Topics(self.profile.robot)

    @property
    def config(self) -> dict[str, Any]:
        """The service's raw ``[services.<name>.config]`` table (prefer :meth:`typed_config`)."""
        return self.spec.config

    def typed_config(self, params: Any = None) -> Any:
        """The service's configuration as its declared type (``config_type()`` of its package),
        validated against the robot and the period; :class:`ConfigError` names file, table, key."""
        return service_config(self.profile, self.name, params)

    @property
    def period_s(self) -> float:
        return self.profile.period_s

    def zenoh_settings(self) -> ZenohSettings:
        """The profile's [zenoh] settings for this service.

        - ``config_file`` containing ``{service}`` (secure profiles: one JSON5 per identity, its
          certificate and key) becomes this service's file (``~`` expanded); the explicit fields
          of [zenoh] are applied on top of the file by :meth:`ZenohSettings.zenoh_config`.
        - A peer that connects nowhere connects to the launcher's hub.
        - ``auth = "mac"``: the key file is ``auth_key`` (provisioned, only read) or the run
          directory's ``fabric.key`` (created if missing, as by ``anycontact service`` alone).
        """
        z = self.profile.zenoh
        if z.mode == "peer" and not z.connect and not z.config_file:
            s = peer_settings(self.profile.router)
            s.extra = dict(z.extra)
            s.gossip = z.gossip
        else:
            s = z.for_identity(self.name)
        s.auth, s.auth_key, s.auth_create = z.auth, z.auth_key, False
        if z.auth == "mac" and not z.auth_key:
            s.auth_key, s.auth_create = str(key_path(self.profile.run_dir)), True
        return s

    def robot_params(self):  # -> RobotParams (import kept lazy: Pinocchio is slow to import)
        from anycontact.common.robot_params import load_robot_params

        return load_robot_params(self.profile.robot_params)

    @classmethod
    def load(cls, profile_path: str, service: str) -> ServiceContext:
        prof = load_profile(profile_path)
        return cls(prof, prof.service(service))


def setup_logging(name: str, level: int = logging.INFO) -> None:
    logging.basicConfig(
        level=level, stream=sys.stderr, format=f"%(asctime)s {name}[%(process)d] %(levelname)s %(message)s"
    )


class Service:
    """Base class: session, liveliness, status, decode-error counting, signal-safe shutdown."""

    status_period_s = 1.0

    def __init__(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.name = ctx.name
        self.topics = ctx.topics
        self.config = ctx.config
        self.stop = threading.Event()
        self.counters: dict[str, int] = {"callback_errors": 0}
        self.state = "starting"
        self.message = ""
        self.zs: ZenohSession | None = None
        self._decoders: list[m.Decoder] = []
        self._subs: list[Any] = []
        self._t0 = time.monotonic()
        self._status_pub: Any = None
        self._status_lock = threading.Lock()
        self.auth: FabricAuth | None = None  # the session's run key (None: auth = "off")
        self._queries: dict[str, int] = {"query_oversized": 0, "query_unauthenticated": 0}
        self._dropped_logged: dict[str, int] = {}
        self._spans: dict[str, SpanClock] = {}
        #: in a composed process (set by :class:`anycontact.services.container.service.Container`):
        #: the services sharing it, and the one whose loop keeps the cycle's clock and deadline (the
        #: robot), whose streams are never delivered directly (:meth:`direct_delivery`)
        self.colocated: frozenset[str] = frozenset()
        self.clock_member: str | None = None

    # ---------------------------------------------------------------- for subclasses
    def setup(self) -> None:
        """Declare publishers and subscribers (the session is open)."""

    def loop(self) -> None:
        """Main-thread work; return when ``self.stop`` is set. Default: just wait."""
        while not self.stop.wait(0.2):
            pass

    def teardown(self) -> None:
        """Release what setup acquired (the session is still open)."""

    def extra_counters(self) -> dict[str, int]:
        """Service-specific counters added to every status message."""
        return {}

    def is_ready(self) -> bool:
        """True once the service does its job (status counter ``ready``, which the launcher's
        readiness barrier waits for). Default: as soon as it runs; a service that needs time
        after its setup (perception learning its first frame, a recorder opening its file)
        overrides it. A degraded service (e.g. a recorder that saw a gap) still does its job."""
        return self.state in ("running", "degraded")

    # ---------------------------------------------------------------- helpers
    def publisher(self, key_expr: str):
        assert self.zs is not None
        return self.zs.publisher(key_expr)

    def subscribe(self, key_expr: str, msg_type: type[M], on_msg: Callable[[M], None],
                  max_bytes: int | None = None, span: str | None = None,
                  control_from: str | None = None) -> m.Decoder[M]:
        """Subscribe with decoding: ``on_msg`` gets only valid messages; failures are counted.

        ``control_from``: this is a control-path stream and that service publishes it; see
        :meth:`direct_delivery` for where its callback then runs.

        ``span``: time every callback (tag check, decode, ``on_msg`` with its encode and put) in wall
        time, and a sample of them in thread-CPU time (:meth:`SpanClock.want_cpu`), into the
        :class:`~anycontact.common.timing.SpanClock` of that name, reported in the status counters
        (``span.<name>.*``; :meth:`span`).

        Before decoding (see the module docstring): payloads above ``max_bytes`` (default: the
        type's bound) are dropped, and on an authenticated stream so is every sample without a
        valid tag."""
        assert self.zs is not None
        dec: m.Decoder[M] = m.Decoder(msg_type, max_bytes)
        self._decoders.append(dec)
        counters = self.counters
        auth = self.auth if authenticated(key_expr) else None
        exact = not any(c in key_expr for c in "*$")  # then every sample's key is key_expr itself

        def callback(sample: Any) -> None:
            payload = dec.payload_of(sample)
            if payload is None:
                return
            if auth is not None and not auth.verify(key_expr if exact else str(sample.key_expr), payload,
                                                    sample.attachment):
                dec.unauthenticated += 1
                return
            msg = dec.decode(payload)
            if msg is None:
                return
            try:
                on_msg(msg)
            except Exception:
                counters["callback_errors"] += 1
                if self.stop.is_set() or (self.zs is not None and self.zs.closed):
                    # a last callback meeting a service or session in its stop sequence (its publishers
                    # going, "session closed"): expected then, counted, not an error report
                    log.debug("callback on %s failed during the stop:\n%s", key_expr, traceback.format_exc())
                    return
                if counters["callback_errors"] <= 5:
                    log.error("callback on %s failed:\n%s", key_expr, traceback.format_exc())

        direct = self.direct_delivery(control_from)
        if span is None:
            self._subs.append(self.zs.subscriber(key_expr, callback, direct=direct))
            return dec
        clock = self.span(span)
        cpu_start, record, wall_now = clock.cpu_start, clock.record, time.monotonic_ns

        def timed(sample: Any) -> None:
            t0, c0 = wall_now(), cpu_start()
            callback(sample)
            record(t0, c0)

        self._subs.append(self.zs.subscriber(key_expr, timed, direct=direct))
        return dec

    def direct_delivery(self, control_from: str | None) -> bool:
        """Whether the callback of a control stream published by ``control_from`` runs inside that
        publisher's ``put`` instead of on a zenoh-python thread: only in a composed process, for a
        publisher that is another member (:attr:`colocated`) but not the :attr:`clock_member`, whose
        loop must stay free to send the fallback at the deadline, and with the fabric's
        ``control_callbacks = "direct"`` (default). In-process that saves a thread wake-up per hop
        (``bench hop``: 67 -> 18 µs p50); between processes the hand-over costs nothing measurable
        (133 against 135 µs p50) and keeps Python off Zenoh's network threads, so it stays."""
        return (control_from is not None and control_from in self.colocated
                and control_from != self.clock_member and self.ctx.profile.zenoh.control_callbacks == "direct")

    def span(self, name: str) -> SpanClock:
        """The service's :class:`SpanClock` ``name`` (created on first use; its counts go out with
        every status message)."""
        clock = self._spans.get(name)
        if clock is None:
            clock = self._spans[name] = SpanClock(name)
        return clock

    def queryable(self, key_expr: str, on_query: Callable[[Any], None], max_bytes: int = 16384) -> Any:
        """Declare a queryable whose handler sees only queries it may act on: a payload above
        ``max_bytes`` or, on an authenticated key, a non-empty payload without a valid tag gets
        ``reply_err`` and is counted (``query_oversized`` / ``query_unauthenticated``). A query
        without payload (a read) needs no tag. Returns the Zenoh queryable (undeclare it in teardown)."""
        assert self.zs is not None and self.zs.session is not None
        auth = self.auth if authenticated(key_expr) else None
        counts = self._queries

        def handler(query: Any) -> None:
            try:
                zb = query.payload
                n = 0 if zb is None else len(zb)
                if n > max_bytes:
                    counts["query_oversized"] += 1
                    query.reply_err(f'{{"ok": false, "error": "payload of {n} bytes > {max_bytes}"}}'.encode())
                    return
                if auth is not None and n and not auth.verify(key_expr, zb.to_bytes(), query.attachment):
                    counts["query_unauthenticated"] += 1
                    query.reply_err(b'{"ok": false, "error": "unauthenticated: no valid tag of the run key"}')
                    return
            except Exception:
                counts["query_unauthenticated"] += 1
                return
            on_query(query)

        return self.zs.session.declare_queryable(key_expr, handler)

    def decode_errors(self) -> int:
        return sum(d.errors for d in self._decoders)

    def dropped_counters(self) -> dict[str, int]:
        """Samples dropped before decoding: ``oversized``, ``unauthenticated`` (and the queries')."""
        return {"oversized": sum(d.oversized for d in self._decoders),
                "unauthenticated": sum(d.unauthenticated for d in self._decoders), **self._queries}

    def _log_drops(self, dropped: dict[str, int]) -> None:
        """Once per status period at most (status thread): say what was dropped since the last time."""
        for kind, n in dropped.items():
            before = self._dropped_logged.get(kind, 0)
            if n > before:
                keys = [str(d.type.__name__) for d in self._decoders
                        if getattr(d, kind, 0)] if kind in ("oversized", "unauthenticated") else []
                log.warning("%s: dropped %d %s sample(s)%s before decoding (%d since start)", self.name, n - before,
                            kind, f" of {', '.join(keys)}" if keys else "", n)
                self._dropped_logged[kind] = n

    def set_state(self, state: str, message: str = "") -> None:
        self.state, self.message = state, message
        self.publish_status()

    def publish_status(self) -> None:
        if self._status_pub is None:
            return
        dropped = self.dropped_counters()
        counters = {"decode_errors": self.decode_errors(), **dropped, **self.counters}
        with contextlib.suppress(Exception):
            counters["ready"] = int(self.is_ready())
        with contextlib.suppress(Exception):
            counters.update(self.extra_counters())
        for clock in list(self._spans.values()):  # last: dropped whole rather than overflow the message
            spans = clock.counters()
            if len(counters) + len(spans) <= m.MAX_STATUS_COUNTERS:
                counters.update(spans)
        st = m.ServiceStatus(
            robot=self.ctx.robot,
            name=self.name,
            pid=os.getpid(),
            state=self.state,
            stamp=time.monotonic_ns(),
            uptime=time.monotonic() - self._t0,
            counters={k: int(v) for k, v in counters.items()},
            message=self.message,
        )
        with self._status_lock, contextlib.suppress(Exception):
            self._status_pub.put(m.encode(st))
        with contextlib.suppress(Exception):
            self._log_drops(dropped)

    def _status_loop(self) -> None:
        # started by a launcher: its death is a stop even if the parent-death signal got lost
        # (PR_SET_PDEATHSIG follows the thread that forked us; the kernel then reparents us)
        parent = os.getppid() if os.environ.get("ANYCONTACT_PDEATHSIG") == "1" else 0
        while not self.stop.wait(self.status_period_s):
            self.publish_status()
            if parent and os.getppid() != parent:
                log.warning("%s: the launcher (pid %d) is gone: stopping", self.name, parent)
                self.stop.set()

    # ---------------------------------------------------------------- lifecycle
    def start(self, zs: ZenohSession) -> None:
        """Join the fabric through ``zs`` (this process's session, possibly shared with other
        services of a composed process): status publisher, :meth:`setup`, then the liveliness token
        (so "alive" means "ready") and the status thread. Raises what ``setup`` raises."""
        self.zs = zs
        z = self.ctx.profile.zenoh
        if z.auth == "mac" and zs.auth is None:
            raise FabricKeyError(f"{self.name}: [zenoh] auth = 'mac' but this session has no run key")
        self.auth = zs.auth if z.auth == "mac" else None
        if self.auth is None and z.config_file:
            log.info("%s: [zenoh] auth = 'off': the fabric's TLS and access control (%s) authenticate the "
                     "publishers", self.name, z.config_file)
        elif self.auth is None:
            log.warning("%s: [zenoh] auth = 'off': control streams are NOT authenticated", self.name)
        self._status_pub = zs.publisher(self.topics.status(self.name))
        self.setup()
        zs.declare_token(self.topics.alive(self.name))
        self.set_state("running")
        log.info("%s running (robot %s, pid %d%s)", self.name, self.ctx.robot, os.getpid(),
                 f", run key {self.auth.fingerprint}" if self.auth else "")
        self._status_thread = threading.Thread(target=self._status_loop, name=f"status-{self.name}", daemon=True)
        self._status_thread.start()

    def _undeclare_subscribers(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()
        self._subs.clear()

    def sever(self) -> None:
        """Cut this service off the fabric at once, as a process that dies is: stop, undeclare its
        subscribers (nothing it receives from now on is processed, so it publishes nothing new) and
        then its liveliness token. :meth:`finish` does the rest (teardown, final status)."""
        self.stop.set()
        self._undeclare_subscribers()
        if self.zs is not None:
            self.zs.undeclare_token(self.topics.alive(self.name))

    def finish(self) -> int:
        """Leave the fabric: stop, :meth:`teardown`, undeclare subscribers and the token; the
        session stays open (its owner closes it). Returns 1 if teardown failed, else 0."""
        code = 0
        self.stop.set()
        self.set_state("stopping")
        try:
            self.teardown()
        except Exception:
            log.error("%s teardown failed:\n%s", self.name, traceback.format_exc())
            code = 1
        self._undeclare_subscribers()
        self.set_state("stopped")
        if self.zs is not None:
            self.zs.undeclare_token(self.topics.alive(self.name))
        th = getattr(self, "_status_thread", None)
        if th is not None and th.is_alive():
            th.join(timeout=2.0)
        return code

    def apply_scheduling(self) -> None:
        """CPU affinity, SCHED_FIFO, locked memory and the PM QoS wake-up latency of this service's
        spec (first: threads inherit it, so Zenoh's own threads, which run our callbacks, get it too)."""
        spec = self.ctx.spec
        for line in (rt.pin_cpus(spec.cpus), rt.set_fifo(spec.rt_priority),
                     rt.lock_memory() if spec.rt_priority else "memory lock: none (not a real-time service)",
                     rt.request_cpu_latency(spec.cpu_latency_request_us)):
            log.info(line)

    def run(self) -> int:
        """Run the service in its own process until stopped; the exit code (0 = clean stop)."""
        code = 0
        self.apply_scheduling()
        with ZenohSession(self.ctx.zenoh_settings(), stop=self.stop) as zs:
            try:
                self.start(zs)
                if self.ctx.spec.rt_priority:
                    log.info(rt.quiet_gc())
                self.loop()
            except Exception as exc:
                code = 1
                log.error("%s failed: %s\n%s", self.name, exc, traceback.format_exc())
                self.set_state("error", f"{type(exc).__name__}: {exc}"[:300])
            finally:
                code = self.finish() or code
            extra = zs.signals_seen - 1
        if extra > 0:
            log.info("%s: %d further stop signal(s) received during the stop sequence (ignored)", self.name, extra)
        log.info("%s stopped (exit %d)", self.name, code)
        return code
