"""Compiled (numba) kernels of kinect-sim: an analytic ray cast of capsules and spheres, and the
Kinect v1 error model, each one pass over preallocated arrays.

Camera frame = optical frame (x right, y down, z forward); the ray of pixel (u, v) is
``(ru[u], rv[v], 1)`` with ``ru[u] = (u - cx) / fx`` and ``rv[v] = (v - cy) / fy``, so the ray
parameter t of a hit is its z-depth [m] directly. Everything here is plain arithmetic on float64
geometry and float32 images; the kernels allocate nothing and release the GIL.

Compiled on first use and cached on disk next to this file (numba ``cache=True``): the first
process after an install spends a few seconds compiling, later ones load the machine code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Columns of a primitive row: endpoint a (3), endpoint b (3), radius, camera frame [m];
#: a == b is a sphere.
PRIMITIVE_COLUMNS = 7


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _sphere_hit(dx: float, dy: float, dz: float, cx: float, cy: float, cz: float, r: float) -> float:
    """Smallest t > 0 where the ray t·d from the origin enters the sphere (c, r); inf when it misses."""
    bq = -(dx * cx + dy * cy + dz * cz)  # d·(o - c)
    cq = cx * cx + cy * cy + cz * cz - r * r
    dd = dx * dx + dy * dy + dz * dz
    h = bq * bq - dd * cq
    if h < 0.0:
        return math.inf
    t = (-bq - math.sqrt(h)) / dd
    return t if t > 0.0 else math.inf


@njit(cache=True, nogil=True, error_model="numpy")
def _cast_one(
    depth: np.ndarray, ru: np.ndarray, rv: np.ndarray, p: np.ndarray, u0: int, u1: int, v0: int, v1: int
) -> int:
    """Lower ``depth`` over the pixels [u0, u1) x [v0, v1) to the nearest entry into primitive ``p``.

    Capsule (a, b, r) with ba = b − a, ray t·d from the origin: the cylinder body is
    |(t d − a) − ((t d − a)·ba / |ba|²) ba|² = r², i.e. A t² + 2 B t + C = 0 with
    A = |ba|² |d|² − (ba·d)², B = −|ba|² d·a + (ba·a)(ba·d), C = |ba|² |a|² − (ba·a)² − r² |ba|²;
    an entry point beyond either end of the segment means the ray enters through that end's
    sphere instead (a capsule is convex and its end spheres lie inside the infinite cylinder, so
    a ray that misses the cylinder misses the capsule). C and ba·a depend on the primitive only.
    Returns the number of pixels tested.
    """
    ax, ay, az, bx, by, bz, r = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    bax, bay, baz = bx - ax, by - ay, bz - az
    baba = bax * bax + bay * bay + baz * baz
    sphere = baba < 1e-18
    # with o = 0: oa = −a, baoa = −ba·a, oaoa = |a|², C = baba |a|² − baoa² − r² baba
    baoa = -(bax * ax + bay * ay + baz * az)
    C = baba * (ax * ax + ay * ay + az * az) - baoa * baoa - r * r * baba
    for v in range(v0, v1):
        dy = rv[v]
        for u in range(u0, u1):
            dx = ru[u]
            if sphere:
                t = _sphere_hit(dx, dy, 1.0, ax, ay, az, r)
            else:
                t = _capsule_entry(dx, dy, ax, ay, az, bx, by, bz, r, bax, bay, baz, baba, baoa, C)
            if 0.0 < t < depth[v, u]:
                depth[v, u] = t
    return max(u1 - u0, 0) * max(v1 - v0, 0)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _capsule_entry(
    dx: float, dy: float, ax: float, ay: float, az: float, bx: float, by: float, bz: float, r: float,
    bax: float, bay: float, baz: float, baba: float, baoa: float, C: float,
) -> float:
    """t of the ray (dx, dy, 1)'s entry into the capsule (see :func:`_cast_one`); inf on a miss."""
    dd = dx * dx + dy * dy + 1.0
    bard = bax * dx + bay * dy + baz
    rdoa = -(dx * ax + dy * ay + az)
    A = baba * dd - bard * bard
    B = baba * rdoa - baoa * bard
    h = B * B - A * C
    if h < 0.0:
        return math.inf
    if baba * dd >= A * 1e12:  # along the axis: only the end spheres can be entered
        return min(_sphere_hit(dx, dy, 1.0, ax, ay, az, r), _sphere_hit(dx, dy, 1.0, bx, by, bz, r))
    t = (-B - math.sqrt(h)) / A
    y = baoa + t * bard
    if y <= 0.0:
        return _sphere_hit(dx, dy, 1.0, ax, ay, az, r)
    if y >= baba:
        return _sphere_hit(dx, dy, 1.0, bx, by, bz, r)
    return t


