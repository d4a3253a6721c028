"""FRI link statistics and quality as the emulated KRC keeps them.

Per measurement packet k the KRC learns whether (and when) the remote's answer arrived. An answer
counts as *in time* when its latency (MSR send → CMD receipt) is at most one sample period T;
a missing answer or one later than T is a *miss* (the KRC had to bridge the period).

Statistics over the last ``window`` packets (100, like FRI): answer_rate = in-time answers /
packets, miss_rate = 1 − answer_rate, latency = mean latency of the in-time answers, jitter =
mean absolute change of the latency between consecutive in-time answers (RFC 3550's notion:
period-to-period variation, so a one-off step in latency counts once, not as a spread);
miss_counter is absolute (since the last friOpen).

Quality levels — KUKA's thresholds are not public; ours (configurable, :class:`QualityThresholds`)
are relative to the period T because FRI's demand scales with it:

=============  ===============  =============  ============
level          miss_rate ≤      latency ≤      jitter ≤
=============  ===============  =============  ============
PERFECT        0.01             0.60 T         0.10 T
OK             0.03             0.75 T         0.20 T
BAD            0.10             0.90 T         0.30 T
UNACCEPTABLE   otherwise
=============  ===============  =============  ============

Reasons: what endangers the KRC is a command that does not arrive before the next period, so
losses weigh most: PERFECT allows one lost answer per 100 (a Linux remote with a real-time kernel
reaches this), and beyond 10 % the bridged commands dominate (at 5 ms one bridged period every
50 ms). Latency itself only matters as the margin left: 0.6 T still leaves 40 % of the period
(a distributed remote — robot state → estimator → controller → robot over Zenoh — answers in
~0.4 T here, and its own deadline is 0.7 T), and at ≥ 0.9 T every bit of jitter becomes a miss.
Jitter bounds follow the same margins. Commanding is allowed from BAD upward (FRI); the KRL
program waits for PERFECT (:mod:`anycontact.hal.krl_channel`). Also UNACCEPTABLE: more than
``max_consecutive_misses`` misses in a row (default 2, i.e. single and double misses are bridged).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from anycontact.hal.interface import FriQuality, FriStatistics

#: the levels by their int value (what the compiled record writes)
_QUALITY = tuple(sorted(FriQuality, key=int))


@dataclass(frozen=True)
class QualityThresholds:
    """Upper bounds per level; latency and jitter as fractions of the sample period."""

    perfect: tuple[float, float, float] = (0.01, 0.60, 0.10)  # (miss_rate, latency/T, jitter/T)
    ok: tuple[float, float, float] = (0.03, 0.75, 0.20)
    bad: tuple[float, float, float] = (0.10, 0.90, 0.30)
    max_consecutive_misses: int = 2  # more than this in a row -> UNACCEPTABLE

    @classmethod
    def from_dict(cls, d: dict) -> QualityThresholds:
        kw = {k: tuple(float(x) for x in v) if k != "max_consecutive_misses" else int(v) for k, v in d.items()}
        return cls(**kw)


#: the float state after the two rings (latency, |latency change|; ``window`` each): running sums,
#: the previous in-time latency, the four statistics; then fsum's partials (:func:`exact_sum`)
F_SUM, F_SUM_D, F_PREV, F_RATE, F_MISS, F_LAT, F_JIT = range(7)
F_PARTIALS, N_PARTIALS = 7, 64
#: the int state after the two rings (in time, has a latency change): packets recorded (saturates at
#: the window), ring index, in-time answers and latency changes in the window, whether a previous
#: in-time latency exists, packets since the last re-summation, misses in a row, the absolute miss
#: counter, the quality level (int of FriQuality)
I_N, I_I, I_N_OK, I_N_D, I_HAS_PREV, I_SINCE, I_CONSEC, I_MISSES, I_QUALITY = range(9)
#: the bounds array: (miss rate, latency [s], jitter [s]) of PERFECT, OK, BAD, then the most misses in a row
B_CONSEC = 9


@nb.njit(cache=True)
def exact_sum(x, n, p):
    """The correctly rounded sum of ``x[:n]`` (finite values), ``p`` scratch for the partials: the same
    algorithm and result as Python's ``math.fsum`` (Shewchuk's partials, half-even across partials)."""
    m = 0
    for k in range(n):
        v = x[k]
        j = 0
        for q in range(m):
            y = p[q]
            if abs(v) < abs(y):
                v, y = y, v
            hi = v + y
            lo = y - (hi - v)
            if lo != 0.0:
                p[j] = lo
                j += 1
            v = hi
        m = j
        if v != 0.0:
            p[m] = v
            m += 1
    hi = 0.0
    lo = 0.0
    if m > 0:
        m -= 1
        hi = p[m]
        while m > 0:
            v = hi
            m -= 1
            y = p[m]
            hi = v + y
            lo = y - (hi - v)
            if lo != 0.0:
                break
        if m > 0 and ((lo < 0.0 and p[m - 1] < 0.0) or (lo > 0.0 and p[m - 1] > 0.0)):
            y = lo * 2.0
            v = hi + y
            if y == v - hi:
                hi = v
    return hi


@nb.njit(cache=True)
def record_packet(f, s, bounds, window, period, latency):
    """One packet's answer into the state ``f`` (float64) / ``s`` (int64) of :class:`FriLinkStatistics`
    (layouts F_* / I_* after the rings) with the level bounds ``bounds`` (B_*): ``latency`` [s], NaN when
    none came. Returns whether it was in time (0 ≤ latency ≤ ``period``). The statistics and the level
    of the module docstring, the window's running sums re-summed exactly every 10 windows."""
    w = window
    in_time = 0.0 <= latency <= period
    lat_w, dlat_w = f[0:w], f[w : 2 * w]
    ok, has_d = s[0:w], s[w : 2 * w]
    fo, so = 2 * w, 2 * w
    i, n = s[so + I_I], s[so + I_N]
    n_ok, total, n_d, total_d = s[so + I_N_OK], f[fo + F_SUM], s[so + I_N_D], f[fo + F_SUM_D]
    if n == w:  # the oldest packet leaves the window
        if ok[i]:
            n_ok -= 1
            total -= lat_w[i]
        if has_d[i]:
            n_d -= 1
            total_d -= dlat_w[i]
    else:
        n += 1
    if in_time:
        ok[i] = 1
        lat_w[i] = latency
        n_ok += 1
        total += latency
        if s[so + I_HAS_PREV]:
            d = abs(latency - f[fo + F_PREV])
            has_d[i] = 1
            dlat_w[i] = d
            n_d += 1
            total_d += d
        else:
            has_d[i] = 0
            dlat_w[i] = 0.0
        f[fo + F_PREV] = latency
        s[so + I_HAS_PREV] = 1
        s[so + I_CONSEC] = 0
    else:
        ok[i] = 0
        lat_w[i] = 0.0
        has_d[i] = 0
        dlat_w[i] = 0.0
        s[so + I_CONSEC] += 1
        s[so + I_MISSES] += 1
    s[so + I_I] = i + 1 if i + 1 < w else 0
    s[so + I_N] = n
    s[so + I_SINCE] += 1
    if s[so + I_SINCE] >= 10 * w:  # bound the running sums' rounding drift
        s[so + I_SINCE] = 0
        n_ok, n_d = 0, 0
        for k in range(n):
            n_ok += ok[k]
            n_d += has_d[k]
        partials = f[fo + F_PARTIALS : fo + F_PARTIALS + N_PARTIALS]
        total = exact_sum(lat_w, n, partials)
        total_d = exact_sum(dlat_w, n, partials)
    s[so + I_N_OK], f[fo + F_SUM], s[so + I_N_D], f[fo + F_SUM_D] = n_ok, total, n_d, total_d
    rate = n_ok / n
    miss = 1.0 - rate
    lat = total / n_ok if n_ok else 0.0
    jit = total_d / n_d if n_d else 0.0
    f[fo + F_RATE], f[fo + F_MISS], f[fo + F_LAT], f[fo + F_JIT] = rate, miss, lat, jit
    level = 0  # UNACCEPTABLE
    if not (s[so + I_CONSEC] > bounds[B_CONSEC] or rate == 0.0):
        for k in range(3):  # PERFECT, OK, BAD
            if miss <= bounds[3 * k] and lat <= bounds[3 * k + 1] and jit <= bounds[3 * k + 2]:
                level = 3 - k
                break
    s[so + I_QUALITY] = level
    return in_time


