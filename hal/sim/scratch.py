"""Work arrays as views on one preallocated float64 buffer, carved inside compiled code.

Why: every array argument of a numba call costs its own type dispatch on each call (on this
project's 2-core host ~0.4 µs warm, more right after a sleep; a call with 40 array arguments
measured 18.7 µs against 2.2 µs with one), so a per-period kernel takes its scratch arrays as
one buffer and carves them with these helpers. Each returns the C-contiguous view of the next
``size`` floats from offset ``k`` and the offset after it.
"""

from __future__ import annotations

import numba as nb


@nb.njit(cache=True)
def take1(buf, k, a):
    """buf[k : k + a] and k + a."""
    return buf[k : k + a], k + a


@nb.njit(cache=True)
def take2(buf, k, a, b):
    """buf[k : k + a b] as (a, b) and k + a b."""
    return buf[k : k + a * b].reshape((a, b)), k + a * b


@nb.njit(cache=True)
def take3(buf, k, a, b, c):
    """buf[k : k + a b c] as (a, b, c) and k + a b c."""
    return buf[k : k + a * b * c].reshape((a, b, c)), k + a * b * c
