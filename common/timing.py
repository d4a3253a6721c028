"""Latency and deadline statistics: a sliding window and a since-start histogram per series.

Used by the monitor, the benchmarks and the tests. Adding a sample is O(1) and allocation-free
(a preallocated ring buffer plus a log-spaced histogram); percentiles are computed on demand.
All values are nanoseconds unless stated otherwise.
"""

from __future__ import annotations

import bisect
import math
import time
from dataclasses import dataclass

import numpy as np

#: percentiles every report gives
PERCENTILES = (50.0, 99.0, 99.9)

# since-start histogram: 1 ns .. ~17 s, 64 bins per decade (relative resolution ~3.7 %)
_BINS_PER_DECADE = 64
_N_BINS = 10 * _BINS_PER_DECADE + 2


def _bin(x_ns: float) -> int:
    if x_ns < 1.0:
        return 0
    b = int(math.log10(x_ns) * _BINS_PER_DECADE) + 1
    return min(b, _N_BINS - 1)


def _bin_value(b: int) -> float:
    """Upper edge of bin ``b`` [ns] (a conservative percentile)."""
    if b == 0:
        return 1.0
    return 10.0 ** (b / _BINS_PER_DECADE)


class LatencySeries:
    """One latency series: sliding window of the last ``window`` samples and all-time histogram."""

    def __init__(self, window: int = 2000) -> None:
        self._ring = np.zeros(window, dtype=np.float64)
        self._n = 0  # samples ever added
        self._hist = np.zeros(_N_BINS, dtype=np.int64)
        self.max = 0.0
        self.sum = 0.0

    @property
    def count(self) -> int:
        return self._n

    def add(self, x_ns: float) -> None:
        self._ring[self._n % self._ring.size] = x_ns
        self._n += 1
        self._hist[_bin(x_ns)] += 1
        if x_ns > self.max:
            self.max = float(x_ns)
        self.sum += x_ns

    def window_values(self) -> np.ndarray:
        k = min(self._n, self._ring.size)
        return self._ring[:k] if self._n <= self._ring.size else self._ring

    def window_stats(self) -> dict[str, float]:
        """Exact percentiles of the values still in the window (see :func:`exact_stats`)."""
        return exact_stats(self.window_values())

    def total_stats(self) -> dict[str, float]:
        """Since start: percentiles from the histogram (upper bin edge, ≤ 3.7 % high), exact max."""
        if self._n == 0:
            return {"n": 0}
        cum = np.cumsum(self._hist)
        out = {"n": int(self._n), "max": self.max, "mean": self.sum / self._n}
        for p in PERCENTILES:
            b = int(np.searchsorted(cum, math.ceil(self._n * p / 100.0)))
            out[f"p{p:g}"] = min(_bin_value(b), self.max)
        return out


def exact_stats(values_ns: np.ndarray | list[float]) -> dict[str, float]:
    """Exact percentiles of a complete sample set (benchmarks)."""
    v = np.asarray(values_ns, dtype=np.float64)
    if v.size == 0:
        return {"n": 0}
    out = {"n": int(v.size), "max": float(v.max()), "mean": float(v.mean())}
    for p, val in zip(PERCENTILES, np.percentile(v, PERCENTILES), strict=True):
        out[f"p{p:g}"] = float(val)
    return out


def exact_stats_us(values_ns: np.ndarray | list[float]) -> dict[str, float]:
    """:func:`exact_stats` of nanosecond values in microseconds (the count ``n`` stays a count)."""
    return {k: (v / 1e3 if k != "n" else v) for k, v in exact_stats(values_ns).items()}


#: the hops of one cycle, as (name, from-stamp, to-stamp) over messages.Stamps fields
HOPS: tuple[tuple[str, str, str], ...] = (
    ("robot.publish", "meas_recv", "state_pub"),
    ("state->estimator", "state_pub", "est_recv"),
    ("estimator", "est_recv", "est_pub"),
    ("estimate->controller", "est_pub", "ctrl_recv"),
    ("state->controller", "state_pub", "ctrl_recv"),
    ("controller", "ctrl_recv", "cmd_pub"),
    ("command->robot", "cmd_pub", "cmd_recv"),
    ("robot.send", "cmd_recv", "cmd_sent"),
    ("end_to_end", "meas_recv", "cmd_sent"),
)

#: what each hop of the pipeline is, for figures and reports (the compute hops and the Zenoh hops
#: on the robot → estimator → controller → robot path; ``state->controller`` and ``end_to_end``
#: are summaries and have none)
HOP_LABELS: dict[str, str] = {
    "robot.publish": "robot: FRI in → state out",
    "state->estimator": "state → estimator",
    "estimator": "estimator compute",
    "estimate->controller": "estimate → controller",
    "controller": "controller compute",
    "command->robot": "command → robot",
    "robot.send": "robot: command → FRI out",
}


def hop_latencies(stamps: object) -> dict[str, int]:
    """Latency [ns] of every hop whose two stamps are set (a ``messages.Stamps``)."""
    out = {}
    for name, a, b in HOPS:
        ta, tb = getattr(stamps, a), getattr(stamps, b)
        if ta and tb and tb >= ta:
            # the estimator hops and the direct state->controller hop exclude each other
            if name == "state->controller" and stamps.est_pub:
                continue
            out[name] = tb - ta
    return out


@dataclass
class DeadlineCounter:
    """Counts cycles, misses and the longest run of consecutive misses."""

    cycles: int = 0
    misses: int = 0
    consecutive: int = 0
    longest_run: int = 0

    def add(self, met: bool) -> None:
        self.cycles += 1
        if met:
            self.consecutive = 0
        else:
            self.misses += 1
            self.consecutive += 1
            self.longest_run = max(self.longest_run, self.consecutive)

    @property
    def miss_rate(self) -> float:
        return self.misses / self.cycles if self.cycles else 0.0


