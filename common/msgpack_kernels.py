"""msgpack written by compiled code: the primitives of the payload writers that bypass building a
message Struct (:mod:`anycontact.common.estimation.wire`, :mod:`anycontact.services.robot.state_wire`).

The format is msgspec's for :mod:`anycontact.common.messages`: a map per Struct with every field in
declaration order, floats as float64 (0xcb), ints in their shortest form, bools 0xc2/0xc3,
fixed-length float lists as arrays. A writer keeps the constant bytes between its values (map
headers, keys, constant strings) as one template (:func:`template`) and copies segment k before
value k (:func:`seg`); each value function writes at ``pos`` and returns the position after it.
``fs`` is a (1,) float64 scratch and ``fb`` its bytes (a view), for the big-endian conversions.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from anycontact.common.kernels import JIT

#: integers the writers take (int64); a wider one makes the caller encode the Struct instead
INT64_END = 2**63
#: :class:`~anycontact.common.messages.Stamps` as both writers emit it
STAMPS_FIELDS = ("meas_recv", "state_pub", "est_recv", "est_pub", "ctrl_recv", "cmd_pub", "cmd_recv", "cmd_sent")


def check_layout(layouts: tuple[tuple[type, tuple[str, ...]], ...], module: str) -> None:
    """Raise at import when a Struct no longer encodes exactly the fields a writer emits, in that
    order and with no default omitted (``layouts``: (Struct, its fields) pairs; ``module`` the
    writer to update)."""
    for struct, fields in layouts:
        if struct.__struct_encode_fields__ != fields or struct.__struct_config__.omit_defaults:
            raise RuntimeError(f"{struct.__name__} changed: update {module}")


def map_header(n: int) -> bytes:
    """A map of ``n`` entries (fixmap below 16, else map16)."""
    return bytes([0x80 | n]) if n < 16 else bytes([0xDE]) + n.to_bytes(2, "big")


def key(name: str) -> bytes:
    """A field name as msgpack fixstr (field names are short)."""
    b = name.encode()
    assert len(b) < 32
    return bytes([0xA0 | len(b)]) + b


def template(segments: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """The writer's constant bytes (uint8) and where each segment starts (int64, one more entry
    than segments: segment k is ``tmpl[starts[k]:starts[k + 1]]``)."""
    starts = np.zeros(len(segments) + 1, dtype=np.int64)
    for i, s in enumerate(segments):
        starts[i + 1] = starts[i] + len(s)
    return np.frombuffer(b"".join(segments), dtype=np.uint8).copy(), starts


@nb.njit(**JIT)
def seg(buf: np.ndarray, pos: int, tmpl: np.ndarray, starts: np.ndarray, k: int) -> int:
    for i in range(starts[k], starts[k + 1]):
        buf[pos] = tmpl[i]
        pos += 1
    return pos


@nb.njit(**JIT)
def f64(buf: np.ndarray, pos: int, x: float, fs: np.ndarray, fb: np.ndarray) -> int:
    fs[0] = x
    buf[pos] = 0xCB
    for i in range(8):  # big-endian
        buf[pos + 1 + i] = fb[7 - i]
    return pos + 9


@nb.njit(**JIT)
def int_(buf: np.ndarray, pos: int, v: int, fs: np.ndarray, fb: np.ndarray) -> int:
    """msgpack's shortest form of ``v`` (as msgspec writes a Python int)."""
    iv = fs.view(np.int64)
    if 0 <= v < 128:
        buf[pos] = v
        return pos + 1
    if -32 <= v < 0:
        buf[pos] = v + 256
        return pos + 1
    if v >= 0:
        if v < 256:
            code, nbytes = 0xCC, 1
        elif v < 65536:
            code, nbytes = 0xCD, 2
        elif v < 4294967296:
            code, nbytes = 0xCE, 4
        else:
            code, nbytes = 0xCF, 8
    elif v >= -128:
        code, nbytes = 0xD0, 1
    elif v >= -32768:
        code, nbytes = 0xD1, 2
    elif v >= -2147483648:
        code, nbytes = 0xD2, 4
    else:
        code, nbytes = 0xD3, 8
    iv[0] = v
    buf[pos] = code
    for i in range(nbytes):  # big-endian, two's complement
        buf[pos + 1 + i] = fb[nbytes - 1 - i]
    return pos + 1 + nbytes


@nb.njit(**JIT)
def bool_(buf: np.ndarray, pos: int, b: bool) -> int:
    buf[pos] = 0xC3 if b else 0xC2
    return pos + 1


@nb.njit(**JIT)
def vec(buf: np.ndarray, pos: int, a: np.ndarray, n: int, zero: bool, fs: np.ndarray, fb: np.ndarray) -> int:
    """``n`` floats of ``a`` (zeros if ``zero``) as an array: fixarray below 16, else array16."""
    if n < 16:
        buf[pos] = 0x90 | n
        pos += 1
    else:
        buf[pos] = 0xDC
        buf[pos + 1] = n >> 8
        buf[pos + 2] = n & 0xFF
        pos += 3
    for i in range(n):
        pos = f64(buf, pos, 0.0 if zero else a[i], fs, fb)
    return pos
