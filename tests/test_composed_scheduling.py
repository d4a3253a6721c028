"""Scheduling of the composed deployment and the sim bridge's per-period load at fast rates.

What must hold: composing services that are not all pinned does not pin the process (only the main
member's loop thread keeps its CPU set), pinning one thread leaves the others alone, and at 1 ms
the sim bridge neither spins a fifth of every period nor publishes the ground truth at 1 kHz."""

from __future__ import annotations

import os
import threading

import pytest

from anycontact.common import rt
from anycontact.common.profile import CONTAINER, compose_services, load_profile
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.krc_udp import SPIN_NS, KrcLinkConfig, KrcUdpLink
from anycontact.services.container.config import ContainerConfig
from anycontact.services.sim_bridge.config import GROUND_TRUTH_MAX_HZ, SimBridgeConfig

CHAIN = ["robot", "estimator", "controller"]


def test_composing_free_members_leaves_the_process_free_and_pins_the_main_loop_thread() -> None:
    prof = load_profile("sim")
    robot_cpus = prof.services["robot"].cpus
    assert robot_cpus and not prof.services["estimator"].cpus and not prof.services["controller"].cpus
    compose_services(prof, CHAIN)
    spec = prof.services[CONTAINER]
    assert spec.cpus is None  # the estimator and controller callbacks may run on any CPU
    assert spec.rt_priority == max(prof.services[n].rt_priority for n in CHAIN)
    cfg = ContainerConfig(**spec.config)
    assert cfg.main == "robot" and cfg.main_cpus == list(robot_cpus)


def test_composing_pinned_members_pins_the_process_to_their_union() -> None:
    prof = load_profile("sim")
    prof.services["estimator"].cpus = [0]
    prof.services["controller"].cpus = [0]
    compose_services(prof, CHAIN)
    spec = prof.services[CONTAINER]
    assert spec.cpus == sorted({0, *prof.services["robot"].cpus})
    assert ContainerConfig(**spec.config).main_cpus == list(prof.services["robot"].cpus)


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_pinning_this_thread_leaves_the_other_threads_on_their_cpus() -> None:
    before = os.sched_getaffinity(0)
    one = min(before)
    seen: dict[str, object] = {}

    def worker() -> None:
        seen["line"] = rt.pin_cpus([one])
        seen["inside"] = os.sched_getaffinity(0)

    th = threading.Thread(target=worker)
    th.start()
    th.join()
    assert seen["inside"] == {one} and seen["line"] == f"cpu affinity: [{one}]"
    assert os.sched_getaffinity(0) == before  # the calling thread (and the process) unchanged
    assert rt.pin_cpus(None) == "cpu affinity: unchanged"


@pytest.mark.parametrize(("period_s", "stride"), [(0.005, 1), (0.01, 1), (0.004, 2), (0.002, 3), (0.001, 5)])
def test_the_ground_truth_is_every_period_up_to_its_rate_bound(period_s: float, stride: int) -> None:
    cfg = SimBridgeConfig()
    assert cfg.ground_truth_stride(period_s) == stride
    assert 1.0 / (stride * period_s) <= GROUND_TRUTH_MAX_HZ + 1e-6
    assert SimBridgeConfig(ground_truth_every=1).ground_truth_stride(period_s) == 1  # an explicit stride wins
    assert SimBridgeConfig(ground_truth_every=7).ground_truth_stride(period_s) == 7


def test_the_shipped_sim_profile_thins_the_ground_truth_only_at_fast_rates() -> None:
    for name in ("sim", "sim-iiwa"):
        table = load_profile(name).services["sim_bridge"].config
        cfg = SimBridgeConfig(**{k: v for k, v in table.items() if k not in ("fri_port", "krc_port")})
        assert cfg.ground_truth_stride(0.005) == 1 and cfg.ground_truth_stride(0.001) == 5


@pytest.mark.parametrize(("period_s", "spin_ns"), [(0.005, SPIN_NS), (0.002, SPIN_NS), (0.001, 100_000)])
def test_the_krc_link_spins_at_most_a_tenth_of_the_period(period_s: float, spin_ns: int) -> None:
    link = KrcUdpLink(LwrEmulator(EmulatorConfig(period_s=period_s)), KrcLinkConfig())
    assert link._spin_ns == spin_ns


def test_the_launcher_warns_below_2ms_only_when_the_chain_is_not_composed() -> None:
    from anycontact.launcher.supervisor import fast_period_warning

    prof = load_profile("sim")
    started = list(prof.services)
    assert fast_period_warning(prof, started) is None  # 5 ms
    prof.period_s = 0.001
    warning = fast_period_warning(prof, started)
    assert warning and "controller, estimator" in warning and "--composed" in warning
    assert fast_period_warning(prof, [n for n in started if n not in ("estimator", "controller")]) is None
    compose_services(prof, CHAIN)
    assert fast_period_warning(prof, [*started, CONTAINER]) is None
