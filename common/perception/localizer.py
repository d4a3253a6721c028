"""Contact localisation from one depth image and the robot's configuration (plain code, no I/O).

Pipeline of :meth:`ContactLocalizer.process` (every image is the depth frame sub-sampled by
``stride``, 320x240 for a Kinect frame at the default stride 2). Steps 1-4 look at every pixel and
run as one compiled pass (:func:`.kernels.classify_pixels`); steps 5-6 work on the few human
candidates it leaves, in numpy, OpenCV and one more compiled kernel:

1. Foreground: valid pixels nearer than the static background model (every valid pixel while
   none was learned). ``process(..., learn_background=True)`` also folds the frame into the
   background model (robot pixels left out, as step 4 finds them), so a service is ready from its
   first frame and learns while it locates (:mod:`.background`).
2. Deprojection of the foreground pixels to world points with the intrinsics and the camera pose
   (precomputed per-pixel rays, one multiply-add per point).
3. Workspace box: points outside the box (floor, walls, far clutter) are dropped.
4. Robot self-filter: the signed distance of every point to every link capsule of the parameter
   file at the robot's configuration q (Pinocchio forward kinematics); points within
   ``robot_margin_m`` of the surface are the robot. Never the simulator's segmentation. For the
   others (the human candidates) the pass keeps the nearest capsule and the distance to it.
5. Human clusters: the remaining points as an image mask (cropped to their bounding box), opened
   (OpenCV morphology, removes speckle and the sensor's edge noise), split into 8-connected
   components (OpenCV); components smaller than ``min_cluster_points`` are noise.
6. Contacts: a cluster whose nearest point is within ``contact_threshold_m`` of the robot surface
   touches the robot. The human surface right at the contact is never seen (hidden by the human
   itself or by the link, and removed by the self-filter margin), so the visible points nearest
   the robot are biased towards the camera. The contact is therefore found from the cluster's
   local patch facing the robot: a sphere is fitted to it (the local curvature of a hand or
   finger; compiled, :func:`.kernels.fit_patch_sphere`) and the contact is the robot-surface
   point closest to that sphere, on the link whose capsule it is nearest to. Without a plausible
   fit, the weighted mean of the nearest points' projections on the most supported link is used
   (lower confidence). One contact per touching cluster, so several clusters give several
   contacts; a cluster nearest to the fixed base (link 0) gives none.

Limits: one camera sees one side of the robot: a hand hidden behind a link gives no contact (or
only its visible forearm's). Where link capsules overlap (elbow, wrist) a hand touching one link
is also near the other, and the nearer capsule wins.

Frames and units: world = robot base frame, z up [m]; contact points in world and in the link's
URDF frame; distances are from the human points to the robot surface [m].
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from anycontact.common.perception.background import BackgroundModel
from anycontact.common.perception.geometry import RobotSurface
from anycontact.common.perception.intrinsics import Intrinsics
from anycontact.common.perception.kernels import FIT_NONE, FIT_OK, classify_pixels, fit_patch_sphere
from anycontact.common.robot_params import RobotParams

#: Frames folded into the background model at start-up (each one also located): ~0.17 s at 30 Hz.
DEFAULT_BACKGROUND_FRAMES = 5


@dataclass(frozen=True)
class PerceptionConfig:
    """Tuning of the localisation pipeline (lengths in m; pixel counts at the sub-sampled size)."""

    stride: int = 2
    robot_margin_m: float = 0.025  # points this close to a link surface are the robot itself
    contact_threshold_m: float = 0.06  # a cluster this close to the surface touches it
    near_band_m: float = 0.015  # cluster points within d_min + band locate the contact
    fit_radius_m: float = 0.08  # the local patch: cluster points this close to the nearest one ...
    fit_band_m: float = 0.035  # ... and at most this much farther from the robot than it
    fit_min_points: int = 12
    fit_geometric_iterations: int = 3  # Gauss-Newton steps on sum (|p - c| - r)^2 after the algebraic fit
    link_rule: str = "tangent"  # "tangent": capsule with |gap| nearest 0; "nearest": smallest signed gap
    fit_sphere_radius_m: tuple[float, float] = (0.015, 0.10)  # plausible local radii of a hand patch
    workspace_min: tuple[float, float, float] = (-1.5, -1.5, 0.04)
    workspace_max: tuple[float, float, float] = (1.5, 1.5, 2.2)
    min_cluster_points: int = 20
    open_kernel_px: int = 3
    background_tol0_m: float = 0.03
    background_tol2_per_m: float = 0.012
    report_base_contacts: bool = False


@dataclass
class PerceivedContact:
    """One contact between a human cluster and the robot surface."""

    link: int  # 1..7 (0 = base, only with report_base_contacts)
    point_world: np.ndarray  # (3,) on the link surface, world frame [m]
    point_link: np.ndarray  # (3,) the same point in the link's frame [m]
    normal_world: np.ndarray  # (3,) outward surface normal at the point, world frame
    distance_m: float  # nearest cluster point to the surface [m]
    confidence: float  # 0..1: how many points support it and how close they are
    n_points: int  # points of the cluster
    n_near: int  # cluster points that located the contact


@dataclass
class PerceptionResult:
    """What one frame gave: the contacts and the pipeline's counts and timings."""

    contacts: list[PerceivedContact] = field(default_factory=list)
    n_foreground: int = 0
    n_robot: int = 0
    n_human: int = 0
    n_clusters: int = 0
    elapsed_ns: int = 0
    robot_pixels: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # flat sub-sampled indices


