"""The compiled small-algebra helpers of common/kernels.py that the control kernels and the sim's
Cartesian law share: matvec/matmul sum in index order from 0.0 (so swapping a hand-written loop for
them changes no bit), and chain_views are the chain array's rows, not copies."""

from __future__ import annotations

import numpy as np

from anycontact.common import kernels as k


def _ordered_dot(row, col) -> float:
    s = 0.0
    for a, b in zip(row.tolist(), col.tolist(), strict=True):
        s += a * b
    return s


def test_matvec_is_the_in_order_sum_over_the_first_len_x_columns():
    rng = np.random.default_rng(3)
    A, x = rng.normal(size=(6, 9)), rng.normal(size=7)  # A wider than x: columns 7, 8 are not read
    out = np.full(6, np.nan)
    k.matvec(A, x, out)
    want = np.array([_ordered_dot(A[i, :7], x) for i in range(6)])
    assert out.tobytes() == want.tobytes()
    np.testing.assert_allclose(out, A[:, :7] @ x, rtol=1e-14, atol=1e-14)


def test_matmul_is_the_in_order_sum_over_the_rows_of_b():
    rng = np.random.default_rng(4)
    A, B = rng.normal(size=(3, 7)), rng.normal(size=(7, 3))
    out = np.full((3, 3), np.nan)
    k.matmul(A, B, out)
    want = np.array([[_ordered_dot(A[i], B[:, j]) for j in range(3)] for i in range(3)])
    assert out.tobytes() == want.tobytes()
    np.testing.assert_allclose(out, A @ B, rtol=1e-14, atol=1e-14)


def test_chain_views_are_the_rows_of_the_chain_array():
    chain = np.arange(8 * k.CHAIN_ROWS * 3, dtype=float).reshape(8, k.CHAIN_ROWS, 3)
    R, p, a, w, v, wd, acc = k.chain_views(chain)
    assert R.shape == (8, 3, 3) and np.array_equal(R, chain[:, k.ROT:k.ROT + 3, :])
    for view, row in ((p, k.POS), (a, k.AXIS), (w, k.OMEGA), (v, k.VEL), (wd, k.OMEGA_DOT), (acc, k.ACC)):
        assert np.array_equal(view, chain[:, row, :])
    acc[2, 1] = -1.0  # a view: writing through it writes the chain
    assert chain[2, k.ACC, 1] == -1.0
