"""``anycontact bench emulator``: how fast and how punctual the in-process emulator is.

Figures (printed, and written as JSON to ``.bench/emulator.json`` or ``--out``):

* ``host`` — the host's speed (seconds for ``sum(range(10**7))``, median of 3; ~0.3 s on the
  project's 2-core machines), the 1-minute load average before and after, the CPU count: timing
  figures mean nothing without them (other work on the machine lowers every wall-clock figure).
* ``lockstep`` at 5 ms and 1 ms — real-time factor of :class:`anycontact.hal.sim.backend.SimBackend`
  in lock-step pacing: KRC seconds simulated per wall second, with a remote that answers every
  measurement in joint impedance (strategy 30, 200 Nm/rad, damping 0.7, mirrored positions) while
  a scenario's human pushes the arm, elastic joints, torque loop (parameter file's 4 kHz) and
  friction observer on. Also wall and CPU (this thread's) time per period p50/p99 and how many
  periods were in command mode (the run is only valid if nearly all are: a braked arm is cheaper).
  Targets: ≥ 20x at 5 ms, ≥ 5x at 1 ms.
* ``realtime`` at 5 ms — SimBackend in real-time pacing: CPU per period (p50/p99, this thread's
  whole loop: emulator, pacing waits, the trivial remote), target p50 ≤ 250 µs; how late each
  measurement is released after its absolute deadline (the in-process "send jitter"), target
  p99 ≤ 200 µs. The UDP path (``hal/sim/krc_udp.py``) is measured by ``anycontact bench udp``.
  No I/O, Zenoh or GC is in this loop, yet its CPU per period is 2-4x the lock-step figure: after
  each sleep the caches are cold and the core itself runs slower for hundreds of µs (measured on
  the project's 2-core VMs: a tiny cache-resident Python loop takes 4x its back-to-back time right
  after a 4 ms sleep and still 2x some 300 µs later; the emulator's step 3-4x, compiled kernels
  about 2x). Every µs of per-period work costs 2-4 µs here, so the lever is less work per period,
  above all fewer Python-level calls (each numpy call or Python method costs ~15-30 µs right after a
  sleep however little it computes). The figure also counts the sleep itself (the clock_nanosleep
  call, absolute deadline, ~20-35 µs of kernel CPU per period on these VMs) and the spin of the last
  ``SPIN_NS`` = 20 µs before the deadline. The sleep wakes up ~20-30 µs after the time asked for
  (SCHED_FIFO, timer slack 1 µs), so the former 50 µs spun ~25 µs every period (mean, per-part
  breakdown, load 2): on alternate periods of one run (50 / 20 / 0 µs, host 0.23 s, load 0.9)
  135-151 / 107-132 / 106-131 µs p50 per period, release lateness p99 21-33 / 51-68 / 72-82 µs (the
  target is 200). Spinning
  longer before the work (50 µs to 1 ms, measured) does not lower the work's post-wake cost: a
  compute-only loop is only ~20 % slower after a sleep, so it is the caches, not the clock.
  The ``floor`` printed with it is the same pacing with no work at all (sleep to each absolute
  deadline and spin, as SimBackend does, for 2 s): what the figure cannot go below on this host now.
  A compiled call is not free either: numba dispatches on every argument's type, ~0.4 µs per array
  argument warm on these VMs (a 40-array call 18.7 µs against 2.2 µs for one; 39 against 18 µs
  after a sleep), so the per-period kernels take their scratch arrays as one buffer
  (``hal/sim/scratch.py``) and their other never-rebound arrays through one address table
  (``common/array_table.py``: the integrator's call 61.6 -> 51.0 µs, the measurement's 37.1 -> 20.6 µs,
  the command's targets 20.1 -> 13.8 µs, its check 21.2 -> 15.8 µs, the virtual human's update with
  the hand on a contact 23.8 -> 18.1 µs after a sleep, measured on alternate periods of one run;
  enum members the KRL program compares with every period looked up once: 13.1 -> 9.8 µs), and a
  kernel with many array arguments can cost more than the Python it replaces (a compiled FRI
  statistics with 13 was slower after a sleep than the Python one). The compiled period writes the
  link bodies' kinematics itself instead of a ``mj_kinematics`` call and a qpos copy per period (on
  alternate periods of one run, host 0.23 s, load 13-15: 324 -> 297 µs p50 per period), and the
  virtual hand's approach is one compiled call instead of numpy's surface geometry (approach periods
  503 -> 321 µs p50, withdrawal 354 -> 305 µs, host 0.21 s, load 12; 0.5 s of every push). Writing
  the answer straight into the emulator's command (one Command copy less) measured 2-4 µs, within
  the noise, and was left out. A command-mode period in a joint strategy is one compiled call
  (``hal/sim/command_period.py``: FRI statistics, command copy, check, KRL request test, targets,
  hand placement, physics, measurement with the KRL outputs; Python only for decisions): on
  alternate periods of one run against the step-by-step path (host 0.16-0.20 s, load 1.7-2.3)
  188-231 against 224-277 µs p50, 315-335 against 368-393 µs p99; whole bench runs alternated with
  main's (host 0.17 s, load 1.1-1.8) 161-217 against 188-222 µs p50, lock-step 5 ms 49 against 57-60
  µs per period (RTF 92x against 77-79x), 1 ms 26 against 35 µs (33x against 25x). The FRI
  statistics compiled on their own (``FriLinkStatistics.record``: one call and ``adopt``) cost ~7 µs
  more after a sleep than the old Python code (31 against 24 µs), which the UDP KRC's
  ``record_answer`` pays; inside the period's call only ``adopt`` is left (~5 µs).
  Outside that compiled call a real-time period spent (per-part breakdown by wrappers, SCHED_FIFO,
  load 2, means; each wrapper adds ~2-3 µs): the answer's copy and stamp 14 + 2 µs (six numpy
  operations), the rest of ``send`` ~10, the emulator's Python around its call ~25 (the virtual
  human's update 7-9, the FRI statistics' ``adopt``, the measurement's scalar fields), ``receive``
  60 (the sleep 19, the spin 24, the release's bookkeeping ~15), the trivial remote's ``np.add`` ~9;
  the compiled call itself 73 (38 warm). Now the answer is copied and stamped by one compiled call
  (``command_period.copy_stamped_at``: 12-27 µs less p50 on alternate pairs of periods, load
  1.9-2.4), ``receive`` is one Python call with the wait and the release inline, the spin is 20 µs,
  and a virtual hand that stays still is not placed again (periods without a contact 5-20 µs less).
  On alternate pairs of periods of one run against the former backend (spin 50 µs, Python copy;
  host 0.25 s, load 3.2-3.7): 190 / 142 / 204 -> 146 / 112 / 159 µs p50; against the former backend
  and virtual human together (host 0.25-0.43 s, load 1.8-1.9): 198 / 242 / 227 / 241 -> 155 / 196 /
  182 / 203 µs p50, release lateness p99 19-53 -> 27-91 µs. Whole bench runs alternated with the
  former code (host 0.23-0.29 s): load 3.9-4.8 (two busy loops and a full sim stack beside)
  208 / 205 / 223 against 170 / 272 / 167 µs p50 (the 272: a run with 4 skipped periods and release
  lateness p99 1.9 ms, the host stalled it), load 1.7-2.0 153 / 191 / 166 against 179 / 123 / 139 µs;
  the floor 47-56 -> 23-31 µs.
* ``profile`` — the emulator's CPU per period split into its parts (5 ms lock-step, command mode,
  pushes), and the same for ``--reference`` runs of the reference integrator when asked for.
"""

