"""``anycontact bench stalls``: which part of the machine stops the real-time processes, and for how long.

One worker process per CPU, pinned to it, SCHED_FIFO 99 when permitted (above every service), wakes
every ``--period`` on an absolute schedule and records each wake-up later than ``--threshold``. Per
late wake-up it records two more figures, which tell the two kinds of stall on this host apart:

* ``run_delay``: how long the worker was runnable but not running (``/proc/thread-self/schedstat``,
  2nd field). Large (≈ the lateness) = **in-guest**: the kernel ran something above SCHED_FIFO 99 on
  that CPU. On Linux 6.12+ that is the fair deadline server, which gives normal (SCHED_OTHER) tasks
  50 ms per 1 s per CPU once SCHED_FIFO work has kept them from running: every SCHED_FIFO thread
  of that CPU then stops for up to 50 ms while the other CPU runs on. ``sched_rt_runtime_us = -1``
  does not turn it off (measured); its knobs are in debugfs.
* ``steal``: the CPU's steal time over the event (``/proc/stat``, 10 ms ticks). Run delay ≈ 0 and
  steal > 0 = **hypervisor**: the vCPU was not running at all; usually both vCPUs at once (the VM's
  host-side CPU quota), which no setting in the VM can avoid.

Measured on the 2-core VM (Linux 6.18; load average 6-15 from other engineers' builds and stacks,
the host one-liner 0.4-1.1 s): hypervisor stalls of 3-10 ms every ~100 ms on both vCPUs together,
up to 22-30 ms; in-guest 50 ms blackouts of one CPU at a time whenever a SCHED_FIFO process kept a
CPU busy (a synthetic SCHED_FIFO load 90 % of every 10 ms on one CPU next to a normal busy task:
7 blackouts of 46-51 ms in 8 s on that CPU; at 60 %: one of 53 ms; without SCHED_FIFO load: none in 30 s;
the same load an hour later, at a lower load average, made none: when the server steps in depends on
more than this one CPU's load).

Prints per CPU: wake-ups, late wake-ups, worst lateness, in-guest / hypervisor counts and the worst of
each, and how many late wake-ups of one CPU overlapped one of the other (whole-VM stalls). Writes
``.bench/stalls.json`` (or ``--out``) with every event on the monotonic clock (``t_ns``: the planned
wake-up), so a run's deadline misses can be matched against them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from anycontact.bench import bench_parser, write_report
from anycontact.common.rt import apply_thread_realtime, restore_thread_scheduling, save_thread_scheduling

_TICK_NS = 10**9 // os.sysconf("SC_CLK_TCK")


def _steal_ns(cpu: int) -> int:
    """Steal time of ``cpu`` so far [ns] (``/proc/stat``, 8th value of its line)."""
    with open("/proc/stat") as f:
        for line in f:
            if line.startswith(f"cpu{cpu} "):
                return int(line.split()[8]) * _TICK_NS
    return 0


def _run_delay_ns(fd: int) -> int:
    return int(os.pread(fd, 128, 0).split()[1])


def worker(cpu: int, seconds: float, period_ns: int, threshold_ns: int) -> dict:
    """Pinned to ``cpu``, SCHED_FIFO 99 if permitted: every late wake-up with its run delay and steal.
    The calling thread's CPU set and scheduling are restored at the end."""
    saved = save_thread_scheduling()
    status = apply_thread_realtime(cpu, 99)
    fifo = status["sched_fifo"] is not None
    fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
    events: list[list[int]] = []
    n = worst = 0
    t_end = time.monotonic_ns() + int(seconds * 1e9)
    target = time.monotonic_ns()
    rd = _run_delay_ns(fd)
    steal, k = _steal_ns(cpu), 0
    try:
        while True:
            target += period_ns
            wait = target - time.monotonic_ns()
            if wait > 0:
                time.sleep(wait / 1e9)
            now = time.monotonic_ns()
            late = now - target
            n += 1
            worst = max(worst, late)
            rd_now = _run_delay_ns(fd)
            if late > threshold_ns:
                steal_now = _steal_ns(cpu)
                events.append([target, late, rd_now - rd, steal_now - steal])
                steal, k = steal_now, 0
                target = now  # re-anchor: one event per stall
            rd = rd_now
            k += 1
            if k >= 50:  # the steal baseline every 50 wake-ups (reading /proc/stat costs ~50 µs)
                steal, k = _steal_ns(cpu), 0
            if now >= t_end:
                break
    finally:
        os.close(fd)
        restore_thread_scheduling(saved)
    return {"cpu": cpu, "sched_fifo_99": fifo, "wakeups": n, "worst_us": worst // 1000, "events": events}


def summarize(workers: list[dict]) -> dict:
    """Per CPU: counts and worst of each kind; whole-VM overlaps between CPUs."""
    out = {}
    for w in workers:
        ev = w["events"]
        in_guest = [e for e in ev if e[2] > e[1] // 2]
        hyper = [e for e in ev if e[2] <= e[1] // 2]
        others = [e for v in workers if v["cpu"] != w["cpu"] for e in v["events"]]
        overlap = sum(any(o[0] < e[0] + e[1] and e[0] < o[0] + o[1] for o in others) for e in ev)
        out[f"cpu{w['cpu']}"] = {
            "wakeups": w["wakeups"], "late": len(ev), "worst_us": w["worst_us"],
            "in_guest": len(in_guest), "in_guest_worst_us": max((e[1] for e in in_guest), default=0) // 1000,
            "hypervisor": len(hyper), "hypervisor_worst_us": max((e[1] for e in hyper), default=0) // 1000,
            "overlapping_other_cpu": overlap, "sched_fifo_99": w["sched_fifo_99"],
        }
    return out


def main(argv: list[str]) -> int:
    ap = bench_parser("stalls", "late wake-ups of a SCHED_FIFO 99 sleeper per CPU: in-guest (run delay) or "
                                "hypervisor (steal)")
    ap.add_argument("--seconds", type=float, default=30.0, help="how long to watch [s]")
    ap.add_argument("--period", type=float, default=1e-3, help="wake-up period [s]")
    ap.add_argument("--threshold", type=float, default=2e-3, help="a wake-up later than this is an event [s]")
    ap.add_argument("--worker", type=int, default=None, help=argparse_hidden())
    a = ap.parse_args(argv)
    period_ns, threshold_ns = int(a.period * 1e9), int(a.threshold * 1e9)
    if a.worker is not None:
        print(json.dumps(worker(a.worker, a.seconds, period_ns, threshold_ns)), flush=True)
        return 0
    cpus = sorted(os.sched_getaffinity(0))
    load0 = os.getloadavg()
    procs = [subprocess.Popen([sys.executable, "-m", "anycontact", "bench", "stalls", "--worker", str(c),
                               "--seconds", str(a.seconds), "--period", str(a.period),
                               "--threshold", str(a.threshold)], stdout=subprocess.PIPE, text=True)
             for c in cpus]
    workers = []
    for p in procs:
        out, _ = p.communicate()
        if p.returncode == 0 and out.strip():
            workers.append(json.loads(out.strip().splitlines()[-1]))
    summary = summarize(workers)
    print(f"stalls over {a.seconds:.0f} s (threshold {a.threshold * 1e3:.1f} ms, load average "
          f"{load0[0]:.1f} -> {os.getloadavg()[0]:.1f}):")
    for cpu, s in summary.items():
        print(f"  {cpu}: {s['late']} late of {s['wakeups']} wake-ups, worst {s['worst_us']} us; in-guest "
              f"{s['in_guest']} (worst {s['in_guest_worst_us']} us), hypervisor {s['hypervisor']} "
              f"(worst {s['hypervisor_worst_us']} us); {s['overlapping_other_cpu']} overlapping the other CPU"
              + ("" if s["sched_fifo_99"] else "  [SCHED_FIFO refused: in-guest figures include normal preemption]"))
    path = write_report(a.out, {"seconds": a.seconds, "period_s": a.period, "threshold_s": a.threshold,
                                "load_avg_start": load0, "summary": summary,
                                "events": {f"cpu{w['cpu']}": w["events"] for w in workers},
                                "event_fields": ["t_ns planned wake-up", "late_ns", "run_delay_ns", "steal_ns"]})
    print(f"report: {path}")
    return 0 if len(workers) == len(cpus) else 1


def argparse_hidden() -> str:
    import argparse

    return argparse.SUPPRESS
