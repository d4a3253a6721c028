"""The compiled loops of :mod:`anycontact.common.recording.depth_codec` (numba, ``cache=True``: compiled
once, by ``anycontact compile`` or the first use, then loaded from the cache next to this file)."""

from __future__ import annotations

import numpy as np
from numba import njit

#: the difference byte that says "this pixel's rank is the next escape"
ESCAPE = -128


@njit(cache=True, nogil=True)
def palette_of(img: np.ndarray, lut: np.ndarray, palette: np.ndarray) -> int:  # pragma: no cover - compiled
    """The distinct values of ``img`` (uint16) in increasing order into ``palette``, each value's
    rank into ``lut`` (65536 int32); returns how many there are."""
    lut[:] = 0
    for i in range(img.size):
        lut[img[i]] = 1
    n = 0
    for v in range(65536):
        if lut[v]:
            lut[v] = n
            palette[n] = v
            n += 1
    return n


@njit(cache=True, nogil=True)
def encode_rows(img: np.ndarray, width: int, lut: np.ndarray, deltas: np.ndarray,
                 escapes: np.ndarray) -> int:  # pragma: no cover - compiled
    """The rank differences of ``img`` (H·W uint16; ``lut`` maps a value to its rank) into ``deltas``,
    escaped ranks into ``escapes``; returns the number of escapes."""
    e = 0
    above = 0
    for start in range(0, img.size, width):
        prev = above
        for i in range(start, start + width):
            r = lut[img[i]]
            d = r - prev
            if -127 <= d <= 127:
                deltas[i] = d
            else:
                deltas[i] = ESCAPE
                escapes[e] = r
                e += 1
            prev = r
            if i == start:
                above = r
    return e


@njit(cache=True, nogil=True)
def decode_rows(deltas: np.ndarray, width: int, escapes: np.ndarray, palette: np.ndarray,
                 out: np.ndarray) -> int:  # pragma: no cover - compiled
    """Inverse of :func:`encode_rows` (``out`` H·W uint16); returns the escapes used, or -1 when a
    rank falls outside the palette or the escapes run out (malformed data)."""
    e = 0
    above = 0
    n = palette.size
    for start in range(0, deltas.size, width):
        prev = above
        for i in range(start, start + width):
            d = deltas[i]
            if d == ESCAPE:
                if e >= escapes.size:
                    return -1
                r = np.int64(escapes[e])
                e += 1
            else:
                r = prev + d
            if r < 0 or r >= n:
                return -1
            out[i] = palette[r]
            prev = r
            if i == start:
                above = r
    return e
