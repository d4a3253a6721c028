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

from anycontact.hal.interface import FriQuality, FriStatistics

_UNACCEPTABLE = FriQuality.UNACCEPTABLE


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


class FriLinkStatistics:
    """Ring buffer of the last ``window`` packets and the derived statistics and quality."""

    def __init__(self, period_s: float, thresholds: QualityThresholds | None = None, window: int = 100) -> None:
        self.period = float(period_s)
        self.thresholds = thresholds or QualityThresholds()
        self.window = int(window)
        # ring buffers as plain lists: element access per packet is ~10x cheaper than numpy's
        self._lat = [0.0] * self.window  # latency of each packet [s] (0 when missed)
        self._ok = [False] * self.window
        self._dlat = [0.0] * self.window  # |latency change| to the previous in-time answer [s]
        self._has_d = [False] * self.window
        self.stats = FriStatistics()
        self.quality = FriQuality.UNACCEPTABLE
        th, T = self.thresholds, self.period
        # (level, miss rate, latency [s], jitter [s]) bounds, best level first
        self._levels = tuple((level, miss, lat * T, jit * T) for level, (miss, lat, jit) in (
            (FriQuality.PERFECT, th.perfect), (FriQuality.OK, th.ok), (FriQuality.BAD, th.bad)))
        self.reset()

    def reset(self) -> None:
        """friOpen: forget everything (miss counter included)."""
        w = self.window
        self._lat[:] = [0.0] * w
        self._ok[:] = [False] * w
        self._dlat[:] = [0.0] * w
        self._has_d[:] = [False] * w
        self._n = 0  # packets recorded so far (saturates at window)
        self._i = 0
        self._n_ok = 0  # running sums over the window
        self._sum = 0.0
        self._n_d = 0
        self._sum_d = 0.0
        self._prev_lat: float | None = None
        self._since_resum = 0
        self.consecutive_misses = 0
        self.stats.answer_rate = self.stats.latency = self.stats.jitter = 0.0
        self.stats.miss_rate = 0.0
        self.stats.miss_counter = 0
        self.quality = FriQuality.UNACCEPTABLE

    def record(self, answer_latency_s: float | None) -> bool:
        """Record the answer of one packet; returns True when it was in time (not a miss).

        Written with local names and the statistics' update inline: it runs once a period right after
        the real-time sleep, where every attribute lookup and call costs several times its warm cost
        (the statistics of the module docstring and the first level whose bounds they meet)."""
        in_time = answer_latency_s is not None and 0.0 <= answer_latency_s <= self.period
        i = self._i
        ok, lat_w, has_d, dlat_w = self._ok, self._lat, self._has_d, self._dlat
        w = self.window
        n = self._n
        n_ok, total, n_d, total_d = self._n_ok, self._sum, self._n_d, self._sum_d
        if n == w:  # the oldest packet leaves the window
            if ok[i]:
                n_ok -= 1
                total -= lat_w[i]
            if has_d[i]:
                n_d -= 1
                total_d -= dlat_w[i]
        else:
            n += 1
        s = self.stats
        if in_time:
            lat = float(answer_latency_s)
            ok[i] = True
            lat_w[i] = lat
            n_ok += 1
            total += lat
            prev = self._prev_lat
            if prev is not None:
                d = abs(lat - prev)
                has_d[i] = True
                dlat_w[i] = d
                n_d += 1
                total_d += d
            else:
                has_d[i] = False
                dlat_w[i] = 0.0
            self._prev_lat = lat
            self.consecutive_misses = 0
        else:
            ok[i] = False
            lat_w[i] = 0.0
            has_d[i] = False
            dlat_w[i] = 0.0
            self.consecutive_misses += 1
            s.miss_counter += 1
        self._i = i + 1 if i + 1 < w else 0
        self._n = n
        self._since_resum += 1
        if self._since_resum >= 10 * w:  # bound the running sums' rounding drift
            self._since_resum = 0
            n_ok = sum(ok[:n])
            total = math.fsum(lat_w[:n])
            n_d = sum(has_d[:n])
            total_d = math.fsum(dlat_w[:n])
        self._n_ok, self._sum, self._n_d, self._sum_d = n_ok, total, n_d, total_d
        # the statistics and the quality level
        rate = n_ok / n
        s.answer_rate = rate
        s.miss_rate = miss = 1.0 - rate
        s.latency = latency = total / n_ok if n_ok else 0.0
        s.jitter = jitter = total_d / n_d if n_d else 0.0
        if self.consecutive_misses > self.thresholds.max_consecutive_misses or rate == 0.0:
            self.quality = _UNACCEPTABLE
        else:
            for level, miss_max, lat_max, jit_max in self._levels:
                if miss <= miss_max and latency <= lat_max and jitter <= jit_max:
                    self.quality = level
                    break
            else:
                self.quality = _UNACCEPTABLE
        return in_time
