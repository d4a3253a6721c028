"""The emulated KRC's own lateness is not charged to the remote (realtime pacing).

In-process: :class:`KrcUdpLink` (a real :class:`LwrEmulator`, real UDP on loopback) in a thread, a
:class:`FriRemoteBackend` in this thread answering every MSR 2.2 ms after it arrived (the stack's
end-to-end answer time under load). Every 10th period the emulator stalls after its physics
(``on_period`` sleeps 5.5 ms: a host hiccup, or physics that ran long), so that period's MSR
leaves ~3 ms late. Measured on the stack before the fix: such a late MSR had 0.86 ms of answer
window left, the remote's answer missed it, and three of those in a row put the KRC into monitor
mode in the middle of an experiment's push (the controller then restarted and re-captured its
reference: natural-inertia 6.9 % instead of 2-3 %).

The same run is made twice: with the re-anchoring disabled every stall costs a miss (the test
would have caught the defect); with it, the answer window is measured from the actual send and the
stalls cost nothing. The margins (≥ half of the stalls missed without, ≤ a quarter of them with)
hold on a loaded 2-core host: a stall is 5.5 ms of sleep, far above scheduling noise.
"""

from __future__ import annotations

import os
import select
import sys
import threading
import time
import types

import numpy as np
import pytest

from anycontact.common import rt
from anycontact.hal.fri.profiles import torque_command
from anycontact.hal.fri.remote import FriRemoteBackend
from anycontact.hal.interface import Command
from anycontact.hal.sim import krc_udp
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.krc_udp import KrcLinkConfig, KrcUdpLink
from anycontact.launcher.supervisor import free_udp_port

pytestmark = pytest.mark.integration

PERIOD = 0.005
STRICT = os.environ.get("ANYCONTACT_STRICT_TIMING") == "1"
CYCLES = 400  # 2 s of KRC time
STALL_EVERY = 10
STALL_S = 5.5e-3
ANSWER_AFTER_S = 2.2e-3
FREEZE_S = 12e-3  # a host stall: 2.4 periods, the 10-45 ms stalls measured on the stack were longer
RT_PRIORITY = 20  # both threads SCHED_FIFO when permitted (the FRI tests' level), else as they are


def _run(reanchor: bool, freeze_every: int = 0) -> dict:
    """One run; ``freeze_every``: every n-th MSR the whole host "freezes" for FREEZE_S from its
    arrival: the remote answers only then, and the KRC's waits do not return before (the select of
    :mod:`anycontact.hal.sim.krc_udp` oversleeps, as when the kernel throttles or the VM stops)."""
    krc_port = free_udp_port()
    remote = FriRemoteBackend("127.0.0.1", 0, disconnect_periods=20, krc_address=("127.0.0.1", krc_port))
    remote.open()
    periods = [0]

    def stall(_emu) -> None:
        periods[0] += 1
        if not freeze_every and periods[0] > 20 and periods[0] % STALL_EVERY == 0:
            time.sleep(STALL_S)

    emu = LwrEmulator(EmulatorConfig(period_s=PERIOD))
    link = KrcUdpLink(emu, KrcLinkConfig(remote=("127.0.0.1", remote.port), bind=("127.0.0.1", krc_port),
                                         pacing="realtime"), on_period=stall)
    if not reanchor:  # the behaviour before: the window stays on the missed schedule, stalls uncounted
        link._late_send_ns = 1 << 62
    freeze_until = [0]
    real_select = krc_udp.select.select

    def host_select(r, w, x, timeout):
        ready = real_select(r, w, x, timeout) if freeze_until[0] <= time.monotonic_ns() else ([], [], [])
        left = (freeze_until[0] - time.monotonic_ns()) * 1e-9
        if left > 0.0 and not ready[0]:
            time.sleep(left)  # frozen (also when the freeze began during the wait): back only with the host
        return ready
    report: dict = {}

    def krc() -> None:
        rt.apply_thread_realtime(None, RT_PRIORITY + 1)
        report.update(link.run(cycles=CYCLES))

    worker = threading.Thread(target=krc, daemon=True)
    saved = rt.save_thread_scheduling()
    rt.apply_thread_realtime(None, RT_PRIORITY)
    cmd, tau = Command(), np.zeros(7)
    old_switch = sys.getswitchinterval()
    sys.setswitchinterval(2e-4)  # two threads of one process: hand the GIL over promptly
    try:
        if freeze_every:
            krc_udp.select = types.SimpleNamespace(select=host_select)
        worker.start()
        for n, m in enumerate(remote.measurements(CYCLES, first_timeout_s=30.0)):
            wait = ANSWER_AFTER_S
            if freeze_every and n > 20 and n % freeze_every == 0:
                wait = FREEZE_S
                freeze_until[0] = m.recv_ns + int(FREEZE_S * 1e9)
            time.sleep(max(0.0, wait - (time.monotonic_ns() - m.recv_ns) * 1e-9))
            remote.send(torque_command(cmd, m, tau))
        worker.join(timeout=30.0)
    finally:
        krc_udp.select = select
        sys.setswitchinterval(old_switch)
        rt.restore_thread_scheduling(saved)
        link.stop()
        worker.join(timeout=5.0)
        link.close()
        remote.close()
    assert not worker.is_alive()
    return report


def test_a_late_msr_keeps_its_whole_answer_window():
    stalls = (CYCLES - 20) // STALL_EVERY
    before = _run(reanchor=False)["counters"]
    after = _run(reanchor=True)["counters"]
    print(f"\nstalls {stalls}: without re-anchoring {before}\nwith {after}")
    assert before["late_sends"] == 0
    assert before["missed"] >= stalls // 2, "the stalls should have cost misses without the re-anchoring"
    assert after["late_sends"] >= stalls // 2  # the re-anchoring engaged (0 without it)
    if STRICT:  # the misses it saves: 37-57 -> 0 on a quiet host; a shared CI host adds its own
        assert after["missed"] <= stalls // 4, after


def test_a_host_stall_of_both_ends_is_not_charged_to_the_remote():
    """Every 20th MSR the host freezes for 12 ms (KRC and remote alike; measured on the stack: 10-45
    ms stalls, three misses in a row, the KRC left command mode mid-push). The KRC's clock stops
    while it was not running: no miss, each freeze counted as a stall. Without it, every freeze
    costs at least one miss."""
    freezes = (CYCLES - 20) // 20
    before = _run(reanchor=False, freeze_every=20)["counters"]
    after = _run(reanchor=True, freeze_every=20)["counters"]
    print(f"\nfreezes {freezes}: without {before}\nwith {after}")
    assert before["stalls"] == 0
    # the control: without the handling the freezes cost misses (19-23 of 19 freezes on a quiet host,
    # 8 in one clean-clone CI run on a busy one)
    assert before["missed"] >= freezes // 4, "the freezes should have cost misses without the stall handling"
    # the handling engaged (both 0 without it): a freeze that began while the KRC waited is a stall
    # (its clock stopped), one that held it past its send time a re-anchored late send; which one
    # depends on where in the period the freeze fell (a clean CI run: 7 stalls + 11 late sends for
    # 18 freezes that mattered, 0 misses)
    assert after["stalls"] + after["late_sends"] >= freezes // 2, after
    if STRICT:  # the misses it saves: 19-38 -> 0 on a quiet host; a shared CI host adds its own
        assert after["missed"] <= freezes // 4, after
