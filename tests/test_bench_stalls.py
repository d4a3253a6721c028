"""``anycontact bench stalls``: the classification of late wake-ups and one short real run."""

from __future__ import annotations

import os

from anycontact.bench.stalls import summarize, worker


def test_late_wake_ups_are_told_apart_by_run_delay_and_overlap():
    ms = 1_000_000
    a = {"cpu": 0, "sched_fifo_99": True, "wakeups": 1000, "worst_us": 50_000, "events": [
        [100 * ms, 50 * ms, 49 * ms, 0],        # runnable but not running: in-guest (the fair server)
        [500 * ms, 8 * ms, 10_000, 10 * ms],   # not running at all, steal: hypervisor
    ]}
    b = {"cpu": 1, "sched_fifo_99": True, "wakeups": 1000, "worst_us": 9_000, "events": [
        [501 * ms, 9 * ms, 0, 10 * ms],        # the same hypervisor stall on the other vCPU
    ]}
    s = summarize([a, b])
    assert s["cpu0"]["in_guest"] == 1 and s["cpu0"]["in_guest_worst_us"] == 50_000
    assert s["cpu0"]["hypervisor"] == 1 and s["cpu0"]["hypervisor_worst_us"] == 8_000
    assert s["cpu0"]["overlapping_other_cpu"] == 1  # only the 8 ms one overlaps cpu1's
    assert s["cpu1"]["in_guest"] == 0 and s["cpu1"]["hypervisor"] == 1 and s["cpu1"]["overlapping_other_cpu"] == 1


def test_a_short_real_run_wakes_on_schedule_and_reports_every_event_completely():
    period_ns = 2_000_000
    before_policy, before_cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    w = worker(0, 0.5, period_ns, threshold_ns=1_000_000)
    # 250 planned wake-ups; a stall re-anchors the schedule and so drops some, never adds any
    assert 50 <= w["wakeups"] <= 251
    assert all(len(e) == 4 and e[1] > 1_000_000 and e[2] >= 0 and e[3] >= 0 for e in w["events"])
    assert os.sched_getscheduler(0) == before_policy and os.sched_getaffinity(0) == before_cpus  # restored
