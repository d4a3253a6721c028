"""The benchmark commands themselves: they run, measure something real and write their JSON.

Figures are never asserted here (benchmarks report latency; CI is a noisy shared machine), only
that the measurement happened: every ping of a hop benchmark answered or counted as lost."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import pytest
from repo import REPO_ROOT

from anycontact.bench.loop import parse_override


# two processes, a Zenoh session and UDP sockets, and most pings answered within the period: an
# integration test (3.11's run, on a machine it has to itself), not one of every Python's unit tests
@pytest.mark.integration
def test_bench_hop_measures_udp_and_zenoh_between_two_processes_in_alternating_turns(tmp_path) -> None:
    out = tmp_path / "hop.json"
    transports = ("udp", "zenoh", "zenoh-direct", "zenoh-local-direct")
    run = subprocess.run([sys.executable, "-m", "anycontact", "bench", "hop", "--seconds", "1", "--rounds", "2",
                          "--transports", ",".join(transports), "--out", str(out)], cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stderr[-2000:]
    res = json.loads(out.read_text())
    for transport in transports:
        r = res["transports"][transport]
        assert "error" not in r, r
        assert r["turns"] == 2 and "rtt_ns" not in r  # two turns of 100 pings, raw RTTs not in the JSON
        assert r["echoed_in_period"] + r["lost_or_late"] == r["sent"] == 200
        assert r["echoed_in_period"] >= 100  # most pings came back within the period
        s = r["one_way_us"]
        assert 0 < s["p50"] <= s["p99"] <= s["max"]
    assert "udp" in run.stdout and "zenoh" in run.stdout


def test_bench_loop_override_parses_service_key_json_value() -> None:
    assert parse_override("robot.send_in_callback=false") == ("robot", "send_in_callback", False)
    assert parse_override("robot.deadline_s=0.003") == ("robot", "deadline_s", 0.003)
    assert parse_override("controller.law=joint_damping") == ("controller", "law", "joint_damping")
    for bad in ("robot=1", "send_in_callback=false", ".x=1", "robot.=1"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_override(bad)


def test_bench_loop_analysis_times_each_miss_fallback_from_its_deadline() -> None:
    """A miss's fallback is timed from the deadline (latency - deadline), over the misses only;
    in-time cycles stay out of it and out of the hops' figures for misses; no miss, no figure."""
    from anycontact.bench.loop import analyse
    from anycontact.common import messages as m

    def cycle(seq: int, latency_us: float, met: bool) -> m.CycleTiming:
        stamps = m.Stamps(meas_recv=10**9 + seq * 5_000_000)
        stamps.cmd_sent = stamps.meas_recv + round(latency_us * 1e3)
        return m.CycleTiming(seq=seq, stamps=stamps, latency=round(latency_us * 1e3), deadline=3_000_000,
                             deadline_met=met, commanding=True, fallback=not met,
                             fallback_reason="" if met else "missing")

    items = [cycle(1, 800.0, True), cycle(2, 3_250.0, False), cycle(3, 900.0, True), cycle(4, 3_050.0, False)]
    r = analyse(items, 0.005)
    assert r["deadline_misses"] == 2 and r["miss_reasons"] == {"missing": 2}
    fb = r["fallback_after_deadline_us"]
    assert fb["n"] == 2 and fb["max"] == pytest.approx(250.0) and fb["p50"] == pytest.approx(150.0)
    assert analyse([cycle(1, 800.0, True)], 0.005)["fallback_after_deadline_us"] is None


@pytest.mark.integration  # a child process and its CPU share over a 1.5 s window
def test_bench_loop_cpu_share_per_service_from_proc() -> None:
    """``bench loop``'s CPU per service: a child named as a service that burns CPU shows under its
    name, a share of one core between 0 and 100 %, and the root process as ``launcher``."""
    import os
    import subprocess
    import sys
    import time

    from anycontact.bench.loop import cpu_percent, cpu_ticks

    burn = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.6: pass\ntime.sleep(5)"
    child = subprocess.Popen([sys.executable, "-c", burn, "anycontact.services.run_service", "burner"])
    try:
        before, t0 = cpu_ticks(os.getpid()), time.monotonic()
        time.sleep(1.5)
        share = cpu_percent(before, cpu_ticks(os.getpid()), time.monotonic() - t0)
    finally:
        child.kill()
        child.wait()
    assert "launcher" in share and "burner" in share
    assert 10.0 < share["burner"] <= 105.0  # it burned up to 0.6 s of the 1.5 s window


def test_host_speed_trace_samples_the_probe_through_a_run() -> None:
    import time

    from anycontact.bench._host import HostSpeedTrace, trace_line

    with HostSpeedTrace(interval_s=0.05) as trace:
        time.sleep(0.4)
    s = trace.summary()
    assert s["samples"] >= 3
    assert 0 < s["p10_us"] <= s["p50_us"] <= s["p90_us"] <= s["max_us"] and s["cpu_p50_us"] > 0
    assert "samples" in trace_line(s)
    with HostSpeedTrace(interval_s=10.0) as idle:  # stopped before its first sample
        pass
    assert idle.summary() == {"samples": 0} and trace_line(idle.summary()) == "host probe: no sample"
