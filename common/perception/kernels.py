"""The per-pixel part of contact localisation as one compiled (numba) pass: foreground, deprojection,
workspace box and the robot self-filter (steps 1-4 of :mod:`.localizer`).

Every pixel of the sub-sampled depth image is visited once; only the few pixels that survive all
four tests (the human candidates) leave the kernel, with their world points, so the array code
after it works on hundreds of points instead of the image's tens of thousands. Outputs go into
preallocated arrays; nothing is allocated and the GIL is released.

Compiled on first use and cached on disk next to this file (numba ``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _capsule_distance(
    px: float, py: float, pz: float, cap_a: np.ndarray, cap_ab: np.ndarray, cap_ab_len2: np.ndarray,
    cap_r: np.ndarray, c: int,
) -> float:
    """Signed distance [m] of the world point (px, py, pz) to the surface of capsule ``c``."""
    ax, ay, az = px - cap_a[c, 0], py - cap_a[c, 1], pz - cap_a[c, 2]
    bx, by, bz = cap_ab[c, 0], cap_ab[c, 1], cap_ab[c, 2]
    t = (ax * bx + ay * by + az * bz) / cap_ab_len2[c]
    t = min(max(t, 0.0), 1.0)
    ex, ey, ez = ax - t * bx, ay - t * by, az - t * bz
    return math.sqrt(ex * ex + ey * ey + ez * ez) - cap_r[c]


@njit(cache=True, nogil=True, error_model="numpy")
def classify_pixels(
    depth: np.ndarray,
    threshold: np.ndarray,
    rays: np.ndarray,
    origin: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    cap_a: np.ndarray,
    cap_ab: np.ndarray,
    cap_ab_len2: np.ndarray,
    cap_r: np.ndarray,
    margin: float,
    human_idx: np.ndarray,
    human_pts: np.ndarray,
    human_dist: np.ndarray,
    human_cap: np.ndarray,
    robot_idx: np.ndarray,
) -> tuple[int, int, int]:
    """Sort the pixels of ``depth`` (H×W uint16 mm, 0 = invalid) into robot and human candidates.

    A pixel is foreground when valid and below ``threshold`` (H×W uint16 mm, the background
    model's); its world point is ``origin + z · rays[i]`` (``rays``: (H·W, 3) world displacement
    per metre of z-depth, i = flat pixel index); it counts when inside the box [lo, hi] (world,
    m); it is the robot when within ``margin`` [m] of a capsule surface (segment a → a + ab in
    world, radius r; ``cap_ab_len2`` = max(|ab|², tiny)), else a human candidate.

    Writes the flat indices of the robot pixels to ``robot_idx`` and those of the human
    candidates with their world points, their signed distance to the nearest capsule [m] and
    that capsule's index to ``human_idx`` / ``human_pts`` / ``human_dist`` / ``human_cap`` (each
    sized H·W; the first capsule of equal ones) and returns (foreground pixels inside the box,
    human candidates, robot pixels).

    A robot pixel needs only one capsule within the margin: it is tested first against the
    capsule of the previous robot pixel, and the scan over the capsules stops at the first one
    within the margin (most foreground pixels are the robot's, so most cost one distance instead
    of one per capsule). A human candidate's distances are all computed, in capsule order, as
    before: its nearest capsule and distance are the same bit for bit.
    """
    h, w = depth.shape
    n_caps = cap_a.shape[0]
    n_fg = 0
    n_h = 0
    n_r = 0
    ox, oy, oz = origin[0], origin[1], origin[2]
    hint = 0  # the capsule that took the last robot pixel: neighbouring pixels mostly lie on it too
    for v in range(h):
        for u in range(w):
            d = depth[v, u]
            if d == 0 or d >= threshold[v, u]:
                continue
            i = v * w + u
            z = d * 1e-3
            px = ox + z * rays[i, 0]
            py = oy + z * rays[i, 1]
            pz = oz + z * rays[i, 2]
            if px < lo[0] or px > hi[0] or py < lo[1] or py > hi[1] or pz < lo[2] or pz > hi[2]:
                continue
            n_fg += 1
            # the robot: any capsule within the margin (the hint first, then the others in order);
            # a human candidate: none is, and every distance was computed in capsule order
            robot = n_caps > 0 and _capsule_distance(px, py, pz, cap_a, cap_ab, cap_ab_len2, cap_r, hint) < margin
            best = math.inf
            best_c = 0
            if not robot:
                for c in range(n_caps):
                    dist = _capsule_distance(px, py, pz, cap_a, cap_ab, cap_ab_len2, cap_r, c)
                    if dist < margin:
                        robot = True
                        hint = c
                        break
                    if dist < best:
                        best = dist
                        best_c = c
            if robot:
                robot_idx[n_r] = i
                n_r += 1
            else:
                human_idx[n_h] = i
                human_pts[n_h, 0] = px
                human_pts[n_h, 1] = py
                human_pts[n_h, 2] = pz
                human_dist[n_h] = best
                human_cap[n_h] = best_c
                n_h += 1
    return n_fg, n_h, n_r


#: :func:`fit_patch_sphere` results
FIT_OK, FIT_NONE, FIT_SINGULAR = 0, 1, 2


@njit(cache=True, nogil=True, inline="always")
def _add_row(M: np.ndarray, rhs: np.ndarray, g0: float, g1: float, g2: float, g3: float, e: float) -> None:
    """Add one least-squares row g·x = e to the normal equations (upper triangle of M, and rhs)."""
    M[0, 0] += g0 * g0
    M[0, 1] += g0 * g1
    M[0, 2] += g0 * g2
    M[0, 3] += g0 * g3
    M[1, 1] += g1 * g1
    M[1, 2] += g1 * g2
    M[1, 3] += g1 * g3
    M[2, 2] += g2 * g2
    M[2, 3] += g2 * g3
    M[3, 3] += g3 * g3
    rhs[0] += g0 * e
    rhs[1] += g1 * e
    rhs[2] += g2 * e
    rhs[3] += g3 * e


@njit(cache=True, nogil=True, inline="always")
def _symmetrise(M: np.ndarray) -> None:
    for i in range(4):
        for j in range(i):
            M[i, j] = M[j, i]


@njit(cache=True, nogil=True, error_model="numpy")
def _solve4(M: np.ndarray, rhs: np.ndarray, out: np.ndarray) -> bool:
    """Solve the 4x4 system M x = rhs into ``out`` (Gaussian elimination, partial pivoting; M, rhs
    overwritten). False when a pivot is negligible against the matrix's scale (singular)."""
    scale = 0.0
    for i in range(4):
        for j in range(4):
            scale = max(scale, abs(M[i, j]))
    if scale == 0.0:
        return False
    for k in range(4):
        p = k
        for i in range(k + 1, 4):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if abs(M[p, k]) <= 1e-13 * scale:
            return False
        if p != k:
            for j in range(4):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            rhs[k], rhs[p] = rhs[p], rhs[k]
        for i in range(k + 1, 4):
            f = M[i, k] / M[k, k]
            for j in range(k, 4):
                M[i, j] -= f * M[k, j]
            rhs[i] -= f * rhs[k]
    for k in range(3, -1, -1):
        acc = rhs[k]
        for j in range(k + 1, 4):
            acc -= M[k, j] * out[j]
        out[k] = acc / M[k, k]
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def fit_patch_sphere(
    pts: np.ndarray,
    d: np.ndarray,
    i0: int,
    fit_radius: float,
    fit_band: float,
    min_points: int,
    iterations: int,
    out: np.ndarray,
) -> int:
    """Sphere fitted to a cluster's patch next to the robot (the numeric part of
    :meth:`.localizer.ContactLocalizer._patch_estimate`, same steps, no array temporaries).

    ``pts``: (N, 3) cluster points (world, m); ``d``: (N,) their distance to the robot surface [m];
    ``i0``: the nearest point. The patch is the points within ``fit_radius`` of ``pts[i0]`` and at
    most ``fit_band`` farther from the robot. Algebraic fit (``|x|² = 2 c·x + k`` on centred
    points), refitted once without residuals above max(2.5 RMS, 2 mm), then ``iterations``
    Gauss-Newton steps on the geometric residuals ``|p - c| - r``. Least squares through the 4x4
    normal equations (the numpy version uses ``lstsq``: the same solution up to rounding).

    Writes (centre x, y, z, radius) to ``out`` (4,) and returns FIT_OK; FIT_NONE when the patch
    has too few points or the algebraic fit has no real radius (no plausible sphere);
    FIT_SINGULAR when a normal-equation system is singular (the caller falls back to ``lstsq``).
    """
    n = pts.shape[0]
    idx = np.empty(n, np.int64)
    p0x, p0y, p0z = pts[i0, 0], pts[i0, 1], pts[i0, 2]
    r_max2 = fit_radius * fit_radius
    d_max = d[i0] + fit_band
    k = 0
    for i in range(n):
        ex, ey, ez = pts[i, 0] - p0x, pts[i, 1] - p0y, pts[i, 2] - p0z
        if ex * ex + ey * ey + ez * ez < r_max2 and d[i] < d_max:
            idx[k] = i
            k += 1
    M = np.empty((4, 4))
    rhs = np.empty(4)
    sol = np.empty(4)
    cx = cy = cz = r = 0.0
    for _ in range(2):
        if k < min_points:
            return FIT_NONE
        mx = my = mz = 0.0
        for j in range(k):
            i = idx[j]
            mx += pts[i, 0]
            my += pts[i, 1]
            mz += pts[i, 2]
        mx /= k
        my /= k
        mz /= k
        M[:, :] = 0.0
        rhs[:] = 0.0
        for j in range(k):
            i = idx[j]
            x0, x1, x2 = pts[i, 0] - mx, pts[i, 1] - my, pts[i, 2] - mz
            b = x0 * x0 + x1 * x1 + x2 * x2
            _add_row(M, rhs, 2.0 * x0, 2.0 * x1, 2.0 * x2, 1.0, b)
        _symmetrise(M)
        if not _solve4(M, rhs, sol):
            return FIT_SINGULAR
        r2 = sol[3] + sol[0] * sol[0] + sol[1] * sol[1] + sol[2] * sol[2]
        if r2 <= 0:
            return FIT_NONE
        cx, cy, cz, r = sol[0] + mx, sol[1] + my, sol[2] + mz, math.sqrt(r2)
        ss = 0.0
        for j in range(k):
            i = idx[j]
            ex, ey, ez = pts[i, 0] - cx, pts[i, 1] - cy, pts[i, 2] - cz
            res = abs(math.sqrt(ex * ex + ey * ey + ez * ez) - r)
            ss += res * res
        lim = max(2.5 * math.sqrt(ss / k), 0.002)
        kept = 0
        for j in range(k):
            i = idx[j]
            ex, ey, ez = pts[i, 0] - cx, pts[i, 1] - cy, pts[i, 2] - cz
            if abs(math.sqrt(ex * ex + ey * ey + ez * ez) - r) <= lim:
                idx[kept] = i
                kept += 1
        if kept == k:
            break
        k = kept
    for _ in range(iterations):
        M[:, :] = 0.0
        rhs[:] = 0.0
        for j in range(k):
            i = idx[j]
            vx, vy, vz = pts[i, 0] - cx, pts[i, 1] - cy, pts[i, 2] - cz
            nv = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-9)
            _add_row(M, rhs, -vx / nv, -vy / nv, -vz / nv, -1.0, r - nv)
        _symmetrise(M)
        if not _solve4(M, rhs, sol):
            return FIT_SINGULAR
        cx += sol[0]
        cy += sol[1]
        cz += sol[2]
        r += sol[3]
        if max(abs(sol[0]), abs(sol[1]), abs(sol[2]), abs(sol[3])) < 1e-5:
            break
    out[0], out[1], out[2], out[3] = cx, cy, cz, r
    return FIT_OK


def warm_up() -> None:
    """Load (or compile) :func:`classify_pixels` and :func:`fit_patch_sphere` for the argument types the
    localiser passes, so the first real frame does not pay for it (loading from the cache takes ~0.4 s,
    compiling seconds).

    Both image kinds: a read-only view (a frame decoded from the wire, ``np.frombuffer``) and a
    writable one (a frame rendered in the same process), each sub-sampled (a strided view).
    """
    pixels = 4
    out_idx, out_pts, out_dist = np.zeros(pixels, np.int64), np.zeros((pixels, 3)), np.zeros(pixels)
    caps = np.zeros((1, 3))
    for writable in (False, True):
        full = np.zeros((4, 4), np.uint16)
        full.setflags(write=writable)
        classify_pixels(
            full[::2, ::2], np.zeros((2, 2), np.uint16), np.zeros((pixels, 3)), np.zeros(3), np.zeros(3),
            np.zeros(3), caps, caps, np.ones(1), np.ones(1), 0.0, out_idx, out_pts, out_dist, out_idx, out_idx,
        )
    fit_patch_sphere(out_pts, np.zeros(pixels), 0, 0.08, 0.035, 12, 3, np.zeros(4))