@njit(cache=True, nogil=True, error_model="numpy")
def _pixel_span(lo: float, hi: float, f: float, c: float, n: int) -> tuple[int, int]:
    """[first, last + 1) pixel indices whose centre's normalised coordinate lies in [lo, hi], one pixel margin."""
    p0 = math.floor(f * lo + c) - 1
    p1 = math.ceil(f * hi + c) + 2
    return max(p0, 0), min(p1, n)


@njit(cache=True, nogil=True, error_model="numpy")
def cast_primitives(
    depth: np.ndarray, ru: np.ndarray, rv: np.ndarray, fx: float, fy: float, cx: float, cy: float, prims: np.ndarray
) -> int:
    """Lower ``depth`` (H×W float32 z-depth [m], inf = nothing) to every primitive's nearer surface.

    Each primitive (a row of ``prims``, see :data:`PRIMITIVE_COLUMNS`) is cast only over the pixels
    of its image bounding box: the box of its two end spheres' bounding cubes projected (exact
    for a perspective camera, since the projection of a convex hull is the hull of the
    projections; the cube makes it a little larger). A primitive reaching behind the camera plane
    is cast over the whole image. Within the box each row is cast only over the columns its
    rays can meet the primitive in (:func:`_row_span`): a link seen obliquely covers a fraction of
    its box. Returns the number of pixels tested (for benchmarks).
    """
    h, w = depth.shape
    tested = 0
    if prims.shape[0] == 0:
        return 0
    for k in range(prims.shape[0]):
        p = prims[k]
        r = p[6]
        if max(p[2], p[5]) + r <= 1e-6:  # wholly behind the camera
            continue
        u0, u1, v0, v1 = 0, w, 0, h
        if min(p[2], p[5]) - r > 1e-3:
            xlo, xhi, ylo, yhi = math.inf, -math.inf, math.inf, -math.inf
            for e in range(2):
                ex, ey, ez = p[3 * e], p[3 * e + 1], p[3 * e + 2]
                for sx in (-r, r):
                    for sz in (-r, r):
                        q = (ex + sx) / (ez + sz)
                        xlo, xhi = min(xlo, q), max(xhi, q)
                        q = (ey + sx) / (ez + sz)
                        ylo, yhi = min(ylo, q), max(yhi, q)
            u0, u1 = _pixel_span(xlo, xhi, fx, cx, w)
            v0, v1 = _pixel_span(ylo, yhi, fy, cy, h)
            for v in range(v0, v1):  # each row over the columns its plane can meet the primitive in
                ru0, ru1 = _row_span(p, rv[v], fx, cx, u0, u1)
                tested += _cast_one(depth, ru, rv, p, ru0, ru1, v, v + 1)
        else:
            tested += _cast_one(depth, ru, rv, p, u0, u1, v0, v1)
    return tested


