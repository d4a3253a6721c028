"""The composed deployment: robot, estimator and controller as separate services in one process.

Like a ROS 2 component container: every member is the same service object it is in its own process
(``build_service(ctx)`` of its package, its own profile table, publishers, subscribers, status stream and
liveliness token), but all share this process's one Zenoh session, so the control chain's data
still crosses Zenoh — delivered in-process instead of over the loopback TCP link between two
processes (~130-180 µs per hop on the project's 2-core host, ``bench hop``). The estimate's and the
command's callbacks run inside the ``put`` that publishes them (``[zenoh] control_callbacks =
"direct"``: 18 µs p50 per hop against 67 µs handed to a zenoh-python thread); the robot's state is
handed to a thread, so the robot's loop (the clock, which sends the fallback at the deadline) never
runs another member's step (:meth:`~anycontact.services.runtime.Service.direct_delivery`).
Everything that watches the fabric sees the same streams and tokens as in the distributed deployment.

Lifecycle: the process takes its scheduling from its own spec (the launcher gives it the highest
``rt_priority`` of its members, and their CPU sets only if every member has one), opens one session,
starts the members in ``members`` order (the robot last, so its state finds its subscribers), runs
the others' loops on threads of their own and the ``main`` member's loop (the robot: it is the
clock) on the main thread, which alone is pinned to that member's own ``cpus`` (``main_cpus``): in
the sim profiles the robot's loop shares the emulated KRC's CPU as it does in its own process, and
the Zenoh threads that run the estimator's and controller's callbacks stay free, as those services
are in their own processes. (Pinning the whole process to the robot's CPU put the chain and the
KRC on one CPU: at 1 ms that CPU was ~95 % SCHED_FIFO and command mode was lost 3-7 times in 15 s.) A member whose loop
fails is stopped on its own — its token disappears, so the robot answers the next cycle with its
fallback (``producer_gone``), exactly as for a dead controller process; when the main member ends
or fails the process stops everything, the robot first (it leaves command mode while the
controller still answers), and exits — the launcher then restarts it per policy like any service.
"""

from __future__ import annotations

import importlib
import logging
import threading
import traceback

from anycontact.common import rt
from anycontact.common.zenoh_session import ZenohSession
from anycontact.services.container.config import ContainerConfig
from anycontact.services.runtime import Service, ServiceContext

log = logging.getLogger("anycontact.container")


class Container:
    """The member services of one composed process (see the module docstring)."""

    def __init__(self, ctx: ServiceContext) -> None:
        self.ctx = ctx
        self.config: ContainerConfig = ctx.typed_config()
        self.members: dict[str, Service] = {}
        # every member's package is imported before any member is built: building one can start
        # threads that import, and a package met half-imported would look like one without a factory
        specs = {name: ctx.profile.service(name) for name in self.config.members}
        factories = {}
        for name, spec in specs.items():
            module = importlib.import_module(spec.module)
            factory = getattr(module, "build_service", None)
            if not callable(factory):
                raise TypeError(f"service {name!r} ({spec.module}, {getattr(module, '__file__', None)}) cannot be "
                                "composed: its package has no build_service(ctx) factory")
            factories[name] = factory
        for name, spec in specs.items():
            svc = factories[name](ServiceContext(ctx.profile, spec))
            svc.colocated = frozenset(specs)  # control streams among members: delivered inside the put
            svc.clock_member = self.config.main  # ... except the robot's: none runs on its loop's thread
            self.members[name] = svc
        self.stop = threading.Event()
        self.failed: dict[str, str] = {}
        self._threads: dict[str, threading.Thread] = {}
        self._lock = threading.Lock()

    def _stop_member(self, name: str) -> int:
        """Stop one member (its subscribers and liveliness token go); its finish() code."""
        with self._lock:
            svc = self.members.get(name)
            if svc is None or getattr(svc, "_finished", False):
                return 0
            svc._finished = True  # type: ignore[attr-defined]
        return svc.finish()

    def stop_member(self, name: str, reason: str = "stopped") -> None:
        """Take one member out of the process (as if its process had died)."""
        self.failed[name] = reason
        svc = self.members.get(name)
        if svc is not None and not getattr(svc, "_finished", False):
            # first off the fabric, like a dead process: a graceful finish() would run its teardown
            # (milliseconds of undeclaring under load) while its callbacks still answered
            svc.sever()
        log.error("%s: %s; its liveliness token is withdrawn", name, reason)
        self._stop_member(name)

    def _propagate_stop(self) -> None:
        self.stop.wait()
        for svc in self.members.values():
            svc.stop.set()

    def _member_loop(self, name: str, svc: Service) -> None:
        try:
            svc.loop()
        except Exception as exc:
            svc.set_state("error", f"{type(exc).__name__}: {exc}"[:300])
            self.stop_member(name, f"loop failed: {exc}\n{traceback.format_exc()}")

    def run(self) -> int:
        cfg = self.config
        for line in (rt.pin_cpus(self.ctx.spec.cpus), rt.set_fifo(self.ctx.spec.rt_priority),
                     rt.request_cpu_latency(self.ctx.spec.cpu_latency_request_us)):
            log.info(line)
        code = 0
        with ZenohSession(self.ctx.zenoh_settings(), stop=self.stop) as zs:
            # a signal (the session sets self.stop) stops every member; a member stopped on its own
            # sets only its own stop
            threading.Thread(target=self._propagate_stop, name="stop", daemon=True).start()
            started: list[str] = []
            try:
                for name, svc in self.members.items():
                    svc.start(zs)
                    started.append(name)
                if self.ctx.spec.rt_priority:
                    log.info(rt.quiet_gc())
                zs.declare_token(self.ctx.topics.alive(self.ctx.name))
                log.info("container %s running %s (main %s)", self.ctx.name, ", ".join(started), cfg.main)
                for name, svc in self.members.items():
                    if name != cfg.main:
                        th = threading.Thread(target=self._member_loop, args=(name, svc), name=f"loop-{name}",
                                              daemon=True)
                        self._threads[name] = th
                        th.start()
                # last, so no thread started before inherits it (Zenoh's are running already)
                log.info("%s loop thread: %s", cfg.main, rt.pin_cpus(cfg.main_cpus))
                self.members[cfg.main].loop()
            except Exception as exc:
                code = 1
                log.error("container %s failed: %s\n%s", self.ctx.name, exc, traceback.format_exc())
            finally:
                self.stop.set()
                # the clock first: the robot leaves command mode while the controller still answers
                order = [cfg.main] + [n for n in reversed(started) if n != cfg.main]
                for name in order:
                    if name in started:
                        code = self._stop_member(name) or code
                for th in self._threads.values():
                    th.join(timeout=2.0)
        if self.failed and code == 0:
            code = 1
        log.info("container %s stopped (exit %d)", self.ctx.name, code)
        return code


def run(ctx: ServiceContext) -> int:
    return Container(ctx).run()
