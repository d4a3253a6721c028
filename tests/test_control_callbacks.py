"""Where the control path's callbacks run (``[zenoh] control_callbacks``).

What must always hold: a direct subscriber's callback runs in the thread that receives the sample
(for a publisher in the same process, inside its ``put``), a threaded one in another thread; in a
composed process with "direct" the estimate -> controller -> command hops run each inside the put
before it, with "thread" none does, and no callback ever runs on the robot's loop thread (it must
stay free to send the fallback at the deadline), whatever the setting; the setting is validated and the loop
benchmark's ``--set zenoh.control_callbacks=...`` reaches the profile."""

from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import pytest
from stack import Collector

from anycontact.bench import loop as bench_loop
from anycontact.common import messages as m
from anycontact.common.profile import CONTAINER, compose_services, load_profile
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, ZenohSettings, peer_settings, router_settings
from anycontact.launcher.supervisor import resolve_router
from anycontact.services.container.service import Container
from anycontact.services.runtime import Service, ServiceContext


def test_the_setting_is_validated_and_round_trips() -> None:
    assert ZenohSettings().control_callbacks == "direct"
    with pytest.raises(ValueError, match="control_callbacks"):
        ZenohSettings(control_callbacks="inline")
    s = ZenohSettings.from_dict({"control_callbacks": "thread"})
    assert ZenohSettings.from_dict(s.to_dict()).control_callbacks == "thread"


def test_only_control_streams_between_members_and_not_from_the_clock_member_are_delivered_directly() -> None:
    prof = load_profile("sim")
    svc = Service(ServiceContext(prof, prof.service("controller")))
    # in its own process: every stream is handed to a thread
    assert not svc.direct_delivery("estimator") and not svc.direct_delivery(None)
    svc.colocated, svc.clock_member = frozenset({"robot", "estimator", "controller"}), "robot"
    assert svc.direct_delivery("estimator")  # another member's control stream: inside its put
    assert not svc.direct_delivery("robot")  # never on the robot's loop thread
    assert not svc.direct_delivery(None) and not svc.direct_delivery("perception")  # not a member's
    prof.zenoh = ZenohSettings.from_dict({**prof.zenoh.to_dict(), "control_callbacks": "thread"})
    svc = Service(ServiceContext(prof, prof.service("controller")))
    svc.colocated, svc.clock_member = frozenset({"robot", "estimator", "controller"}), "robot"
    assert not svc.direct_delivery("estimator")


@pytest.mark.integration
@pytest.mark.parametrize("direct", [True, False])
def test_a_direct_callback_runs_inside_a_local_put_and_a_threaded_one_does_not(direct: bool) -> None:
    router = resolve_router("tcp/127.0.0.1:0")
    key = f"anycontact/cb-{uuid.uuid4().hex[:8]}/x"
    seen: list[int] = []
    done = threading.Event()

    def on_sample(sample) -> None:
        seen.append(threading.get_ident())
        done.set()

    with ZenohSession(router_settings(router), handle_signals=False), \
            ZenohSession(peer_settings(router), handle_signals=False) as zs:
        zs.subscriber(key, on_sample, direct=direct)
        pub = zs.publisher(key)
        time.sleep(0.2)
        pub.put(b"x")
        if direct:
            assert seen == [threading.get_ident()]  # already ran, on this thread, before put returned
        assert done.wait(5.0)
        assert (seen[0] == threading.get_ident()) is direct


@pytest.mark.integration
@pytest.mark.parametrize("mode", ["direct", "thread"])
def test_in_a_composed_process_no_callback_runs_on_the_robot_loop_thread(tmp_path: Path, mode: str) -> None:
    router = resolve_router("tcp/127.0.0.1:0")
    prof = load_profile("sim-inproc")
    prof.robot = f"cb-{uuid.uuid4().hex[:8]}"
    prof.router, prof.run_dir = router, tmp_path
    prof.services["robot"].config["backend"].pop("scenario", None)
    prof.zenoh = ZenohSettings.from_dict({**prof.zenoh.to_dict(), "control_callbacks": mode})
    compose_services(prof, ["robot", "estimator", "controller"])
    topics = Topics(prof.robot)
    threads: dict[str, set[int]] = {"loop": set(), "estimator": set(), "controller": set(), "command": set()}
    inside: list[tuple[str, tuple[str, ...]]] = []  # (callback, the callbacks it ran inside, on its thread)
    tls = threading.local()

    def wrap(name: str, fn):
        def inner(*a, **kw):
            threads[name].add(threading.get_ident())
            stack = tls.__dict__.setdefault("stack", [])
            if name in ("controller", "command") and len(inside) < 10**4:
                inside.append((name, tuple(stack)))
            stack.append(name)
            try:
                return fn(*a, **kw)
            finally:
                stack.pop()
        return inner

    with ZenohSession(router_settings(router), handle_signals=False), \
            ZenohSession(peer_settings(router), handle_signals=False) as obs:
        timing = Collector(m.CycleTiming)
        obs.subscriber(topics.timing, timing)
        container = Container(ServiceContext(prof, prof.service(CONTAINER)))
        robot, est, ctrl = (container.members[n] for n in ("robot", "estimator", "controller"))
        # instance attributes are what setup() subscribes (before any sample can arrive)
        robot.cycle = wrap("loop", robot.cycle)
        est.on_state = wrap("estimator", est.on_state)
        ctrl.on_estimate = wrap("controller", ctrl.on_estimate)
        robot.slot.offer = wrap("command", robot.slot.offer)
        th = threading.Thread(target=container.run, daemon=True)
        th.start()
        try:
            end = time.monotonic() + 90
            while time.monotonic() < end and sum(t.commanding and t.deadline_met for t in timing.snapshot()) < 100:
                time.sleep(0.05)
            assert sum(t.commanding and t.deadline_met for t in timing.snapshot()) >= 100, "never commanded"
        finally:
            container.stop.set()
            th.join(timeout=30)
        assert not th.is_alive(), "the container did not stop"
    assert threads["loop"] and threads["estimator"] and threads["controller"] and threads["command"]
    for name in ("estimator", "controller", "command"):
        assert not threads[name] & threads["loop"], f"{name} ran on the robot's loop thread ({mode})"
    controller = [within for name, within in inside if name == "controller"]
    command = [within for name, within in inside if name == "command"]
    assert controller and command
    if mode == "direct":  # estimate -> controller -> command, each inside the put of the one before
        assert all(within == ("estimator",) for within in controller), set(controller)
        assert all(within == ("estimator", "controller") for within in command), set(command)
    else:  # each handed to a thread of its own: never inside another callback
        assert not any(controller) and not any(command), (set(controller), set(command))


def test_the_loop_benchmark_sets_the_fabric_setting_for_the_stack_and_the_floor() -> None:
    old = list(bench_loop.OVERRIDES)
    try:
        bench_loop.OVERRIDES[:] = [bench_loop.parse_override("zenoh.control_callbacks=thread")]
        prof = bench_loop._profile_for("sim", 0.005, "bench-x")
        assert prof.zenoh.control_callbacks == "thread"
        bench_loop.OVERRIDES[:] = [bench_loop.parse_override("zenoh.control_callbacks=inline")]
        with pytest.raises(ValueError, match="control_callbacks"):
            bench_loop._profile_for("sim", 0.005, "bench-x")
    finally:
        bench_loop.OVERRIDES[:] = old
