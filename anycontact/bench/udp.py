"""``anycontact bench udp``: FRI round trip emulator <-> remote over loopback UDP, real-time pacing.

For each period (default 5 ms and 1 ms) an ``anycontact emulator`` subprocess plays the KRC in
real-time pacing and this process runs :class:`anycontact.hal.fri.remote.FriRemoteBackend` answering every
measurement with a torque-profile command (joint damping, q̇ from positions), in command mode.
Reported (µs): the round trip the KRC sees (MSR sent -> its CMD received, emulator clock), the
remote's own receive -> send time, the emulator's MSR send jitter (send time - deadline), and the
counts of missed periods and emulator overruns. Both ends use SCHED_FIFO when permitted
(``--rt-priority``, 0 = off). Writes ``.bench/udp.json`` (or ``--out``).
"""

from __future__ import annotations

import gc
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from anycontact.bench import add_rt_priority, bench_parser, write_report
from anycontact.common.paths import child_cwd
from anycontact.hal.fri.profiles import torque_command
from anycontact.hal.fri.remote import FriRemoteBackend
from anycontact.hal.interface import Command, FriState, Strategy


def _pct(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"n": 0}
    p50, p99 = np.percentile(x, [50, 99])
    return {"n": int(x.size), "p50": float(p50), "p99": float(p99), "max": float(x.max())}


def run_period(period_s: float, seconds: float, rt_priority: int, workdir: Path) -> dict:
    """One emulator run at ``period_s``; returns the figures of that run."""
    cycles = round(seconds / period_s)
    backend = FriRemoteBackend("127.0.0.1", 0, rt_priority=rt_priority or None, disconnect_periods=50)
    stats_path = workdir / f"emulator_{round(period_s * 1e6)}us.json"
    with backend:
        cmd = [sys.executable, "-m", "anycontact", "emulator", "--remote", f"127.0.0.1:{backend.port}",
               "--bind", "127.0.0.1:0", "--period", str(period_s), "--pacing", "realtime",
               "--cycles", str(cycles), "--stats-out", str(stats_path)]  # fmt: skip
        if rt_priority:
            cmd += ["--rt-priority", str(rt_priority)]
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        proc = subprocess.Popen(cmd, cwd=child_cwd(), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        try:
            out = Command()
            q_prev, qd, tau = np.zeros(7), np.zeros(7), np.zeros(7)
            in_cmd = np.zeros(cycles, dtype=bool)
            gc.collect()
            gc.freeze()
            for n, m in enumerate(backend.measurements(cycles, first_timeout_s=60.0)):
                if n:
                    np.subtract(m.msr_jnt_pos, q_prev, out=qd)
                    qd /= period_s
                q_prev[:] = m.msr_jnt_pos
                np.multiply(qd, -2.0, out=tau)
                backend.send(torque_command(out, m, tau))
                in_cmd[n] = m.state == FriState.CMD
                if n == 4:  # after the fifth answer
                    backend.request_command_mode(Strategy.JOINT_IMPEDANCE)
            gc.unfreeze()
            log, _ = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode != 0:
            raise RuntimeError(f"emulator failed at {period_s * 1e3:g} ms:\n{log.decode(errors='replace')}")
        report = json.loads(stats_path.read_text())
        answer = backend.answer_latency_us()
    c = report["counters"]
    return {
        "period_ms": period_s * 1e3,
        "cycles": report["cycles"],
        "command_mode_cycles": int(in_cmd.sum()),
        "rtt_us": report["rtt_us"],
        "remote_answer_us": _pct(answer),
        "msr_send_jitter_us": report["send_jitter_us"],
        "missed": c["missed"],
        "late_cmd": c["late_cmd"],
        "overruns": c["overruns"],
        "final_quality": report["emulator"]["quality"],
        "miss_counter": report["emulator"]["miss_counter"],
        "sched_fifo": backend.realtime.get("sched_fifo"),
    }


def main(argv: list[str]) -> int:
    p = bench_parser("udp", __doc__.splitlines()[0])
    p.add_argument("--periods", default="0.005,0.001", help="comma-separated sample periods [s]")
    p.add_argument("--seconds", type=float, default=10.0, help="run length per period [s]")
    add_rt_priority(p, 20, help="SCHED_FIFO priority of both ends, 0 = off")
    args = p.parse_args(argv)
    periods = [float(x) for x in args.periods.split(",") if x]
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_udp_") as tmp:
        for period in periods:
            runs.append(run_period(period, args.seconds, args.rt_priority, Path(tmp)))
    report = {
        "benchmark": "udp",
        "python": platform.python_version(),
        "cpus": os.cpu_count(),
        "load_avg": os.getloadavg(),
        "runs": runs,
    }
    print(f"FRI over loopback UDP, realtime pacing (µs: p50 / p99 / max), load average {os.getloadavg()[0]:.1f}")
    for r in runs:
        rtt, ans, jit = r["rtt_us"], r["remote_answer_us"], r["msr_send_jitter_us"]
        print(f"  T = {r['period_ms']:g} ms, {r['cycles']} cycles ({r['command_mode_cycles']} in command mode), "
              f"SCHED_FIFO {r['sched_fifo']}")  # fmt: skip
        for name, x in (("round trip (KRC)", rtt), ("remote answer", ans), ("MSR send jitter", jit)):
            if x.get("n"):
                print(f"    {name:<17} {x['p50']:8.1f} {x['p99']:8.1f} {x['max']:8.1f}")
        print(f"    missed {r['missed']}  late {r['late_cmd']}  overruns {r['overruns']}  "
              f"final quality {r['final_quality']}")  # fmt: skip
    write_report(args.out, report)
    print(f"written {args.out}")
    return 0