class ContactLocalizer:
    """Localises human-robot contacts in depth images (one camera; not thread-safe)."""

    def __init__(
        self,
        params: RobotParams,
        intrinsics: Intrinsics,
        T_world_cam: np.ndarray,
        cfg: PerceptionConfig | None = None,
        surface: RobotSurface | None = None,
    ) -> None:
        self.cfg = cfg or PerceptionConfig()
        self.surface = surface or RobotSurface(params)
        self._contact_caps = np.array(
            [self.cfg.report_base_contacts or lk != 0 for lk in self.surface.link], dtype=bool
        )
        self._lo = np.asarray(self.cfg.workspace_min, float)
        self._hi = np.asarray(self.cfg.workspace_max, float)
        k = self.cfg.open_kernel_px
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)) if k > 1 else None
        self.intrinsics: Intrinsics | None = None
        self.set_camera(intrinsics, T_world_cam)

    # -- camera ----------------------------------------------------------------------------------
    def set_camera(self, intrinsics: Intrinsics, T_world_cam: np.ndarray) -> None:
        """(Re)build the per-pixel ray table for a camera; resets the background model if the size changes."""
        s = self.cfg.stride
        T = np.array(T_world_cam, dtype=np.float64)
        same_size = self.intrinsics is not None and self.intrinsics == intrinsics
        self.intrinsics = intrinsics
        self.T_world_cam = T
        self._T_key = T.tobytes()
        h = (intrinsics.height + s - 1) // s
        w = (intrinsics.width + s - 1) // s
        self.shape = (h, w)
        u = (np.arange(w) * s - intrinsics.cx) / intrinsics.fx
        v = (np.arange(h) * s - intrinsics.cy) / intrinsics.fy
        rays_cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((1, 1))), axis=-1).reshape(-1, 3)
        #: per sub-sampled pixel: world displacement per metre of z-depth; world point = origin + z * ray
        self._rays_world = np.ascontiguousarray(rays_cam @ T[:3, :3].T)
        self._origin = T[:3, 3].copy()
        if not same_size:
            self.background = BackgroundModel(self.shape, self.cfg.background_tol0_m, self.cfg.background_tol2_per_m)
        n = h * w
        self._human_idx = np.empty(n, np.int64)
        self._human_pts = np.empty((n, 3))
        self._human_dist = np.empty(n)  # signed distance to the nearest capsule [m]
        self._human_cap = np.empty(n, np.int64)  # ... and its index
        self._robot_idx = np.empty(n, np.int64)
        self._sphere = np.empty(4)  # fit_patch_sphere's (centre, radius)

    def ensure_camera(self, intrinsics: Intrinsics, T_world_cam: np.ndarray) -> None:
        """Switch to another camera only when the intrinsics or the pose changed."""
        if intrinsics != self.intrinsics or np.asarray(T_world_cam, np.float64).tobytes() != self._T_key:
            self.set_camera(intrinsics, T_world_cam)

    def subsample(self, depth_mm: np.ndarray) -> np.ndarray:
        s = self.cfg.stride
        return depth_mm[::s, ::s] if s > 1 else depth_mm

    # -- background ------------------------------------------------------------------------------
    def robot_pixel_mask(self, depth_small: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Sub-sampled pixels whose point lies on the robot at q (within the margin)."""
        idx = np.flatnonzero(depth_small)
        pts = self._origin + (depth_small.ravel()[idx].astype(np.float64) * 1e-3)[:, None] * self._rays_world[idx]
        self.surface.update(q)
        near = self.surface.distances(pts).min(axis=1) < self.cfg.robot_margin_m
        mask = np.zeros(self.shape, bool)
        mask.ravel()[idx[near]] = True
        return mask

    def learn_background(self, depth_frames_mm: list[np.ndarray], qs: list[np.ndarray]) -> None:
        """Start the static background over from full-size frames (no human in view) and their q."""
        small = [np.ascontiguousarray(self.subsample(d)) for d in depth_frames_mm]
        masks = [self.robot_pixel_mask(d, q) for d, q in zip(small, qs, strict=True)]
        self.background.learn(small, masks)

    # -- one frame -------------------------------------------------------------------------------
    def process(
        self,
        depth_mm: np.ndarray,
        q: np.ndarray,
        intrinsics: Intrinsics | None = None,
        T_world_cam: np.ndarray | None = None,
        *,
        learn_background: bool = False,
    ) -> PerceptionResult:
        """Contacts seen in one full-size depth frame (uint16 mm) with the robot at q [rad].

        ``learn_background``: also fold this frame into the background model (its robot pixels
        left out); the frame itself is located with the model as it was before.
        """
        t0 = time.perf_counter_ns()
        if intrinsics is not None or T_world_cam is not None:
            self.ensure_camera(intrinsics or self.intrinsics, self.T_world_cam if T_world_cam is None else T_world_cam)
        small = self.subsample(depth_mm)
        if small.shape != self.shape:
            raise ValueError(f"depth image {depth_mm.shape} does not match the camera {self.intrinsics}")
        res = self._locate(small, q)
        if learn_background:
            self.background.add(small, res.robot_pixels)
        res.elapsed_ns = time.perf_counter_ns() - t0
        return res

    def _locate(self, small: np.ndarray, q: np.ndarray) -> PerceptionResult:
        """Steps 1-6 of the module docstring on a sub-sampled image (``elapsed_ns`` left to the caller)."""
        cfg = self.cfg
        res = PerceptionResult()
        s = self.surface
        s.update(q)
        n_fg, n_h, n_r = classify_pixels(
            small, self.background.threshold_mm, self._rays_world, self._origin, self._lo, self._hi,
            s.a, s.ab, s.ab_len2, s.radius, cfg.robot_margin_m, self._human_idx, self._human_pts, self._human_dist,
            self._human_cap, self._robot_idx,
        )
        res.n_foreground, res.n_human, res.n_robot = n_fg, n_h, n_r
        res.robot_pixels = self._robot_idx[:n_r].copy()
        if n_h < cfg.min_cluster_points:
            return res
        # the human candidates only (views; each cluster's selection below copies)
        h_idx, h_pts = self._human_idx[:n_h], self._human_pts[:n_h]
        h_dist, h_cap = self._human_dist[:n_h], self._human_cap[:n_h]
        lab = self._cluster_labels(h_idx)
        stats = np.bincount(lab, minlength=1)
        for L in range(1, len(stats)):
            if stats[L] < cfg.min_cluster_points:
                continue
            res.n_clusters += 1
            sel = lab == L
            contact = self._cluster_contact(h_pts[sel], h_dist[sel], h_cap[sel])
            if contact is not None:
                res.contacts.append(contact)
        return res

    def _cluster_labels(self, h_idx: np.ndarray) -> np.ndarray:
        """Component label (0 = removed by the opening) of each human candidate pixel (flat indices).

        Opening and 8-connected labelling run on the candidates' bounding box with a one-pixel
        margin (clipped to the image), which gives the labelling of the whole image: the margin
        is empty, so the opening's erosion sees the same neighbours, and nothing outside the
        box can be dilated into or connected.
        """
        h, w = self.shape
        rows, cols = np.divmod(h_idx, w)
        r0, r1 = max(int(rows.min()) - 1, 0), min(int(rows.max()) + 2, h)
        c0, c1 = max(int(cols.min()) - 1, 0), min(int(cols.max()) + 2, w)
        mask = np.zeros((r1 - r0, c1 - c0), np.uint8)
        mask[rows - r0, cols - c0] = 1
        if self._kernel is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, self._kernel)
        _, labels = cv2.connectedComponents(mask, connectivity=8)
        return labels[rows - r0, cols - c0]

    def _cluster_contact(self, pts: np.ndarray, d: np.ndarray, nearest_cap: np.ndarray) -> PerceivedContact | None:
        """The contact of one human cluster, if it touches: its points (N, 3) [m, world], their signed
        distance to the robot surface (N,) [m] and the index of the capsule nearest to each (N,).

        The human surface near the robot is hidden (by the human itself for a contact facing the
        camera, by the link for one facing away), so the nearest visible points are biased towards
        the camera. The cluster's local patch around its nearest point is therefore fitted with a
        sphere (the local curvature of a hand, finger or arm) and the contact is the robot-surface
        point closest to that sphere: the point where the human surface meets the robot. When the
        patch fit is implausible, the contact is the weighted mean of the projections of the
        nearest points on the link surface (lower confidence).
        """
        cfg, s = self.cfg, self.surface
        i0 = int(np.argmin(d))
        d0 = float(d[i0])
        if d0 > cfg.contact_threshold_m or not self._contact_caps[nearest_cap[i0]]:
            return None
        near = d < d0 + cfg.near_band_m
        n_near = int(near.sum())
        support = min(1.0, n_near / 10.0)
        span = cfg.contact_threshold_m - cfg.robot_margin_m
        closeness = float(np.clip((cfg.contact_threshold_m - d0) / span, 0.0, 1.0))
        estimate = self._patch_estimate(pts, d, i0)
        quality = 1.0
        if estimate is None:
            estimate = self._projection_estimate(pts[near], nearest_cap[near], d[near] - d0)
            quality = 0.6
        cap, anchor = estimate
        link = int(s.link[cap])
        point, normal = s.closest_surface_point(cap, anchor)
        return PerceivedContact(
            link=link,
            point_world=point,
            point_link=s.to_link(link, point),
            normal_world=normal,
            distance_m=d0,
            confidence=quality * closeness * support,
            n_points=len(pts),
            n_near=n_near,
        )

    def _patch_estimate(self, pts: np.ndarray, d: np.ndarray, i0: int) -> tuple[int, np.ndarray] | None:
        """(capsule, sphere centre) of a sphere fitted to the cluster's patch next to the robot, if plausible.

        The patch is the cluster's points near its nearest point ``pts[i0]`` (within
        ``fit_radius_m``) that are at most ``fit_band_m`` farther from the robot surface than it:
        the human surface facing the robot, without the arm behind a hand. The fit is algebraic
        (``|x|² = 2 c·x + k``, linear least squares), then repeated once without the points whose
        residual exceeds 2.5 times the RMS (noise, edge pixels, a second body part).
        """
        cfg = self.cfg
        status = fit_patch_sphere(
            pts, d, i0, cfg.fit_radius_m, cfg.fit_band_m, cfg.fit_min_points, cfg.fit_geometric_iterations,
            self._sphere,
        )
        if status == FIT_NONE:
            return None
        if status == FIT_OK:
            centre, radius = self._sphere[:3].copy(), float(self._sphere[3])
        else:  # a singular normal-equation system (degenerate patch): the lstsq version decides
            fit = _fit_patch_sphere_lstsq(pts, d, i0, cfg)
            if fit is None:
                return None
            centre, radius = fit
        lo, hi = cfg.fit_sphere_radius_m
        if not lo <= radius <= hi:
            return None
        gap = self.surface.distances(centre[None, :])[0] - radius
        gap[~self._contact_caps] = np.inf
        if gap.min() > cfg.contact_threshold_m:
            return None
        if cfg.link_rule == "tangent":
            # the capsule the human surface rests against (gap nearest zero), not one it would
            # have to penetrate: overlapping capsules at a joint overstate the link there
            cand = np.where(gap <= cfg.contact_threshold_m, np.abs(gap), np.inf)
            cap = int(np.argmin(cand))
        else:
            cap = int(np.argmin(gap))
        return cap, centre

    def _projection_estimate(self, p_near: np.ndarray, caps: np.ndarray, excess: np.ndarray) -> tuple[int, np.ndarray]:
        """(capsule, point): weighted mean of the near points' projections on the most supported link."""
        s, band = self.surface, self.cfg.near_band_m
        w = 1.0 - excess / band + 1e-6  # 1 at the nearest point, ~0 at the band's edge
        links = s.link[caps]
        link = int(np.argmax(np.bincount(links, weights=w, minlength=8)))
        on = links == link
        p_near, caps, w = p_near[on], caps[on], w[on]
        a, ab = s.a[caps], s.ab[caps]
        t = np.clip(np.einsum("nj,nj->n", p_near - a, ab) / s.ab_len2[caps], 0.0, 1.0)
        axis_pts = a + t[:, None] * ab
        v = p_near - axis_pts
        v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
        mean = (w[:, None] * (axis_pts + s.radius[caps][:, None] * v)).sum(axis=0) / w.sum()
        link_caps = np.flatnonzero(s.link == link)
        cap = int(link_caps[np.argmin(np.abs(s.distances(mean[None, :])[0, link_caps]))])
        return cap, mean


