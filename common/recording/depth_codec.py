"""A compact lossless depth encoding for recordings: rank deltas (``anycontact-rank-delta8``).

Why: a Kinect depth image (16-bit mm) holds only the few hundred distinct values its disparity
steps produce (~240 in a kinect-sim frame), and neighbouring pixels mostly sit on the same or the
next step. LZ compressors see the raw 16-bit values as noisy bytes and plateau at ~76 kB per
640x480 frame whatever their parameters (zstd's fast and double-fast strategies, hash and chain
sizes, windows reaching the previous frame, lz4, PNG's byte-wise filters under deflate or zstd: all
measured, 76-114 kB). Replacing each pixel by the index of its value among the frame's distinct
values (its *rank*: about the disparity step, without knowing the camera's constants) and
predicting it from its left neighbour leaves a difference of -1, 0 or +1 on ~94 % of the pixels;
those bytes are what zstd's entropy coder handles well. On 48 recorded kinect-sim 640x480 frames,
chunks of 6 as the writer makes them, 7 alternating runs in one process (host speed 1.35 s, load
10-12: a loaded host): 57.6 kB per frame in 2.10 ms (0.81 ms of it this encoding, the rest zstd
level 1) against 76.4 kB in 3.00 ms for the raw image under the writer's double-fast zstd. Other
strategies on the rank differences buy nothing (double-fast 57.6 kB, level 3 57.3 kB, both slower);
differences of the raw mm values (no palette) give 88 kB, because a step of the disparity is 2-40 mm.

Layout (little-endian), the ``data`` of a ``foxglove.RawImage`` whose ``encoding`` is
:data:`ENCODING`, every other field as in a raw recording (:func:`decode` restores the exact
``16UC1`` pixels; Foxglove does not know this encoding, so its Image panel cannot show that channel,
while every other channel, the thinned ``depth_points`` cloud included, shows as before):

``b"RD8\\x01"``, u32 number of distinct values ``n``, u32 number of escapes ``e``,
``n`` × u16 the distinct values in increasing order (the palette), ``width·height`` × i8 the rank
differences in row-major order, ``e`` × u16 the escaped ranks.

Each pixel's prediction is its left neighbour's rank (the first pixel of a row: the first pixel of
the row above; the very first: rank 0). A difference outside [-127, 127] is written as -128 and
its rank goes, in pixel order, to the escapes (depth edges, valid ↔ invalid: ~0.5 % of pixels).
"""

from __future__ import annotations

import struct

import numpy as np

ENCODING = "anycontact-rank-delta8"
MAGIC = b"RD8\x01"
_HEAD = struct.Struct("<4sII")


class RankDeltaEncoder:
    """Encodes 16-bit depth images into :data:`ENCODING`: two compiled passes over the pixels
    (the palette, then the differences written straight into the output), no copy of the image."""

    def __init__(self) -> None:
        self._lut = np.zeros(65536, np.int32)
        self._palette = np.empty(65536, "<u2")
        self._escapes = np.empty(0, np.uint16)

    def encode(self, depth: bytes | memoryview, width: int) -> memoryview:
        """``depth``: the ``16UC1`` pixels (little-endian uint16, row-major, ``width`` a row); returns
        a view on a buffer of its own (kept by the caller as long as it likes). The kernels (numba,
        cached) load on the first call, not at import: the recorder subscribes first."""
        img = np.frombuffer(depth, dtype="<u2")
        pixels = img.size
        if width <= 0 or pixels % width:
            raise ValueError(f"depth of {pixels} pixels is not a whole number of rows of {width}")
        if self._escapes.size < pixels:
            self._escapes = np.empty(pixels, np.uint16)
        from anycontact.common.recording.depth_codec_kernels import encode_rows, palette_of

        n = palette_of(img, self._lut, self._palette)
        at = _HEAD.size + 2 * n
        out = np.empty(at + 3 * pixels, np.uint8)  # room for every pixel escaped; only what is used is touched
        e = encode_rows(img, width, self._lut, out[at:at + pixels].view(np.int8), self._escapes)
        _HEAD.pack_into(out, 0, MAGIC, n, e)
        out[_HEAD.size:at] = self._palette[:n].view(np.uint8)
        end = at + pixels + 2 * e
        out[at + pixels:end] = self._escapes[:e].astype("<u2").view(np.uint8)
        return memoryview(out)[:end]


def decode(data: bytes | memoryview, width: int, height: int) -> bytes:
    """The ``16UC1`` pixels (little-endian uint16) of :data:`ENCODING` ``data``; ValueError when
    malformed (wrong magic, sizes that do not add up, ranks outside the palette)."""
    view = memoryview(data).cast("B")
    if len(view) < _HEAD.size:
        raise ValueError(f"{ENCODING}: {len(view)} bytes, shorter than its header")
    magic, n, e = _HEAD.unpack_from(view)
    if magic != MAGIC:
        raise ValueError(f"{ENCODING}: magic {bytes(magic)!r}, expected {MAGIC!r}")
    pixels = width * height
    if width <= 0 or height <= 0 or len(view) != _HEAD.size + 2 * n + 2 * e + pixels or n == 0:
        raise ValueError(f"{ENCODING}: {len(view)} bytes do not hold {n} values, {e} escapes and "
                         f"{width}x{height} differences")
    at = _HEAD.size
    palette = np.frombuffer(view, "<u2", n, at).copy()
    deltas = np.frombuffer(view, np.int8, pixels, at + 2 * n)
    escapes = np.frombuffer(view, "<u2", e, at + 2 * n + pixels).copy()  # may sit at an odd offset
    from anycontact.common.recording.depth_codec_kernels import decode_rows

    out = np.empty(pixels, "<u2")
    if decode_rows(deltas, width, escapes, palette, out) != e:
        raise ValueError(f"{ENCODING}: the differences do not match the palette and escapes")
    return out.tobytes()


def warm_up() -> None:
    """Compile (or load from the cache) the kernels: ``anycontact compile`` calls it."""
    img = np.array([[0, 800, 801], [4000, 0, 802]], "<u2").tobytes()
    if decode(RankDeltaEncoder().encode(img, 3), 3, 2) != img:
        raise RuntimeError(f"{ENCODING}: the round trip of the warm-up image failed")