from __future__ import annotations

import os
import platform
import time

import numpy as np

from anycontact.bench import write_report
from anycontact.common import rt
from anycontact.common.cli_help import parser as cli_parser
from anycontact.hal.interface import TORQUE_MODE_FLAGS, Command, FriState, Strategy
from anycontact.hal.sim.backend import TIMER_SLACK_NS, SimBackend
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.lockstep import ImpedanceHold

RTF_TARGETS = {0.005: 20.0, 0.001: 5.0}
CPU_P50_TARGET_US = 250.0
JITTER_P99_TARGET_US = 200.0


def host_speed_s() -> float:
    """Median of 3 timings of ``sum(range(10**7))`` [s] (the project's host-speed yardstick)."""
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        sum(range(10**7))
        runs.append(time.perf_counter() - t0)
    return float(np.median(runs))


def _percentiles_us(x_ns: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(x_ns, 50) / 1e3), "p99": float(np.percentile(x_ns, 99) / 1e3),
            "max": float(x_ns.max() / 1e3)}  # fmt: skip


def _remote_cycle(backend: SimBackend, seconds: float, period: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Answer every measurement for ``seconds`` of KRC time; wall and thread-CPU time per period [ns]."""
    cmd = Command()
    cmd.flags = TORQUE_MODE_FLAGS
    # joint impedance, positions mirrored: the pushed arm gives way but stays in command mode
    # (in pure torque mode a 15 N push drives it into the velocity limit and a brake stop)
    cmd.jnt_stiffness[:] = 200.0
    cmd.jnt_damping[:] = 0.7
    m = backend.receive(1.0)
    backend.request_command_mode(Strategy.JOINT_IMPEDANCE)
    n = round(seconds / period)
    wall, cpu = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    in_cmd = 0
    for k in range(n):
        t0, c0 = time.perf_counter_ns(), time.thread_time_ns()
        m.mirrored_jnt_pos(cmd.jnt_pos)
        backend.send(cmd)
        m = backend.receive(1.0)
        wall[k], cpu[k] = time.perf_counter_ns() - t0, time.thread_time_ns() - c0
        in_cmd += m.state == FriState.CMD
    return wall, cpu, in_cmd


def bench_lockstep(seconds: float, period: float, scenario: str | None, loop_hz: float | None = None,
                   integrator: str = "compiled") -> dict:  # fmt: skip
    cfg = EmulatorConfig(period_s=period, scenario=scenario, torque_loop_hz=loop_hz, integrator=integrator)
    with SimBackend(cfg, pacing="lockstep") as b:
        _remote_cycle(b, 0.2, period)  # warm-up (loads the compiled integrator)
    with SimBackend(cfg, pacing="lockstep") as b:
        t0 = time.perf_counter()
        wall, cpu, in_cmd = _remote_cycle(b, seconds, period)
        total = time.perf_counter() - t0
    sim = len(wall) * period
    return {
        "period_s": period,
        "integrator": integrator,
        "scenario": scenario,
        "torque_loop_hz": loop_hz or "parameter file",
        "simulated_s": sim,
        "wall_s": total,
        "real_time_factor": sim / total,
        # the same from the median period: what the emulator does when the host leaves it alone
        "real_time_factor_median_period": period / float(np.percentile(wall, 50) * 1e-9),
        "target_real_time_factor": RTF_TARGETS.get(period),
        "periods_in_command_mode": int(in_cmd),
        "periods": len(wall),
        "wall_per_period_us": _percentiles_us(wall),
        "cpu_per_period_us": _percentiles_us(cpu),
    }


def realtime_floor(seconds: float, period: float) -> dict[str, float]:
    """Thread-CPU per period [µs] of SimBackend's real-time wait alone (sleep to the absolute deadline,
    spin the last ``SPIN_NS``, timer slack as in real-time pacing), no emulator: the floor of
    :func:`bench_realtime`'s CPU figure in this process and on this host now."""
    rt.set_timer_slack(TIMER_SLACK_NS)
    period_ns = round(period * 1e9)
    n = round(seconds / period)
    cpu = np.zeros(n, dtype=np.int64)
    t0 = time.monotonic_ns()
    for k in range(n):
        c0 = time.thread_time_ns()
        SimBackend._sleep_until(t0 + (k + 1) * period_ns)
        cpu[k] = time.thread_time_ns() - c0
    return _percentiles_us(cpu)


