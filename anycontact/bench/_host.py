"""What every benchmark reports about the host it ran on, so figures compare across machines.

- ``host_speed_s``: seconds for ``sum(range(10**7))`` in pure Python (median of 3): the project's
  yardstick of a host's Python speed (~0.3 s on the 2-core VMs it was developed on; a host twice as
  slow takes ~0.6 s);
- ``dynamics_floor_us``: one cycle of the rigid-body dynamics the estimator and the controller need
  from Pinocchio (CRBA, Coriolis matrix, generalized gravity: three calls), p50/p99 — the floor
  under any Python implementation of a stage on this host;
- the load average and the CPU count at the time.

A helper of the benchmarks, not one (the leading underscore keeps it out of ``anycontact bench``).
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from typing import Any

import numpy as np

#: the ``--idle-ms`` option of the compute benches (estimator, controller, robot)
IDLE_HELP = ("sleep this long [ms] before each timed cycle, as a service waits for its next message "
             "(default 0: back to back). On a shared 2-core VM an idle gap of a few ms leaves the caches to "
             "other work: the same cycle then costs several times its back-to-back figure, which is what the "
             "services see inside the full profile (e.g. 4.5 at a 5 ms period)")


IDLE_SPIN_HELP = ("with --idle-ms: wait by spinning on the clock instead of sleeping, so the thread keeps its core and "
                  "nothing else runs on it. On the project's KVM host (load ~6-10) the cycle after a 4.5 ms spin "
                  "costs about as much as after a 4.5 ms sleep (~130-160 vs ~35 us back to back): the loss grows "
                  "with the gap's length, not with who ran in it")


def spin_wait(seconds: float) -> None:
    """Busy-wait ``seconds`` on ``perf_counter`` (keeps the core; a measurement aid, never in a service)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


def per_call_us(fn: Any, calls: int, batch: int = 1000) -> dict[str, float]:
    """µs per call of ``fn()`` over ``calls`` calls timed in batches of ``batch``: the mean, the
    median batch and the worst batch (what a short stall does to one batch shows in the worst)."""
    per_batch = []
    for _ in range(max(1, calls // batch)):
        t0 = time.perf_counter_ns()
        for _ in range(batch):
            fn()
        per_batch.append((time.perf_counter_ns() - t0) / batch / 1e3)
    a = np.array(per_batch)
    return {"mean_us": round(float(a.mean()), 3), "median_us": round(float(np.median(a)), 3),
            "worst_batch_us": round(float(a.max()), 3)}


def host_speed_s(repeats: int = 3) -> float:
    """Median wall time [s] of ``sum(range(10**7))`` (pure Python)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sum(range(10**7))
        times.append(time.perf_counter() - t0)
    return float(statistics.median(times))


def dynamics_floor_us(cycles: int = 2000) -> dict[str, float]:
    """p50/p99 [µs] of Pinocchio's CRBA + Coriolis matrix + gravity for the LWR at varying states."""
    import pinocchio as pin

    from anycontact.common.lwr_model import build_pinocchio_model
    from anycontact.common.robot_params import load_robot_params

    params = load_robot_params()
    model = build_pinocchio_model(params)
    data = model.createData()
    rng = np.random.default_rng(0)
    qs = params.home_q + rng.uniform(-0.3, 0.3, (cycles, params.n))
    qds = rng.uniform(-0.5, 0.5, (cycles, params.n))
    out = np.empty(cycles)
    for i in range(cycles):
        t0 = time.perf_counter_ns()
        pin.crba(model, data, qs[i])
        pin.computeCoriolisMatrix(model, data, qs[i], qds[i])
        pin.computeGeneralizedGravity(model, data, qs[i])
        out[i] = time.perf_counter_ns() - t0
    us = out[cycles // 10:] / 1e3
    return {"p50_us": float(np.percentile(us, 50)), "p99_us": float(np.percentile(us, 99))}


def describe(with_floor: bool = True) -> dict[str, Any]:
    """The host section of a benchmark's JSON (and what :func:`line` prints)."""
    doc: dict[str, Any] = {
        "machine": platform.node(), "cpu": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
        "python": platform.python_version(), "load_average_1min": round(os.getloadavg()[0], 2),
        "host_speed_s": round(host_speed_s(), 3),
    }
    if with_floor:
        doc["dynamics_floor_us"] = {k: round(v, 1) for k, v in dynamics_floor_us().items()}
    return doc


def line(doc: dict[str, Any]) -> str:
    """One line for the console: host speed, load, floor."""
    text = (f"host: sum(range(10**7)) {doc['host_speed_s']:.3f} s (2x slower host: ~{2 * doc['host_speed_s']:.2f} s), "
            f"load {doc['load_average_1min']} on {doc['cpus']} CPUs")
    floor = doc.get("dynamics_floor_us")
    if floor:
        text += f"; Pinocchio dynamics floor p50 {floor['p50_us']:.1f} / p99 {floor['p99_us']:.1f} us per cycle"
    return text


class HostSpeedTrace:
    """The host's speed sampled through a run: every ``interval_s`` a fixed probe (20 products of two
    64x64 matrices into a preallocated result, ~0.2-0.7 ms here) after the sleep, timed in wall
    and thread-CPU time. On a shared VM the same probe's time moves by 2x over seconds with nothing
    else running, so a run's tail figures are read against the trace of that run (:meth:`summary`).
    A daemon thread of the benchmark's own process; ~0.05 % of a core at the default interval."""

    def __init__(self, interval_s: float = 1.0) -> None:
        import threading

        self.interval_s = interval_s
        self._stop = threading.Event()
        self._wall: list[float] = []
        self._cpu: list[float] = []
        self._thread = threading.Thread(target=self._run, name="host-speed", daemon=True)

    def _run(self) -> None:
        rng = np.random.default_rng(0)
        a, b, out = rng.random((64, 64)), rng.random((64, 64)), np.empty((64, 64))
        while not self._stop.wait(self.interval_s):
            w0, c0 = time.perf_counter_ns(), time.thread_time_ns()
            for _ in range(20):
                np.dot(a, b, out=out)
            self._cpu.append((time.thread_time_ns() - c0) / 1e3)
            self._wall.append((time.perf_counter_ns() - w0) / 1e3)

    def __enter__(self) -> HostSpeedTrace:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def summary(self) -> dict[str, float]:
        """The probe's wall time [µs] over the run: samples, p10 / p50 / p90 / max, and the thread-CPU
        p50 (wall well above CPU: the probe was preempted; both up together: the host ran slower)."""
        if not self._wall:
            return {"samples": 0}
        w = np.array(self._wall)
        return {"samples": len(w), "p10_us": round(float(np.percentile(w, 10)), 1),
                "p50_us": round(float(np.median(w)), 1), "p90_us": round(float(np.percentile(w, 90)), 1),
                "max_us": round(float(w.max()), 1), "cpu_p50_us": round(float(np.median(self._cpu)), 1)}


def trace_line(s: dict[str, float]) -> str:
    """One console line of a :meth:`HostSpeedTrace.summary`."""
    if not s.get("samples"):
        return "host probe: no sample"
    return (f"host probe (20 x 64x64 matmul, every s) p10/p50/p90/max {s['p10_us']:.0f}/{s['p50_us']:.0f}/"
            f"{s['p90_us']:.0f}/{s['max_us']:.0f} us (cpu p50 {s['cpu_p50_us']:.0f}; {s['samples']} samples)")
