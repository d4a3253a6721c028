"""One compiled call over many preallocated arrays without passing each one: an address table.

Why: numba's dispatcher types and unboxes every array argument on every call. With the ~60 arrays
of the estimator's cycle that costs ~4-6 µs back to back and ~60 µs on a host whose caches were
taken by other work between two robot cycles (measured: a no-op kernel of 66 array arguments, 5 ms
apart, p50 60 µs; of 3 arguments 19 µs) — which is how the services run, once every period.
Instead the arrays' addresses and shapes are written once into one int64 table
(:class:`AddressTable`, :func:`table_of`) and the kernel rebuilds zero-copy views of them
(:func:`f64_1d` ...) in a few instructions each. Used where it paid: the estimator's two calls and
the controller's; tried and not kept for the estimate writer's 14 arrays (1 µs less back to back,
nothing measurable 4.5 ms apart: that call's cost is its own code, not its arguments).

Contract (checked by :class:`AddressTable`): every array is float64 or int64, C-contiguous (or,
for the ``*_f`` views, Fortran-contiguous: Pinocchio's matrices), and is **never rebound** by its
owner while the table is used (it is updated in place only); the table keeps a reference to each
array (:class:`AddressTable`), so a rebound array would be stale, never freed memory. Arrays that
are replaced at run time (a new contact report, a resized basis) stay ordinary arguments.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np
from numba import types
from numba.extending import intrinsic

from anycontact.common.kernels import JIT

#: columns of a table row: address, then up to four dimensions
ROW = 5


def _address_as_pointer(dtype: types.Type) -> object:
    """An intrinsic that turns an int64 address into a ``dtype*`` (for ``numba.carray``)."""
    pointer = types.CPointer(dtype)

    @intrinsic
    def cast(typingctx, addr):
        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(pointer))

        return pointer(types.int64), codegen

    return cast


_f64_ptr = _address_as_pointer(types.float64)
_i64_ptr = _address_as_pointer(types.int64)
_i32_ptr = _address_as_pointer(types.int32)


@nb.njit(inline="always", **JIT)
def f64_1d(tab: np.ndarray, k: int) -> np.ndarray:
    return nb.carray(_f64_ptr(tab[k, 0]), (tab[k, 1],))


@nb.njit(inline="always", **JIT)
def f64_2d(tab: np.ndarray, k: int) -> np.ndarray:
    return nb.carray(_f64_ptr(tab[k, 0]), (tab[k, 1], tab[k, 2]))


@nb.njit(inline="always", **JIT)
def f64_2d_f(tab: np.ndarray, k: int) -> np.ndarray:
    return nb.farray(_f64_ptr(tab[k, 0]), (tab[k, 1], tab[k, 2]))


@nb.njit(inline="always", **JIT)
def f64_3d(tab: np.ndarray, k: int) -> np.ndarray:
    return nb.carray(_f64_ptr(tab[k, 0]), (tab[k, 1], tab[k, 2], tab[k, 3]))


@nb.njit(inline="always", **JIT)
def f64_4d(tab: np.ndarray, k: int) -> np.ndarray:
    return nb.carray(_f64_ptr(tab[k, 0]), (tab[k, 1], tab[k, 2], tab[k, 3], tab[k, 4]))


@nb.njit(inline="always", **JIT)
def i64_1d(tab: np.ndarray, k: int) -> np.ndarray:
    return nb.carray(_i64_ptr(tab[k, 0]), (tab[k, 1],))


@nb.njit(inline="always", **JIT)
def i64_2d(tab: np.ndarray, k: int) -> np.ndarray:
    """An int64 (rows, cols) array: e.g. another address table, so one table can carry several."""
    return nb.carray(_i64_ptr(tab[k, 0]), (tab[k, 1], tab[k, 2]))


@nb.njit(inline="always", **JIT)
def i32_1d(tab: np.ndarray, k: int) -> np.ndarray:
    return nb.carray(_i32_ptr(tab[k, 0]), (tab[k, 1],))


class AddressTable:
    """The (len(arrays), ROW) int64 table of ``arrays`` (``.table``) and the arrays it points into.

    ``layout``: one code per array, what the kernel reads it as: ``"f"`` float64 C-contiguous,
    ``"F"`` float64 Fortran-contiguous 2-D, ``"i"`` int64 C-contiguous, ``"j"`` int32 C-contiguous (the
    ndim is the array's)."""

    def __init__(self, arrays: Sequence[np.ndarray], layout: str) -> None:
        if len(arrays) != len(layout):
            raise ValueError(f"{len(arrays)} arrays but {len(layout)} layout codes")
        self.arrays = tuple(arrays)  # keeps every array alive as long as the table
        self.table = np.zeros((len(arrays), ROW), dtype=np.int64)
        for k, (a, code) in enumerate(zip(self.arrays, layout, strict=True)):
            want = {"i": np.int64, "j": np.int32}.get(code, np.float64)
            contiguous = a.flags["F_CONTIGUOUS"] if code == "F" else a.flags["C_CONTIGUOUS"]
            if not isinstance(a, np.ndarray) or a.dtype != want or not contiguous or a.ndim > ROW - 1:
                raise ValueError(f"array {k} ({getattr(a, 'dtype', type(a))}, shape {getattr(a, 'shape', '?')}) "
                                 f"cannot be read as layout {code!r}")
            if code == "F" and a.ndim != 2:
                raise ValueError(f"array {k}: layout 'F' is for 2-D arrays")
            self.table[k, 0] = a.ctypes.data
            self.table[k, 1:1 + a.ndim] = a.shape

    def stale(self, arrays: Sequence[np.ndarray]) -> list[int]:
        """Indices whose array is no longer the one in the table (an owner rebound it): for tests."""
        return [k for k, a in enumerate(arrays) if a is not self.arrays[k]]


def table_of(arrays: Sequence[np.ndarray]) -> AddressTable:
    """The :class:`AddressTable` of ``arrays``, each read as what it is: int64 (``"i"``), a Fortran-ordered
    2-D float64 (``"F"``, Pinocchio's matrices) or a C-contiguous float64 (``"f"``)."""
    codes = "".join("i" if a.dtype == np.int64 else "F" if a.ndim == 2 and not a.flags["C_CONTIGUOUS"] else "f"
                    for a in arrays)
    return AddressTable(arrays, codes)