def fmt_us(ns: float | None) -> str:
    return "-" if ns is None else f"{ns / 1e3:8.1f}"


#: upper bin edges [µs] of :class:`SpanClock`'s histograms (finer where the targets are: 50/100 µs)
SPAN_EDGES_US: tuple[int, ...] = (5, 10, 15, 20, 25, 30, 35, 40, 45, 50, 55, 60, 70, 80, 90, 100, 125, 150, 175,
                                  200, 250, 300, 400, 500, 750, 1000, 2000, 5000)


class SpanClock:
    """Wall and thread-CPU time of one per-cycle span of a service (e.g. its subscription callback:
    decode, step, encode, put), as since-start histogram counts that travel in the service's status
    counters (``span.<name>.<wall|cpu>.<edge µs>``, the last bin ``.inf``; plus ``.n``).

    Wall time (``time.monotonic_ns``) ≫ CPU time (``time.thread_time_ns``) inside the span means the
    thread was preempted or waited; CPU time alone above its back-to-back figure means the cycle
    itself got slower (cold caches, a slower clock). A reader takes two status samples and
    differences the counts (:func:`span_stats`): exact bin counts over any window, at O(1) per cycle.

    Wall time is taken every cycle (``monotonic_ns``: ~0.2 µs, vDSO); the thread's CPU time only in
    every ``cpu_every``-th (:meth:`want_cpu`), because ``thread_time_ns`` is a system call on this KVM
    host (2.5 µs per read at load 13, two per span), so its ``n`` is a ``1/cpu_every`` sample."""

    def __init__(self, name: str, cpu_every: int = 4) -> None:
        if not name or "." in name:
            raise ValueError(f"span name {name!r}: non-empty, without '.' (it is a counter-name field)")
        if cpu_every < 1:
            raise ValueError(f"span {name!r}: cpu_every must be >= 1, not {cpu_every}")
        self.name = name
        self.cpu_every = cpu_every
        self.wall = [0] * (len(SPAN_EDGES_US) + 1)
        self.cpu = [0] * (len(SPAN_EDGES_US) + 1)
        self._edges_ns = [e * 1000 for e in SPAN_EDGES_US]
        self._k = 0

    def want_cpu(self) -> bool:
        """Call once per span before it starts: whether to read the CPU clock this time."""
        self._k += 1
        if self._k >= self.cpu_every:
            self._k = 0
            return True
        return False

    def add_wall(self, wall_ns: int) -> None:
        """One span of ``wall_ns`` [ns] wall time (a cycle whose CPU time is not sampled)."""
        self.wall[bisect.bisect_left(self._edges_ns, wall_ns)] += 1

    def add(self, wall_ns: int, cpu_ns: int) -> None:
        """One span of ``wall_ns`` [ns] wall time and ``cpu_ns`` [ns] of the thread's CPU time."""
        self.wall[bisect.bisect_left(self._edges_ns, wall_ns)] += 1
        self.cpu[bisect.bisect_left(self._edges_ns, cpu_ns)] += 1

    def cpu_start(self) -> int:
        """At a span's start: the thread's CPU clock [ns] when this span is sampled
        (:meth:`want_cpu`), else -1. Pair with :meth:`record`."""
        return time.thread_time_ns() if self.want_cpu() else -1

    def record(self, wall_start_ns: int, cpu_start_ns: int) -> None:
        """At a span's end: record it from its ``time.monotonic_ns`` start and :meth:`cpu_start`."""
        wall = time.monotonic_ns() - wall_start_ns
        if cpu_start_ns < 0:
            self.add_wall(wall)
        else:
            self.add(wall, time.thread_time_ns() - cpu_start_ns)

    def counters(self) -> dict[str, int]:
        out = {f"span.{self.name}.n": sum(self.wall)}
        for kind, counts in (("wall", self.wall), ("cpu", self.cpu)):
            for edge, c in zip((*SPAN_EDGES_US, "inf"), counts, strict=True):
                if c:
                    out[f"span.{self.name}.{kind}.{edge}"] = c
        return out


def span_stats(before: dict[str, int], after: dict[str, int]) -> dict[str, dict[str, dict[str, float]]]:
    """Per span and kind (wall/cpu): n, p50, p99 [µs] between two status counter samples of one
    service (:meth:`SpanClock.counters`); a percentile is interpolated linearly inside its bin
    (exact to the bin's width), one in the last bin is reported as its lower edge."""
    names = {k.split(".")[1] for k in after if k.startswith("span.") and k.count(".") == 2}
    out: dict[str, dict[str, dict[str, float]]] = {}
    lows = (0, *SPAN_EDGES_US)
    for name in sorted(names):
        out[name] = {}
        for kind in ("wall", "cpu"):
            counts = [after.get(f"span.{name}.{kind}.{e}", 0) - before.get(f"span.{name}.{kind}.{e}", 0)
                      for e in (*SPAN_EDGES_US, "inf")]
            n = sum(counts)
            if n <= 0:
                continue
            stats: dict[str, float] = {"n": n}
            for p in (50.0, 99.0):
                target, acc = p / 100.0 * n, 0
                for i, c in enumerate(counts):
                    if c and acc + c >= target:
                        lo = lows[i]
                        hi = SPAN_EDGES_US[i] if i < len(SPAN_EDGES_US) else lo
                        stats[f"p{p:g}"] = lo + (hi - lo) * (target - acc) / c
                        break
                    acc += c
            out[name][kind] = stats
    return out
