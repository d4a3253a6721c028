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

_UNACCEPTABLE = FriQuality.UNACCEPTABLE
_QUALITIES = tuple(FriQuality(q) for q in range(int(FriQuality.PERFECT) + 1))  # index = level value
# the integer state of FriLinkStatistics (_si) and its float state (_sf)
SI_N, SI_I, SI_N_OK, SI_N_D, SI_SINCE_RESUM, SI_HAS_PREV, SI_SIZE = range(7)
SF_SUM, SF_SUM_D, SF_PREV, SF_SIZE = range(4)
#: record_packet's result when the running sums are due to be recomputed exactly (math.fsum)
RESUM_DUE = -1


@nb.njit(cache=True)
def window_level(si, sf, consecutive_misses, max_consecutive, levels_q, levels_b, out):
    """The statistics over the window (out = [answer_rate, miss_rate, latency, jitter]) from the running
    sums, and the quality level they reach (levels best first: ``levels_q`` the level values, rows of
    ``levels_b`` the miss rate, latency [s] and jitter [s] bounds)."""
    n, n_ok, n_d = si[SI_N], si[SI_N_OK], si[SI_N_D]
    answer_rate = n_ok / n
    miss_rate = 1.0 - answer_rate
    latency = sf[SF_SUM] / n_ok if n_ok else 0.0
    jitter = sf[SF_SUM_D] / n_d if n_d else 0.0
    out[0], out[1], out[2], out[3] = answer_rate, miss_rate, latency, jitter
    if consecutive_misses > max_consecutive or answer_rate == 0.0:
        return 0  # UNACCEPTABLE
    for k in range(levels_q.shape[0]):
        if miss_rate <= levels_b[k, 0] and latency <= levels_b[k, 1] and jitter <= levels_b[k, 2]:
            return levels_q[k]
    return 0


@nb.njit(cache=True)
def record_packet(in_time, lat, consecutive_misses, max_consecutive, lat_ring, ok_ring, dlat_ring, has_d_ring, si, sf,
                  levels_q, levels_b, out):  # fmt: skip
    """One packet into the window (latency ``lat`` [s] when ``in_time``, else a miss): the ring buffers,
    running sums, then :func:`window_level`; RESUM_DUE instead every 10 windows (the caller recomputes
    the sums exactly and calls :func:`window_level`)."""
    w = lat_ring.shape[0]
    i = si[SI_I]
    if si[SI_N] == w:  # the oldest packet leaves the window
        if ok_ring[i]:
            si[SI_N_OK] -= 1
            sf[SF_SUM] -= lat_ring[i]
        if has_d_ring[i]:
            si[SI_N_D] -= 1
            sf[SF_SUM_D] -= dlat_ring[i]
    ok_ring[i] = in_time
    lat_ring[i] = lat
    has_d_ring[i] = False
    dlat_ring[i] = 0.0
    if in_time:
        si[SI_N_OK] += 1
        sf[SF_SUM] += lat
        if si[SI_HAS_PREV]:
            d = abs(lat - sf[SF_PREV])
            has_d_ring[i] = True
            dlat_ring[i] = d
            si[SI_N_D] += 1
            sf[SF_SUM_D] += d
        sf[SF_PREV] = lat
        si[SI_HAS_PREV] = 1
    si[SI_I] = (i + 1) % w
    si[SI_N] = min(si[SI_N] + 1, w)
    si[SI_SINCE_RESUM] += 1
    if si[SI_SINCE_RESUM] >= 10 * w:  # bound the running sums' rounding drift
        si[SI_SINCE_RESUM] = 0
        return RESUM_DUE
    return window_level(si, sf, consecutive_misses, max_consecutive, levels_q, levels_b, out)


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
    """Ring buffer of the last ``window`` packets and the derived statistics and quality (one compiled
    call per packet: :func:`record_packet`)."""

    def __init__(self, period_s: float, thresholds: QualityThresholds | None = None, window: int = 100) -> None:
        self.period = float(period_s)
        self.thresholds = thresholds or QualityThresholds()
        self.window = w = int(window)
        self._lat = np.zeros(w)  # latency of each packet [s] (0 when missed)
        self._ok = np.zeros(w, dtype=np.bool_)
        self._dlat = np.zeros(w)  # |latency change| to the previous in-time answer [s]
        self._has_d = np.zeros(w, dtype=np.bool_)
        self._si = np.zeros(SI_SIZE, dtype=np.int64)  # packets so far (saturates at window), ring index, counts
        self._sf = np.zeros(SF_SIZE)  # running sums over the window [s], the previous in-time latency [s]
        self._out = np.zeros(4)
        self.stats = FriStatistics()
        self.quality = FriQuality.UNACCEPTABLE
        th, T = self.thresholds, self.period
        # the bounds per level, best level first: level values; (miss rate, latency [s], jitter [s])
        levels = ((FriQuality.PERFECT, th.perfect), (FriQuality.OK, th.ok), (FriQuality.BAD, th.bad))
        self._levels_q = np.array([int(level) for level, _ in levels], dtype=np.int64)
        self._levels_b = np.array([(miss, lat * T, jit * T) for _, (miss, lat, jit) in levels])
        self._max_consecutive = int(th.max_consecutive_misses)
        self.reset()
        self._record(True, 0.0)  # load the compiled code now (numba's cache), not in a real-time run,
        self._resum()  # whose first re-summation comes after 10 windows; then forget it again
        self.reset()

    def reset(self) -> None:
        """friOpen: forget everything (miss counter included)."""
        self._lat[:] = 0.0
        self._ok[:] = False
        self._dlat[:] = 0.0
        self._has_d[:] = False
        self._si[:] = 0
        self._sf[:] = 0.0
        self.consecutive_misses = 0
        self.stats.answer_rate = self.stats.latency = self.stats.jitter = 0.0
        self.stats.miss_rate = 0.0
        self.stats.miss_counter = 0
        self.quality = FriQuality.UNACCEPTABLE

    def record(self, answer_latency_s: float | None) -> bool:
        """Record the answer of one packet; returns True when it was in time (not a miss)."""
        in_time = answer_latency_s is not None and 0.0 <= answer_latency_s <= self.period
        if in_time:
            self.consecutive_misses = 0
        else:
            self.consecutive_misses += 1
            self.stats.miss_counter += 1
        self._record(in_time, float(answer_latency_s) if in_time else 0.0)
        return in_time

    def _record(self, in_time: bool, lat: float) -> None:
        level = record_packet(in_time, lat, self.consecutive_misses, self._max_consecutive, self._lat, self._ok,
                              self._dlat, self._has_d, self._si, self._sf, self._levels_q, self._levels_b,
                              self._out)  # fmt: skip
        if level == RESUM_DUE:
            level = self._resum()
        s = self.stats
        s.answer_rate, s.miss_rate, s.latency, s.jitter = self._out.tolist()
        self.quality = _QUALITIES[level]

    def _resum(self) -> int:
        """The running sums recomputed exactly over the window; its level."""
        si, sf, n = self._si, self._sf, int(self._si[SI_N])
        si[SI_N_OK] = int(np.count_nonzero(self._ok[:n]))
        sf[SF_SUM] = math.fsum(self._lat[:n].tolist())
        si[SI_N_D] = int(np.count_nonzero(self._has_d[:n]))
        sf[SF_SUM_D] = math.fsum(self._dlat[:n].tolist())
        return window_level(si, sf, self.consecutive_misses, self._max_consecutive, self._levels_q, self._levels_b,
                            self._out)  # fmt: skip