def _fit_patch_sphere_lstsq(
    pts: np.ndarray, d: np.ndarray, i0: int, cfg: PerceptionConfig
) -> tuple[np.ndarray, float] | None:
    """(centre, radius) of the patch sphere by ``np.linalg.lstsq``, or None (no plausible fit).

    The array version of :func:`.kernels.fit_patch_sphere` (same steps): used where its normal
    equations are singular, and as the reference the tests compare the kernel with.
    """
    p0 = pts[i0]
    sel = (np.einsum("ij,ij->i", pts - p0, pts - p0) < cfg.fit_radius_m**2) & (d < d[i0] + cfg.fit_band_m)
    patch = pts[sel]
    fit = None
    for _ in range(2):
        if len(patch) < cfg.fit_min_points:
            return None
        m = patch.mean(axis=0)
        x = patch - m
        A = np.empty((len(x), 4))
        A[:, :3] = 2.0 * x
        A[:, 3] = 1.0
        sol, *_ = np.linalg.lstsq(A, np.einsum("ij,ij->i", x, x), rcond=None)
        r2 = sol[3] + sol[:3] @ sol[:3]
        if r2 <= 0:
            return None
        fit = (sol[:3] + m, float(np.sqrt(r2)))
        res = np.abs(np.linalg.norm(patch - fit[0], axis=1) - fit[1])
        keep = res <= max(2.5 * np.sqrt(np.mean(res * res)), 0.002)
        if keep.all():
            break
        patch = patch[keep]
    centre, radius = fit
    if cfg.fit_geometric_iterations:
        centre, radius = _refine_sphere(patch, centre, radius, cfg.fit_geometric_iterations)
    return centre, radius


def _refine_sphere(pts: np.ndarray, c: np.ndarray, r: float, iterations: int) -> tuple[np.ndarray, float]:
    """Gauss-Newton on the geometric residuals |p - c| - r (the algebraic fit is biased by noise)."""
    c = np.array(c, float)
    for _ in range(iterations):
        v = pts - c
        n = np.linalg.norm(v, axis=1)
        n = np.maximum(n, 1e-9)
        res = n - r
        J = np.empty((len(pts), 4))
        J[:, :3] = -v / n[:, None]
        J[:, 3] = -1.0
        step, *_ = np.linalg.lstsq(J, -res, rcond=None)
        c += step[:3]
        r += float(step[3])
        if np.abs(step).max() < 1e-5:
            break
    return c, r