@njit(cache=True, nogil=True, error_model="numpy")
def _row_span(p: np.ndarray, rv: float, fx: float, cx: float, u0: int, u1: int) -> tuple[int, int]:
    """[first, last + 1) columns within [u0, u1) whose rays in the image row of normalised
    coordinate ``rv`` can meet primitive ``p`` (wholly in front of the camera); (u0, u0) if none.

    Every ray of the row lies in the plane y = rv z, so it can only meet the part of the
    primitive within r of that plane: the sub-segment whose points are within r of it (the
    signed distance is linear along the segment), swollen by r. Its columns are bounded, like
    the image box of :func:`cast_primitives`, by the corners of its end spheres' bounding cubes,
    with the same one-pixel margin, so no pixel the primitive covers is left out.
    """
    ax, ay, az, bx, by, bz, r = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    norm = math.sqrt(1.0 + rv * rv)
    sa = (ay - rv * az) / norm  # signed distances of the end points to the row's plane [m]
    sb = (by - rv * bz) / norm
    lim = r * (1.0 + 1e-9) + 1e-9
    ds = sb - sa
    if abs(ds) < 1e-15:
        if abs(sa) > lim:
            return u0, u0
        l0, l1 = 0.0, 1.0
    else:
        la, lb = (-lim - sa) / ds, (lim - sa) / ds
        l0, l1 = max(min(la, lb), 0.0), min(max(la, lb), 1.0)
        if l0 > l1:
            return u0, u0
    xlo, xhi = math.inf, -math.inf
    for lam in (l0, l1):
        ex, ez = ax + lam * (bx - ax), az + lam * (bz - az)
        for sx in (-r, r):
            for sz in (-r, r):
                q = (ex + sx) / (ez + sz)
                xlo, xhi = min(xlo, q), max(xhi, q)
    c0 = max(math.floor(fx * xlo + cx) - 1, u0)
    c1 = min(math.ceil(fx * xhi + cx) + 2, u1)
    return (c0, c1) if c0 < c1 else (u0, u0)


@njit(cache=True, nogil=True, error_model="numpy")
def kinect_noise(
    z: np.ndarray,
    out: np.ndarray,
    normal: np.ndarray,
    uniform: np.ndarray,
    noisy: bool,
    q: np.float32,
    min_mm: np.float32,
    max_mm: np.float32,
    min_m: np.float32,
    max_m: np.float32,
    jump_m: np.float32,
    shadow_prob: np.float32,
    keep_prob: np.float32,
) -> None:
    """Ideal z-depth ``z`` [m] (H×W float32, inf = nothing) → ``out`` uint16 [mm], 0 = invalid.

    The model of :class:`~anycontact.services.cameras.kinect_sim.KinectNoise`, every step in
    float32 like the array expressions it replaces: valid range on the ideal depth; disparity
    ``q / z`` in sub-pixel steps (``q`` = subpixel · f · b) plus ``normal`` (already scaled to
    sub-pixel steps), rounded, back to depth [mm] and range-checked again; projector shadow on
    the far side of a horizontal depth step larger than ``jump_m`` with probability
    ``shadow_prob``; dropouts where the uniform draw exceeds ``keep_prob``. ``normal`` and
    ``uniform`` are H·W draws for this frame.
    """
    h, w = z.shape
    eps = np.float32(1e-3)
    k1000 = np.float32(1000.0)
    q1000 = q * k1000
    for v in range(h):
        row = v * w
        for u in range(w):
            zz = z[v, u]
            valid = zz >= min_m and zz <= max_m
            if noisy:
                d = q / zz + normal[row + u]
                d = np.float32(np.rint(d))
                if d < eps:
                    d = eps
                d = q1000 / d
                valid = valid and d >= min_mm and d <= max_mm
                x = uniform[row + u]
                shadow = (u >= 1 and (zz - z[v, u - 1]) > jump_m) or (u + 1 < w and (zz - z[v, u + 1]) > jump_m)
                if shadow and x < shadow_prob:
                    valid = False
                if x > keep_prob:
                    valid = False
            else:
                d = zz * k1000
            out[v, u] = np.uint16(np.rint(d)) if valid else np.uint16(0)