def bench_realtime(seconds: float, period: float, scenario: str | None, loop_hz: float | None = None) -> dict:
    cfg = EmulatorConfig(period_s=period, scenario=scenario, torque_loop_hz=loop_hz)
    floor = realtime_floor(2.0, period)
    with SimBackend(cfg, pacing="realtime") as b:
        _wall, cpu, in_cmd = _remote_cycle(b, seconds, period)
        late = b.lateness_ns[: min(b.n_released, len(b.lateness_ns))] * 1e-3
        faults = b.faults
    return {
        "period_s": period,
        "released": len(late),
        "periods_in_command_mode": int(in_cmd),
        "cpu_per_period_us": _percentiles_us(cpu),
        "floor_cpu_per_period_us": floor,
        "target_cpu_p50_us": CPU_P50_TARGET_US,
        "send_lateness_us": {
            "p50": float(np.percentile(late, 50)),
            "p99": float(np.percentile(late, 99)),
            "max": float(late.max()),
        },
        "target_p99_us": JITTER_P99_TARGET_US,
        "skipped_periods": faults["skipped_periods"],
        "late_answers": faults["late_answers"],
    }


def profile(seconds: float, period: float, scenario: str | None, integrator: str = "compiled") -> dict:
    """Thread-CPU per period of each part of :meth:`LwrEmulator.step` (5 ms, command mode, pushes).

    The parts are timed by wrapping the emulator's components (the wrapper's own cost, ~1 µs per
    call, is in the figures); ``other`` is what :meth:`LwrEmulator.step` does outside them."""
    emu = LwrEmulator(EmulatorConfig(period_s=period, scenario=scenario, integrator=integrator))
    for _ in range(20):  # load the compiled code before anything is timed
        emu.step(None, None)
    emu.reset()
    acc: dict[str, int] = {}

    def wrap(obj: object, name: str, key: str) -> None:
        f = getattr(obj, name)

        def timed(*a, **k):
            t0 = time.thread_time_ns()
            r = f(*a, **k)
            acc[key] = acc.get(key, 0) + time.thread_time_ns() - t0
            return r

        setattr(obj, name, timed)

    parts = [
        (emu.link, "record", "FRI statistics and quality"),
        (emu, "_check", "command check"),
        (emu, "_command_period", "compiled command period: copy, check, targets, physics, measurement"),
        (emu.program, "tick", "KRL program"),
        (emu.setpoints, "from_command", "period targets from the command"),
        (emu.human, "update", "virtual human: contacts, visuals"),
        (emu.integrator, "integrate", f"integrator ({integrator}): torque loop, human forces, physics"),
        (emu.builder, "measure", "limit check, measurement: sensors, nominal model, residual, TCP wrench"),
    ]
    for obj, name, key in parts:
        wrap(obj, name, key)
    hold = ImpedanceHold()
    m = emu.measurement
    n = round(seconds / period)
    total = 0
    for _ in range(n):
        cmd = hold.answer(m)
        c0 = time.thread_time_ns()
        m = emu.step(cmd, 2e-4)
        total += time.thread_time_ns() - c0
    out = {key: acc.get(key, 0) / n / 1e3 for _, _, key in parts}
    out["other (step bookkeeping, measurement fields)"] = total / n / 1e3 - sum(out.values())
    out["total"] = total / n / 1e3
    ticks = n * emu.n_sub // emu.loop_decimation
    return {"period_s": period, "integrator": integrator, "cpu_us_per_period": out,
            "ticks_per_period": ticks // n}  # fmt: skip


def main(argv: list[str]) -> int:
    ap = cli_parser("anycontact bench emulator", __doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="KRC seconds per lock-step run (default 10)")
    ap.add_argument("--rt-seconds", type=float, default=5.0, help="seconds in real-time pacing (default 5)")
    ap.add_argument("--scenario", default="paper_impedance_pushes", help="virtual-human scenario ('none' = nobody)")
    ap.add_argument("--out", default=".bench/emulator.json", help="JSON output path")
    ap.add_argument("--rt-priority", type=int, default=0, help="SCHED_FIFO priority for the run (0 = SCHED_OTHER)")
    ap.add_argument("--torque-loop-hz", type=float, default=None, help="torque-loop rate (default: parameter file)")
    ap.add_argument("--cpus", type=int, nargs="*", default=None, help="pin the benchmark to these CPUs")
    ap.add_argument("--reference", action="store_true", help="also profile the reference integrator (slow)")
    args = ap.parse_args(argv)
    scenario = None if args.scenario in ("", "none") else args.scenario
    setup = rt.apply(args.cpus, args.rt_priority or None)
    print("; ".join(setup))
    load0, speed = os.getloadavg()[0], host_speed_s()
    print(f"host: sum(range(10**7)) {speed:.3f} s, load (1 min) {load0:.2f} on {os.cpu_count()} CPUs")

    lock = {}
    for period in (0.005, 0.001):
        r = bench_lockstep(args.seconds, period, scenario, args.torque_loop_hz)
        lock[f"{period * 1e3:g}ms"] = r
        print(
            f"lockstep  {period * 1e3:g} ms: real-time factor {r['real_time_factor']:.1f}x (target >= "
            f"{RTF_TARGETS[period]:.0f}x; {r['real_time_factor_median_period']:.1f}x at the median period); "
            f"CPU/period p50 {r['cpu_per_period_us']['p50']:.0f} us p99 {r['cpu_per_period_us']['p99']:.0f} us; "
            f"{r['periods_in_command_mode']}/{r['periods']} periods in command mode"
        )
    rtres = bench_realtime(args.rt_seconds, 0.005, scenario, args.torque_loop_hz)
    lat, cpu, floor = rtres["send_lateness_us"], rtres["cpu_per_period_us"], rtres["floor_cpu_per_period_us"]
    print(
        f"realtime  5 ms: CPU/period p50 {cpu['p50']:.0f} us p99 {cpu['p99']:.0f} us (target p50 <= "
        f"{CPU_P50_TARGET_US:.0f} us; floor, the pacing alone: p50 {floor['p50']:.0f} us); "
        f"release lateness p50 {lat['p50']:.1f} us p99 {lat['p99']:.1f} us "
        f"(target p99 <= {JITTER_P99_TARGET_US:.0f} us); skipped periods {rtres['skipped_periods']}"
    )
    prof = [profile(min(args.seconds, 5.0), 0.005, scenario)]
    if args.reference:
        prof.append(profile(min(args.seconds, 5.0), 0.005, scenario, "reference"))
    for p in prof:
        print(f"profile ({p['integrator']} integrator), CPU per 5 ms period:")
        for k, v in p["cpu_us_per_period"].items():
            print(f"  {k:<62} {v:8.1f} us")
    load1 = os.getloadavg()[0]
    result = {
        "benchmark": "emulator",
        "host": {
            "machine": platform.machine(),
            "cpus": os.cpu_count(),
            "speed_sum_range_1e7_s": speed,
            "loadavg_1min_at_start": load0,
            "loadavg_1min_at_end": load1,
            "setup": setup,
        },
        "lockstep": lock,
        "realtime": rtres,
        "profile": prof,
        "targets_met": {
            "lockstep_rtf_5ms": lock["5ms"]["real_time_factor"] >= RTF_TARGETS[0.005],
            "lockstep_rtf_1ms": lock["1ms"]["real_time_factor"] >= RTF_TARGETS[0.001],
            "realtime_cpu_p50": cpu["p50"] <= CPU_P50_TARGET_US,
            "realtime_p99": lat["p99"] <= JITTER_P99_TARGET_US,
        },
    }
    out = write_report(args.out, result)
    print(f"host load (1 min) {load1:.2f} at the end; written {out}")
    return 0
