"""The estimator's :class:`~anycontact.common.messages.ContactEstimate` written straight to msgpack
by one compiled call (:class:`EstimateWriter`), the same bytes as
``messages.encode(estimate_message(...))`` of :mod:`anycontact.services.estimator.service`.

Why: building the message Struct (two Structs, ten ``tolist`` conversions, the observable rows)
and encoding it cost ~10 µs of the estimator's ~45 µs per cycle on the project's host; writing the
wire format from the estimator's own arrays costs one kernel call. The format is msgspec's for
these types (:mod:`anycontact.common.messages`): a map per Struct with every field in declaration
order, floats as float64 (0xcb), ints in their shortest form, bools 0xc2/0xc3, fixed-length float
lists as arrays (the primitives: :mod:`anycontact.common.msgpack_kernels`). The field order is
checked against the Structs when this module is imported, and ``tests/test_estimator_wire.py``
compares the bytes with msgspec's on recorded cycles (contact, free motion, missing and stale points).

The values follow ``estimate_message``: the first contact is reported; link, point and σ are zero
without a usable point; ``observable`` holds the first ``rank`` (≤ 3) basis columns as rows;
``point_age`` 0 when there is no point; non-finite diagnostics (ratio, fit error) become 0.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from anycontact.common import messages as m
from anycontact.common.estimation import kernels as kern
from anycontact.common.estimation.estimator import ContactEstimator
from anycontact.common.kernels import JIT
from anycontact.common.msgpack_kernels import INT64_END as _INT64_END
from anycontact.common.msgpack_kernels import STAMPS_FIELDS, check_layout, template
from anycontact.common.msgpack_kernels import bool_ as _bool
from anycontact.common.msgpack_kernels import f64 as _f64
from anycontact.common.msgpack_kernels import int_ as _int
from anycontact.common.msgpack_kernels import key as _key
from anycontact.common.msgpack_kernels import map_header as _map
from anycontact.common.msgpack_kernels import seg as _seg
from anycontact.common.msgpack_kernels import vec as _vec

#: the fields as this writer emits them (checked against the Structs at import)
_STAMPS = STAMPS_FIELDS
_ECHO = ("seq", "fri_seq", "epoch", "krc_time", "period", "q", "qd", "in_torque_mode")
_ESTIMATE = ("v", "seq", "stamps", "state", "r", "detected", "link", "point_link", "point_world", "F_hat", "observable",
             "rank", "point_age", "point_stale", "point_status", "force_valid", "isolated_link", "link_consistent",
             "fit_error", "fit_consistent", "detection_ratio", "threshold", "n_contacts", "sigma")
check_layout(((m.Stamps, _STAMPS), (m.StateEcho, _ECHO), (m.ContactEstimate, _ESTIMATE)), __name__)


def _template() -> tuple[np.ndarray, np.ndarray]:
    """The constant bytes between the values (map headers and keys), in writing order: segment k
    precedes value k."""
    segs = [_map(len(_ESTIMATE)) + _key("v"), _key("seq"), _key("stamps") + _map(len(_STAMPS)) + _key(_STAMPS[0])]
    segs += [_key(s) for s in _STAMPS[1:]]
    segs += [_key("state") + _map(len(_ECHO)) + _key(_ECHO[0])]
    segs += [_key(s) for s in _ECHO[1:]]
    segs += [_key(s) for s in _ESTIMATE[4:]]
    return template(segs)


@nb.njit(**JIT)
def _finite(x: float) -> float:
    return x if -1e300 < x < 1e300 else 0.0


@nb.njit(**JIT)
def write_estimate(buf: np.ndarray, tmpl: np.ndarray, starts: np.ndarray, fs: np.ndarray, fb: np.ndarray,
                   version: int, stamps: np.ndarray, seq: int, fri_seq: int, epoch: int, krc_time: float,
                   period: float, q: np.ndarray, qd: np.ndarray, in_torque_mode: bool, r: np.ndarray,
                   link: np.ndarray, point_link: np.ndarray, point_world: np.ndarray, force: np.ndarray,
                   basis: np.ndarray, sigma: np.ndarray, threshold: np.ndarray, out_f: np.ndarray,
                   out_i: np.ndarray) -> int:
    """The msgpack bytes of the estimate into ``buf`` (uint8); returns their length. ``stamps``
    (8,) int64 in :class:`~anycontact.common.messages.Stamps` order; ``out_f`` / ``out_i`` the
    estimator's cycle scalars (kernels.OF_* / OI_*); ``fs`` (1,) float64 scratch, ``fb`` its bytes."""
    ok = out_i[kern.OI_STATUS] == kern.P_OK
    known = out_i[kern.OI_N] > 0
    rank = out_i[kern.OI_RANK] if ok else 0
    if rank > 3:
        rank = 3
    k = 0
    pos = _seg(buf, 0, tmpl, starts, k)
    pos = _int(buf, pos, version, fs, fb)
    k += 1
    pos = _seg(buf, pos, tmpl, starts, k)
    pos = _int(buf, pos, seq, fs, fb)
    for i in range(8):
        k += 1
        pos = _seg(buf, pos, tmpl, starts, k)
        pos = _int(buf, pos, stamps[i], fs, fb)
    for v in (seq, fri_seq, epoch):
        k += 1
        pos = _seg(buf, pos, tmpl, starts, k)
        pos = _int(buf, pos, v, fs, fb)
    for x in (krc_time, period):
        k += 1
        pos = _seg(buf, pos, tmpl, starts, k)
        pos = _f64(buf, pos, x, fs, fb)
    n = q.shape[0]
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), q, n, False, fs, fb)
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), qd, n, False, fs, fb)
    k += 1
    pos = _bool(buf, _seg(buf, pos, tmpl, starts, k), in_torque_mode)
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), r, n, False, fs, fb)
    k += 1
    pos = _bool(buf, _seg(buf, pos, tmpl, starts, k), out_i[kern.OI_DETECTED] != 0)
    k += 1
    pos = _int(buf, _seg(buf, pos, tmpl, starts, k), link[0] if known else 0, fs, fb)
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), point_link[0], 3, not known, fs, fb)
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), point_world[0], 3, not known, fs, fb)
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), force[0], 3, False, fs, fb)
    k += 1
    pos = _seg(buf, pos, tmpl, starts, k)
    buf[pos] = 0x99  # 9 floats: the observable rows (basis columns), zeros beyond the rank
    pos += 1
    for row in range(3):
        for c in range(3):
            pos = _f64(buf, pos, basis[c, row] if row < rank else 0.0, fs, fb)
    k += 1
    pos = _int(buf, _seg(buf, pos, tmpl, starts, k), rank, fs, fb)
    age = out_f[kern.OF_AGE]
    k += 1
    pos = _f64(buf, _seg(buf, pos, tmpl, starts, k), age if age < 1e300 else 0.0, fs, fb)
    k += 1
    pos = _bool(buf, _seg(buf, pos, tmpl, starts, k), not ok)
    k += 1
    pos = _int(buf, _seg(buf, pos, tmpl, starts, k), out_i[kern.OI_STATUS], fs, fb)
    k += 1
    pos = _bool(buf, _seg(buf, pos, tmpl, starts, k), out_i[kern.OI_VALID] != 0)
    k += 1
    pos = _int(buf, _seg(buf, pos, tmpl, starts, k), out_i[kern.OI_ISOLATED], fs, fb)
    k += 1
    pos = _bool(buf, _seg(buf, pos, tmpl, starts, k), out_i[kern.OI_LINK_OK] != 0)
    k += 1
    pos = _f64(buf, _seg(buf, pos, tmpl, starts, k), _finite(out_f[kern.OF_FIT]), fs, fb)
    k += 1
    pos = _bool(buf, _seg(buf, pos, tmpl, starts, k), out_i[kern.OI_FIT_OK] != 0)
    k += 1
    pos = _f64(buf, _seg(buf, pos, tmpl, starts, k), _finite(out_f[kern.OF_RATIO]), fs, fb)
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), threshold, n, False, fs, fb)
    k += 1
    pos = _int(buf, _seg(buf, pos, tmpl, starts, k), out_i[kern.OI_N], fs, fb)
    k += 1
    pos = _vec(buf, _seg(buf, pos, tmpl, starts, k), sigma, 3, not ok, fs, fb)
    return pos


