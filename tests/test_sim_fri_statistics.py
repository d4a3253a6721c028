"""The emulated KRC's FRI link statistics (hal/sim/fri_timing.py, compiled) against a direct recount.

:func:`record_packet` keeps running sums over the window (re-summed exactly every 10 windows with
:func:`exact_sum`, Python's ``math.fsum`` algorithm); here every statistic is recomputed from the last
``window`` packets directly after each packet, over misses, late answers, resets and windows of 7 and 100.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from anycontact.hal.interface import FriQuality
from anycontact.hal.sim.fri_timing import FriLinkStatistics, exact_sum


def test_exact_sum_is_math_fsum():
    rnd = random.Random(3)
    p = np.zeros(64)
    for _ in range(2000):
        n = rnd.randint(0, 120)
        x = np.array([rnd.choice((1.0, -1.0)) * rnd.random() * 10.0 ** rnd.randint(-25, 25) for _ in range(n)])
        assert exact_sum(x, n, p) == math.fsum(x)
    x = np.array([1e100, 1.0, -1e100, 1e-100])  # cancellation: the naive sum gives 1e-100
    assert exact_sum(x, 4, p) == math.fsum(x) == 1.0


def _direct(history: list[float | None], window: int, period: float) -> tuple[float, float, float, int]:
    """(answer rate, latency, jitter, in-time count) of the last ``window`` packets, recounted."""
    last = history[-window:]
    lat = [x for x in last if x is not None and 0.0 <= x <= period]
    # the latency change of each in-time packet to the in-time packet before it (even outside the window)
    changes, prev = [], None
    for k, x in enumerate(history):
        if x is not None and 0.0 <= x <= period:
            if prev is not None and k >= len(history) - window:
                changes.append(abs(x - prev))
            prev = x
    rate = len(lat) / len(last)
    return rate, (sum(lat) / len(lat) if lat else 0.0), (sum(changes) / len(changes) if changes else 0.0), len(lat)


@pytest.mark.parametrize(("window", "period"), [(100, 0.005), (7, 0.001)])
def test_statistics_equal_a_direct_recount(window, period):
    rnd = random.Random(window)
    s = FriLinkStatistics(period, window=window)
    history: list[float | None] = []
    misses = 0
    levels: set[FriQuality] = set()
    for k in range(4000):
        if k == 2500:
            s.reset()
            history, misses = [], 0
        r = rnd.random()
        lat = None if r < 0.04 else rnd.uniform(0.0, 1.4 * period) if r < 0.1 else rnd.uniform(0.0, 0.5 * period)
        in_time = s.record(lat)
        history.append(lat)
        assert in_time == (lat is not None and lat <= period)
        misses += not in_time
        rate, latency, jitter, _ = _direct(history, window, period)
        st = s.stats
        assert st.answer_rate == pytest.approx(rate, abs=1e-12) and st.miss_rate == pytest.approx(1.0 - rate, abs=1e-12)
        assert st.latency == pytest.approx(latency, abs=1e-12) and st.jitter == pytest.approx(jitter, abs=1e-12)
        assert st.miss_counter == misses
        run = 0
        for x in reversed(history):
            if x is not None and x <= period:
                break
            run += 1
        assert s.consecutive_misses == run
        assert isinstance(s.quality, FriQuality)
        if run > 2 or rate == 0.0:
            assert s.quality == FriQuality.UNACCEPTABLE
            continue
        th = s.thresholds
        values = (1.0 - rate, latency / period, jitter / period)
        table = ((FriQuality.PERFECT, th.perfect), (FriQuality.OK, th.ok), (FriQuality.BAD, th.bad))
        if any(abs(v - b) < 1e-9 for _, bounds in table for v, b in zip(values, bounds, strict=True)):
            continue  # on a bound: the rounding of the running sums decides
        met = [level for level, bounds in table if all(v <= b for v, b in zip(values, bounds, strict=True))]
        expected = met[0] if met else FriQuality.UNACCEPTABLE
        assert s.quality == expected
        levels.add(expected)
    assert len(levels) >= 3  # the run went through several levels
