"""The compiled patch-sphere fit (kernels.fit_patch_sphere) against its lstsq version in the localiser."""

from __future__ import annotations

import numpy as np
import pytest

from anycontact.common.perception.kernels import FIT_NONE, FIT_OK, FIT_SINGULAR, fit_patch_sphere
from anycontact.common.perception.localizer import PerceptionConfig, _fit_patch_sphere_lstsq

CFG = PerceptionConfig()


def _patch(
    rng: np.random.Generator, n: int, radius: float, noise_m: float, outliers: int
) -> tuple[np.ndarray, np.ndarray]:
    """Points on the camera-facing cap of a sphere (centre 1 m away, like a hand), with depth noise
    and a few stray points; d = distance to a plane below the sphere (the "robot surface")."""
    centre = np.array([0.3, -0.2, 1.0])
    theta = rng.uniform(0, 2 * np.pi, n)
    phi = rng.uniform(0, 1.1, n)  # up to ~63 deg from the viewing axis
    dirs = np.stack([np.sin(phi) * np.cos(theta), np.sin(phi) * np.sin(theta), -np.cos(phi)], axis=1)
    pts = centre + radius * dirs + rng.normal(0, noise_m, (n, 3))
    pts[:outliers] += rng.normal(0, 0.02, (outliers, 3))
    d = pts[:, 1] - (centre[1] - radius - 0.01)
    return np.ascontiguousarray(pts), np.ascontiguousarray(d)


@pytest.mark.parametrize("seed", range(12))
def test_kernel_matches_the_lstsq_fit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts, d = _patch(rng, int(rng.integers(40, 400)), rng.uniform(0.02, 0.06), 0.001, int(rng.integers(0, 8)))
    i0 = int(np.argmin(d))
    out = np.empty(4)
    status = fit_patch_sphere(pts, d, i0, CFG.fit_radius_m, CFG.fit_band_m, CFG.fit_min_points,
                              CFG.fit_geometric_iterations, out)
    ref = _fit_patch_sphere_lstsq(pts, d, i0, CFG)
    assert ref is not None and status == FIT_OK
    np.testing.assert_allclose(out[:3], ref[0], rtol=0, atol=1e-9)
    assert abs(out[3] - ref[1]) < 1e-9
    assert 0.01 < out[3] < 0.07  # and it is the sphere: the radius was drawn in [0.02, 0.06]


def test_too_small_a_patch_gives_no_fit() -> None:
    pts, d = _patch(np.random.default_rng(0), CFG.fit_min_points - 1, 0.04, 0.001, 0)
    i0 = int(np.argmin(d))
    status = fit_patch_sphere(pts, d, i0, CFG.fit_radius_m, CFG.fit_band_m, CFG.fit_min_points, 3, np.empty(4))
    assert status == FIT_NONE
    assert _fit_patch_sphere_lstsq(pts, d, i0, CFG) is None


def test_degenerate_patch_is_left_to_lstsq() -> None:
    """All points on one line: the normal equations are singular, the kernel says so."""
    t = np.linspace(0, 0.03, 30)
    pts = np.ascontiguousarray(np.stack([t, np.zeros_like(t), np.ones_like(t)], axis=1))
    status = fit_patch_sphere(pts, t.copy(), 0, CFG.fit_radius_m, CFG.fit_band_m, CFG.fit_min_points, 3, np.empty(4))
    assert status == FIT_SINGULAR
