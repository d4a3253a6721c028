"""The composed deployment: robot, estimator and controller as services of one process sharing its
Zenoh session. What must always hold: the members are on the fabric as in their own processes
(tokens, streams), a member that dies gets the robot's fallback from the next cycle on, a late
command is never sent, and killing the process is handled like any service's death."""

from __future__ import annotations

import os
import signal
import threading
import time
import uuid
from pathlib import Path

import pytest
from stack import Collector, Stack

from anycontact.common import messages as m
from anycontact.common.profile import CONTAINER, compose_services, load_profile
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, peer_settings, router_settings
from anycontact.hal.interface import FriQuality
from anycontact.launcher.supervisor import resolve_router
from anycontact.services.container.service import Container
from anycontact.services.runtime import ServiceContext

pytestmark = pytest.mark.integration


def _composed_profile(tmp: Path, router: str):
    prof = load_profile("sim-inproc")
    prof.robot = f"c-{uuid.uuid4().hex[:8]}"
    prof.router = router
    prof.run_dir = tmp
    be = prof.services["robot"].config["backend"]
    be.pop("scenario", None)  # nobody pushes: the arm holds still under the contact law's hold
    compose_services(prof, ["robot", "estimator", "controller"])
    return prof


def _wait(pred, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_a_composed_member_that_dies_gets_the_fallback_from_the_next_cycle(tmp_path: Path) -> None:
    router = resolve_router("tcp/127.0.0.1:0")
    prof = _composed_profile(tmp_path, router)
    topics = Topics(prof.robot)
    with ZenohSession(router_settings(router), handle_signals=False) as hub, \
            ZenohSession(peer_settings(router), handle_signals=False) as obs:
        timing = Collector(m.CycleTiming)
        obs.subscriber(topics.timing, timing)
        container = Container(ServiceContext(prof, prof.service(CONTAINER)))
        th = threading.Thread(target=container.run, daemon=True)
        th.start()
        try:
            # every member is on the fabric as a service of its own, and the container too
            _wait(lambda: {"robot", "estimator", "controller", CONTAINER} <= set(_alive(hub, topics)), 60,
                  "the members' liveliness tokens")
            _wait(lambda: sum(t.commanding and t.deadline_met for t in timing.snapshot()[-100:]) >= 100, 60,
                  "100 commanded cycles in a row")
            served = timing.snapshot()[-200:]
            # in-process delivery: the chain answers within the deadline, commands of the controller
            assert all(t.stamps.cmd_pub > t.stamps.est_pub > t.stamps.state_pub for t in served
                       if t.commanding and t.deadline_met)
            t_stop = time.monotonic_ns()
            container.stop_member("controller", "stopped by the test")
            _wait(lambda: len([t for t in timing.snapshot() if t.stamps.meas_recv > t_stop]) >= 40, 10,
                  "40 cycles after the controller stopped")
            since = [t for t in timing.snapshot() if t.stamps.meas_recv > t_stop]
            # from the first cycle the robot knew (the token gone), within 1 s (a margin no noise breaks)
            known = next((i for i, t in enumerate(since) if t.fallback_reason == "producer_gone"), None)
            assert known is not None, f"no cycle knew the controller gone: {[t.fallback_reason for t in since]}"
            assert since[known].stamps.meas_recv - t_stop < 1_000_000_000
            after = since[known:]
            # what must always hold: nothing the dead controller published is ever sent, and every
            # commanding cycle from the first one the robot knew (liveliness) on is a fallback
            assert all(t.stamps.cmd_recv == 0 for t in after)
            wrong = [(t.seq, t.fallback, t.fallback_reason) for t in after
                     if t.commanding and not (t.fallback and t.fallback_reason in ("missing", "producer_gone"))]
            assert not wrong, f"commanding cycles after the controller's death that were no fallback: {wrong}"
            # the KRC stays commanded: the fallback answers every MSR. It may leave command mode only by
            # its own quality rule, when this shared host stalled the whole process (an UNACCEPTABLE quality
            # measured in the cycle it left or the one before), never for anything the robot sent
            for i, t in enumerate(since):
                if not t.commanding:
                    seen = {since[j].fri_quality for j in range(max(i - 1, 0), i + 1)}
                    assert FriQuality.UNACCEPTABLE in seen, (
                        f"the KRC left command mode at seq {t.seq} with quality {sorted(seen)}")
                    break
            assert "controller" not in _alive(hub, topics) and "robot" in _alive(hub, topics)
        finally:
            container.stop.set()
            th.join(timeout=30)
        assert not th.is_alive(), "the container did not stop"


def _alive(zs: ZenohSession, topics: Topics) -> list[str]:
    from anycontact.common.zenoh_session import services_alive

    return services_alive(zs, topics, 0.3)


def test_killing_the_composed_process_is_a_service_death_the_launcher_handles(tmp_path: Path) -> None:
    stack = Stack(tmp_path, profile="sim-inproc", only="robot,estimator,controller,monitor", light=True,
                  extra_args=["--composed"])
    try:
        stack.connect()
        stack.wait_alive(["robot", "controller", CONTAINER], 90)
        _wait(lambda: {"robot", "controller"} <= set(stack.status), 10, "their status")
        old = stack.status["robot"].pid
        assert old > 0 and stack.status["controller"].pid == old  # one process hosts both
        os.kill(old, signal.SIGKILL)
        # both statuses must come from the restarted process: the controller's last status from the
        # killed one can still be the latest seen when the robot's first new one arrives
        _wait(lambda: all(stack.status[n].pid not in (0, old) for n in ("robot", "controller"))
              and {"robot", "controller", CONTAINER} <= set(stack.alive()), 90, "the restarted container")
        assert stack.status["controller"].pid == stack.status["robot"].pid
        _wait(lambda: sum(t.commanding and t.deadline_met for t in stack.timing.snapshot()[-50:]) >= 50, 60,
              "commanding again after the restart")
    finally:
        stack.close()