class EstimateWriter:
    """Encodes the estimator's current output (:class:`~anycontact.common.estimation.estimator.ContactEstimator`)
    with the robot state it answers into the bytes of a ContactEstimate (see the module docstring)."""

    def __init__(self, estimator: ContactEstimator) -> None:
        self.estimator = estimator
        self._tmpl, self._starts = _template()
        self._buf = np.zeros(4096, dtype=np.uint8)
        self._fs = np.zeros(1)
        self._fb = self._fs.view(np.uint8)
        self.stamps = np.zeros(8, dtype=np.int64)  # Stamps in field order, filled by the caller

    def encode(self, state: m.RobotStateView, q: np.ndarray, qd: np.ndarray) -> bytes | None:
        """The payload for ``state`` (its seq, epoch, clock, mode; ``q``, ``qd`` its positions and
        velocities as arrays) and the estimator's last cycle; stamps from :attr:`stamps`. None when
        an integer of the state does not fit int64 (valid on the wire up to 2⁶⁴ − 1, never sent by
        the robot service): the caller encodes the message Struct instead."""
        est = self.estimator
        out = est.out
        if not (state.seq | state.fri_seq | state.epoch) < _INT64_END:
            return None
        n = write_estimate(self._buf, self._tmpl, self._starts, self._fs, self._fb, m.SCHEMA_VERSION, self.stamps,
                           int(state.seq), int(state.fri_seq), int(state.epoch), float(state.krc_time),
                           float(state.period), q, qd, bool(state.in_torque_mode), out.r, out.link, out.point_link,
                           out.point_world, out.force, out.basis, out.sigma, out.threshold_on, est._out_f,
                           est._out_i)
        return self._buf[:n].tobytes()