@nb.njit(cache=True)
def statistics_view(f, s, window):
    """(answer rate, miss rate, latency [s], jitter [s], misses in a row, miss counter, level) of the state
    (what :meth:`FriLinkStatistics.adopt` takes: a compiled caller returns it, no array is read from Python)."""
    o = 2 * window
    return (f[o + F_RATE], f[o + F_MISS], f[o + F_LAT], f[o + F_JIT], s[o + I_CONSEC], s[o + I_MISSES],
            s[o + I_QUALITY])  # fmt: skip


@nb.njit(cache=True)
def record_and_view(f, s, bounds, window, period, latency):
    """:func:`record_packet`, then (in time, :func:`statistics_view`)."""
    in_time = record_packet(f, s, bounds, window, period, latency)
    return in_time, statistics_view(f, s, window)


class FriLinkStatistics:
    """Ring buffer of the last ``window`` packets and the derived statistics and quality.

    The state lives in two arrays (:attr:`state_f`, :attr:`state_i`) that the compiled
    :func:`record_packet` updates, so that a compiled caller can record a packet itself
    (:mod:`anycontact.hal.sim.command_period`) and then :meth:`adopt` the Python-side view
    (:attr:`stats`, :attr:`quality`, :attr:`consecutive_misses`) it returns."""

    def __init__(self, period_s: float, thresholds: QualityThresholds | None = None, window: int = 100) -> None:
        self.period = float(period_s)
        self.thresholds = th = thresholds or QualityThresholds()
        self.window = w = int(window)
        self.state_f = np.zeros(2 * w + F_PARTIALS + N_PARTIALS)
        self.state_i = np.zeros(2 * w + I_QUALITY + 1, dtype=np.int64)
        T = self.period
        self.bounds = np.array([x for miss, lat, jit in (th.perfect, th.ok, th.bad) for x in (miss, lat * T, jit * T)]
                               + [float(th.max_consecutive_misses)])  # fmt: skip
        self.stats = FriStatistics()
        self.quality = FriQuality.UNACCEPTABLE
        self.consecutive_misses = 0
        self.reset()

    def reset(self) -> None:
        """friOpen: forget everything (miss counter included)."""
        self.state_f[:] = 0.0
        self.state_i[:] = 0
        self.sync()

    def record(self, answer_latency_s: float | None) -> bool:
        """Record the answer of one packet (its latency [s], None when none came); returns True when it
        was in time (not a miss). One compiled call (:func:`record_and_view`) and :meth:`adopt`."""
        lat = math.nan if answer_latency_s is None else float(answer_latency_s)
        in_time, view = record_and_view(self.state_f, self.state_i, self.bounds, self.window, self.period, lat)
        self.adopt(view)
        return in_time

    def sync(self) -> None:
        """:attr:`stats`, :attr:`quality` and :attr:`consecutive_misses` from the state arrays."""
        self.adopt(statistics_view(self.state_f, self.state_i, self.window))

    def adopt(self, view: tuple) -> None:
        """:attr:`stats`, :attr:`quality` and :attr:`consecutive_misses` from :func:`statistics_view`'s tuple
        (a compiled caller that recorded a packet returns it)."""
        s = self.stats
        s.answer_rate, s.miss_rate, s.latency, s.jitter, self.consecutive_misses, s.miss_counter, q = view
        self.quality = _QUALITY[q]
