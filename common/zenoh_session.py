"""The one Zenoh session factory of anycontact, and the per-stream quality of service.

Topology (default, every profile on one host)
---------------------------------------------
The launcher opens a session in ``router`` mode listening on one explicit loopback endpoint
(``tcp/127.0.0.1:<port>``). Every service opens a ``peer`` session that *connects* to that
endpoint and itself *listens* on ``tcp/127.0.0.1:0`` (an ephemeral loopback port); gossip over the
router lets peers find each other's listeners and connect directly, so control messages take
one hop. Multicast scouting is **off** (never rely on it; parallel test runs would see each other).
A ``config_file`` (JSON5, e.g. ``deploy/zenoh/*.json5``) can replace all of this (TLS, several
hosts); the explicit fields are then applied on top of it. ``{service}`` in its path names one
file per identity (secure profiles: each service's certificate; the launcher's hub uses
``router``), see :meth:`ZenohSettings.for_identity`.

Secure profiles (``mode = "client"``): every service is a client of the launcher's hub (or of
``anycontact router``), which enforces mTLS and the access control; the hub's router threads
run SCHED_FIFO (``anycontact.launcher.supervisor.HUB_RT_PRIORITY``) as the control chain crosses it.

Every session gets :data:`TX_QUEUE_BATCHES` (16 batches for REAL_TIME, DATA_HIGH and DATA_LOW
instead of Zenoh's 2): a subscriber that stalls for a few ms is served late instead of losing DROP messages.

Shared memory (:data:`SHARED_MEMORY`): between two processes of one host, every message above
3 kB (in practice the depth frames) travels through a shared-memory segment and the link carries
only a reference, instead of ~10 TCP fragments per 614 kB frame. Where it cannot (another host, a
peer without it, a full pool) Zenoh sends the message over the link as usual.

Quality of service per stream (decided here, looked up by the stream name of the key):

- **control** (``state``, ``estimate``, ``command``): ``CongestionControl.DROP``, priority
  ``REAL_TIME``, ``express=True`` (no batching). A control message that waits in a queue is
  useless — the robot sends a fallback when it is late anyway — and blocking would stall the
  5 ms cycle. A recorder can detect a lost one by its ``seq`` (the timing stream lists every cycle).
- **telemetry** (``timing``): DROP, ``DATA_HIGH``. Published by the robot loop after the FRI send;
  the robot never blocks for a slow monitor or recorder. Losses are visible as ``seq`` gaps.
- **record** (``contacts``, ``ground_truth``, ``status``): ``BLOCK``. Producers are not in the
  hard cycle, and the recorder must lose nothing of the evaluation data.
- **bulk** (``depth``): DROP, ``DATA_LOW``: a stale depth frame is worth less than a fresh one and
  620 kB frames must never delay the control streams.

Shutdown
--------
:class:`ZenohSession` is a context manager that **always** closes the session: on normal exit, on
exceptions, on SIGTERM/SIGINT/SIGHUP (the handlers set ``stop``, so the service's loop returns and
the ``with`` block unwinds) and at interpreter exit. One stop sequence per process however many
signals arrive: a second or tenth SIGTERM is counted (:attr:`ZenohSession.signals_seen`) and
changes nothing, so it can never abort the robot's "leave command mode" handshake or a recorder's
final write; the launcher's SIGKILL after ``stop_timeout_s`` is the last resort. A zenoh 1.10 process
that exits without ``session.close()`` while a callback subscriber exists can hang.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import json
import os
import signal
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh

from anycontact.common import topics as tp
from anycontact.common.fabric_auth import AUTH_MODES, FabricAuth, SignedPublisher, authenticated

MODES = ("peer", "client", "router")
#: ZenohSettings.control_callbacks
CALLBACK_MODES = ("direct", "thread")
LOOPBACK_EPHEMERAL = "tcp/127.0.0.1:0"


@dataclass
class ZenohSettings:
    """How one process joins the fabric (the ``[zenoh]`` section of a profile)."""

    mode: str = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=lambda: [LOOPBACK_EPHEMERAL])
    multicast_scouting: bool = False
    gossip: bool = True
    config_file: str | None = None
    #: extra ``insert_json5`` entries: {"transport/unicast/lowlatency": True, ...}
    extra: dict[str, Any] = field(default_factory=dict)
    #: "mac": the control streams are tagged and checked with the run key
    #: (:mod:`anycontact.common.fabric_auth`); "off": not (say why in the profile)
    auth: str = "mac"
    #: the key file; None = ``<run_dir>/fabric.key`` (the launcher's fresh key of this run)
    auth_key: str | None = None
    #: create the key file when it is missing (a run directory's key; never a provisioned one)
    auth_create: bool = field(default=False, repr=False)
    #: in a composed process, where the callback of a control stream published by another member
    #: runs (:meth:`anycontact.services.runtime.Service.direct_delivery`): "direct" inside that
    #: member's ``put`` (:meth:`ZenohSession.subscriber` ``direct``), "thread" handed to a
    #: zenoh-python thread first (one thread wake-up more per hop). Between processes callbacks
    #: are always handed to a thread (measured no faster direct). README, "How each hop waits".
    control_callbacks: str = "direct"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"zenoh mode must be one of {MODES}, not {self.mode!r}")
        if self.auth not in AUTH_MODES:
            raise ValueError(f"zenoh auth must be one of {AUTH_MODES}, not {self.auth!r}")
        if self.control_callbacks not in CALLBACK_MODES:
            raise ValueError(f"zenoh control_callbacks must be one of {CALLBACK_MODES}, not {self.control_callbacks!r}")
        for ep in [*self.connect, *self.listen]:
            if not isinstance(ep, str) or "/" not in ep:
                raise ValueError(f"zenoh endpoint {ep!r} must look like 'tcp/127.0.0.1:7447'")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ZenohSettings:
        known = {"mode", "connect", "listen", "multicast_scouting", "gossip", "config_file", "extra", "auth",
                 "auth_key", "control_callbacks"}
        unknown = set(d) - known - {"router"}
        if unknown:
            raise ValueError(f"unknown [zenoh] keys: {sorted(unknown)}")
        kw = {k: d[k] for k in known if k in d}
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "connect": list(self.connect),
            "listen": list(self.listen),
            "multicast_scouting": self.multicast_scouting,
            "gossip": self.gossip,
            "config_file": self.config_file,
            "extra": dict(self.extra),
            "auth": self.auth,
            "auth_key": self.auth_key,
            "control_callbacks": self.control_callbacks,
        }

    def for_identity(self, name: str) -> ZenohSettings:
        """A copy whose ``config_file`` has ``{service}`` replaced by ``name`` and ``~`` expanded
        (``"~/.anycontact/secure/zenoh/{service}.json5"`` -> the file of identity ``name``)."""
        if not self.config_file:
            return dataclasses.replace(self, connect=list(self.connect), listen=list(self.listen),
                                       extra=dict(self.extra))
        path = os.path.expanduser(self.config_file.replace("{service}", name))
        return dataclasses.replace(self, config_file=path, connect=list(self.connect), listen=list(self.listen),
                                   extra=dict(self.extra))

    def zenoh_config(self) -> zenoh.Config:
        """The Zenoh config: ``config_file`` (JSON5) if given, with the explicit fields on top."""
        if self.config_file and "{service}" in self.config_file:
            raise ValueError(f"zenoh config_file {self.config_file!r} still names {{service}}: "
                             "use for_identity(<service name>) first")
        path = os.path.expanduser(self.config_file) if self.config_file else None
        conf = zenoh.Config.from_file(path) if path else zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast_scouting)))
        conf.insert_json5("scouting/gossip/enabled", json.dumps(bool(self.gossip)))
        for k, v in TX_QUEUE_BATCHES.items():
            conf.insert_json5(k, json.dumps(v))
        if path is None:  # a config file keeps its own shared-memory settings (see SHARED_MEMORY)
            for k, v in SHARED_MEMORY.items():
                conf.insert_json5(k, json.dumps(v))
        conf.insert_json5(MAX_MESSAGE_KEY, json.dumps(MAX_MESSAGE_BYTES))
        for k, v in self.extra.items():
            conf.insert_json5(k, json.dumps(v))
        return conf


#: Transmission queue depth [batches] per priority, set in every session (``extra`` may override).
#: Zenoh's default is 2 batches: a receiver that stalls for a few ms (the recorder's GIL, a loaded
#: core) fills them and the publisher's DROP streams then lose messages on that link only — the
#: controller's own link is a separate queue. 16 batches (express: one message each, 80 ms of a
#: 5 ms stream) turn such a stall into a delay for that subscriber instead of a loss; the robot
#: still never blocks (DROP), and the robot ignores a command of another cycle anyway.
TX_QUEUE_BATCHES: dict[str, int] = {
    "transport/link/tx/queue/size/real_time": 16,
    "transport/link/tx/queue/size/data_high": 16,
    # depth frames (~620 kB = ~10 fragments of a 64 kB batch): 2 batches made a receiver's short
    # stall drop a whole frame; 16 batches hold one and a half. Lower priority than every control
    # queue, so the control streams are still served first.
    "transport/link/tx/queue/size/data_low": 16,
}


#: Zenoh's shared-memory transport, set in every session built without a ``config_file`` (``extra``
#: may override; ``false`` on either side of a link turns it off for that link); a config file (TLS,
#: several hosts) keeps its own settings, Zenoh's defaults unless it names them (SHM on:
#: ``tests/test_secure_shared_memory.py``). These are zenoh-python 1.10's defaults, written
#: out so that the fabric does not change with a future default: the PyPI wheel is built with SHM,
#: and with ``transport_optimization`` a ``put`` above ``message_size_threshold`` bytes is copied into
#: the publisher's pool (``pool_size``, 16 MB: ~26 depth frames in flight) and the receivers map it;
#: smaller messages (every control stream) take the link as before. A session creates its
#: segments lazily, in /dev/shm, readable by its own user only (mode 0600), so SHM only joins
#: processes of one user on one host; TLS links negotiate it like TCP ones. Measured on this project's
#: 2-core host, a 614 kB frame at 30 Hz between two processes: the receiver's CPU (taking the payload
#: as Python bytes included) 1.3 % of a core with SHM against 3.0 % without, the publisher's 1.5 %
#: against 2.5 % (``anycontact bench recorder --no-shm`` measures the recorder both ways).
SHARED_MEMORY: dict[str, Any] = {
    "transport/shared_memory/enabled": True,
    "transport/shared_memory/transport_optimization/enabled": True,
    "transport/shared_memory/transport_optimization/message_size_threshold": 3072,
}


#: The largest message a session reassembles [bytes] (Zenoh's default: 1 GB). Larger ones are
#: dropped by Zenoh's receive path before any Python code sees them (the link stays up): above the
#: largest valid anycontact message (a 1280x1024 depth frame, ~2.6 MB) with room to spare. The
#: per-stream bound is checked again before decoding (:meth:`anycontact.common.messages.Decoder.payload_of`).
MAX_MESSAGE_BYTES = 4 * 1024 * 1024
MAX_MESSAGE_KEY = "transport/link/rx/max_message_size"


def router_settings(endpoint: str | list[str], config_file: str | None = None) -> ZenohSettings:
    """The launcher's hub: a router listening on ``endpoint`` only (one or several endpoints).

    ``config_file``: the router's JSON5 (secure profiles: TLS listener certificate, mTLS and access
    control), loaded first; mode and endpoints are applied on top. ``{service}`` becomes ``router``.
    """
    listen = [endpoint] if isinstance(endpoint, str) else list(endpoint)
    s = ZenohSettings(mode="router", listen=listen, connect=[], config_file=config_file)
    return s.for_identity("router")


def peer_settings(router_endpoint: str) -> ZenohSettings:
    """A service: peer connecting to the hub, listening on an ephemeral loopback port."""
    return ZenohSettings(mode="peer", connect=[router_endpoint], listen=[LOOPBACK_EPHEMERAL])


# --------------------------------------------------------------------------- QoS per stream

@dataclass(frozen=True)
class StreamQoS:
    congestion_control: zenoh.CongestionControl
    priority: zenoh.Priority
    express: bool


QOS_CONTROL = StreamQoS(zenoh.CongestionControl.DROP, zenoh.Priority.REAL_TIME, True)
QOS_TELEMETRY = StreamQoS(zenoh.CongestionControl.DROP, zenoh.Priority.DATA_HIGH, False)
QOS_RECORD = StreamQoS(zenoh.CongestionControl.BLOCK, zenoh.Priority.DATA, False)
QOS_STATUS = StreamQoS(zenoh.CongestionControl.BLOCK, zenoh.Priority.BACKGROUND, False)
QOS_BULK = StreamQoS(zenoh.CongestionControl.DROP, zenoh.Priority.DATA_LOW, False)

STREAM_QOS: dict[str, StreamQoS] = {
    tp.STATE: QOS_CONTROL,
    tp.ESTIMATE: QOS_CONTROL,
    tp.COMMAND: QOS_CONTROL,
    tp.TIMING: QOS_TELEMETRY,
    tp.CONTACTS: QOS_RECORD,
    tp.GROUND_TRUTH: QOS_RECORD,
    tp.STATUS: QOS_STATUS,
    tp.DEPTH: QOS_BULK,
}


def qos_for(key_expr: str) -> StreamQoS:
    """The QoS of a key ``anycontact/<robot>/<service>/<stream>`` (record QoS if unknown)."""
    return STREAM_QOS.get(tp.stream_of(key_expr), QOS_RECORD)


def declare_publisher(session: zenoh.Session, key_expr: str, qos: StreamQoS | None = None) -> zenoh.Publisher:
    q = qos or qos_for(key_expr)
    return session.declare_publisher(
        key_expr, congestion_control=q.congestion_control, priority=q.priority, express=q.express
    )


def open_session(settings: ZenohSettings) -> zenoh.Session:
    """Open a raw session (prefer :class:`ZenohSession`, which guarantees the close)."""
    return zenoh.open(settings.zenoh_config())


# --------------------------------------------------------------------------- lifecycle

_SIGNALS = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)


class ZenohSession:
    """A session that always closes, with an optional liveliness token for one service.

    >>> with ZenohSession(settings, token_key=topics.alive("robot")) as zs:
    ...     pub = zs.publisher(topics.state)
    ...     while not zs.stop.is_set(): ...

    ``handle_signals=True`` (only possible in the main thread) installs SIGTERM/SIGINT/SIGHUP
    handlers that set :attr:`stop` and count the signal (:attr:`signals_seen`); they never raise,
    so whatever the stop sequence is doing runs to its end. Previous handlers are restored on exit.
    """

    def __init__(
        self,
        settings: ZenohSettings,
        token_key: str | None = None,
        handle_signals: bool = True,
        stop: threading.Event | None = None,
        auth: FabricAuth | None = None,
    ) -> None:
        self.settings = settings
        #: tags this process's messages on the authenticated streams (:mod:`.fabric_auth`); None:
        #: from ``settings`` at :meth:`open` (``auth = "mac"`` with a key file), else untagged
        self.auth = auth
        self.token_key = token_key
        self.stop = stop or threading.Event()
        self.session: zenoh.Session | None = None
        self._tokens: dict[str, Any] = {}  # liveliness tokens by key (a composed process holds several)
        self._handle_signals = handle_signals and threading.current_thread() is threading.main_thread()
        self._old_handlers: dict[int, Any] = {}
        self.signals_seen = 0  # stop signals received (every one after the first changes nothing)
        self._wake_r = self._wake_w = -1  # the signal handler's pipe to the stop-signals thread
        self._closers: list[Callable[[], None]] = []
        self._closed = False
        self._lock = threading.Lock()

    # signals ---------------------------------------------------------------
    def _on_signal(self, signum: int, frame: Any) -> None:
        # no logging, no raising, no lock here: the handler runs between two bytecodes of whatever
        # the main thread does, possibly inside the very lock stop.set() needs (Event.wait holds its
        # condition's lock for a moment on every wake-up: CI caught a monitor deadlocked that way
        # after kill -9 of its launcher). A byte on a pipe wakes the signal thread, which sets stop.
        self.signals_seen += 1
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"s")

    def _signal_thread(self) -> None:
        while True:
            try:
                got = os.read(self._wake_r, 64)
            except OSError:
                return
            if not got:
                return
            self.stop.set()

    def _install(self) -> None:
        if not self._handle_signals:
            return
        if self._wake_w < 0:
            self._wake_r, self._wake_w = os.pipe()
            os.set_blocking(self._wake_w, False)
            threading.Thread(target=self._signal_thread, name="stop-signals", daemon=True).start()
        for s in _SIGNALS:
            with contextlib.suppress(ValueError, OSError):
                self._old_handlers[s] = signal.signal(s, self._on_signal)

    def _restore(self) -> None:
        for s, h in self._old_handlers.items():
            with contextlib.suppress(ValueError, OSError, TypeError):
                signal.signal(s, h)
        self._old_handlers.clear()

    # lifecycle -------------------------------------------------------------
    def open(self) -> ZenohSession:
        self._install()
        try:
            st = self.settings
            if self.auth is None and st.auth == "mac" and st.auth_key:
                self.auth = FabricAuth.from_file(st.auth_key, create=st.auth_create)
            self.session = open_session(self.settings)
            atexit.register(self.close)
            if self.token_key:
                self._tokens[self.token_key] = self.session.liveliness().declare_token(self.token_key)
        except BaseException:
            self.close()
            raise
        return self

    def declare_token(self, key_expr: str) -> None:
        """Declare a liveliness token now (e.g. once a service's subscribers are ready); one per key
        (a composed process declares one per service it hosts)."""
        if key_expr not in self._tokens:
            self.token_key = self.token_key or key_expr
            self._tokens[key_expr] = self._s().liveliness().declare_token(key_expr)

    def undeclare_token(self, key_expr: str) -> None:
        """Withdraw one liveliness token (its service is gone: watchers see it within a cycle)."""
        tok = self._tokens.pop(key_expr, None)
        if tok is not None:
            with contextlib.suppress(Exception):
                tok.undeclare()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has begun (a callback that fails from then on met a closing session)."""
        return self._closed

    def on_close(self, fn: Callable[[], None]) -> None:
        """Run ``fn`` just before the session closes (undeclare, flush...); errors are ignored."""
        self._closers.append(fn)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        for fn in reversed(self._closers):
            with contextlib.suppress(Exception):
                fn()
        for key in list(self._tokens):
            self.undeclare_token(key)
        if self.session is not None:
            with contextlib.suppress(Exception):
                self.session.close()
        if not self.signals_seen:
            self._restore()
        # else: stopping for a signal, the handlers stay -- signals that come later (a dying
        # launcher's parent-death signal comes once per thread that dies) are counted, not fatal,
        # so they cannot cut the process's last steps (a recorder's close, removing a stale pid file)
        with contextlib.suppress(Exception):
            atexit.unregister(self.close)

    def __enter__(self) -> ZenohSession:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # helpers ---------------------------------------------------------------
    def _s(self) -> zenoh.Session:
        if self.session is None:
            raise RuntimeError("session not open")
        return self.session

    def publisher(self, key_expr: str, qos: StreamQoS | None = None) -> zenoh.Publisher:
        """A publisher with the stream's QoS; on an authenticated stream (and with a key) every
        ``put`` carries the payload's tag (:class:`~anycontact.common.fabric_auth.SignedPublisher`)."""
        pub = declare_publisher(self._s(), key_expr, qos)
        if self.auth is not None and authenticated(key_expr):
            return SignedPublisher(pub, key_expr, self.auth)  # type: ignore[return-value]
        return pub

    def get(self, key_expr: str, payload: bytes | None = None, timeout_s: float = 2.0) -> Any:
        """A query (``session.get``) whose payload carries its tag on an authenticated key."""
        kw: dict[str, Any] = {"timeout": timeout_s}
        if payload is not None:
            kw["payload"] = payload
            if self.auth is not None and authenticated(key_expr):
                kw["attachment"] = self.auth.tag(key_expr, payload)
        return self._s().get(key_expr, **kw)

    def subscriber(self, key_expr: str, callback: Callable[[zenoh.Sample], None],
                   direct: bool = False) -> zenoh.Subscriber:
        """A callback subscriber. ``direct``: the callback runs in the thread that receives the
        sample (Zenoh's network thread, or a local publisher's ``put``) instead of being handed to
        a zenoh-python thread first; it must then be short and never wait for another sample."""
        if direct:
            return self._s().declare_subscriber(key_expr, zenoh.handlers.Callback(callback, indirect=False))
        return self._s().declare_subscriber(key_expr, callback)

    def liveliness_subscriber(
        self, key_expr: str, callback: Callable[[zenoh.Sample], None], history: bool = True
    ) -> zenoh.Subscriber:
        return self._s().liveliness().declare_subscriber(key_expr, callback, history=history)

    def alive(self, key_expr: str, timeout_s: float = 0.5) -> list[str]:
        """Keys of the liveliness tokens matching ``key_expr`` right now."""
        out = []
        for reply in self._s().liveliness().get(key_expr, timeout=timeout_s):
            with contextlib.suppress(Exception):
                out.append(str(reply.ok.key_expr))
        return sorted(out)


def services_alive(zs: ZenohSession, topics: tp.Topics, timeout_s: float = 0.5) -> list[str]:
    """Names of the services of ``topics.robot`` whose liveliness token exists now."""
    return sorted({tp.service_of(k) for k in zs.alive(topics.all_alive, timeout_s)} - {""})

