"""kinect-sim: a simulated Microsoft Kinect v1 looking at the emulator's scene.

:class:`KinectSim` renders the robot (link capsules of the parameter file) and the virtual human
(the ``hand`` and ``forearm`` mocap bodies of :func:`anycontact.hal.sim.mjcf.build_mjcf`) for a given robot
configuration q and human poses, and returns a :class:`~anycontact.services.cameras.common.DepthFrame`
with Kinect-like errors. It has no I/O: the camera service feeds it the emulator's ground truth.

Camera pose (the seed paper: "1.7 m behind the robot and at a height of 1.1 m w.r.t. the robot base
frame"): the camera sits at x = -1.7 m, y = 0, z = 1.1 m of the base frame, looking at the arm
(default look-at point (-0.3, 0, 0.55), the middle of the emulator's home-pose arm, which reaches
towards -x). "Behind" = -x was chosen over +x by measurement: over the emulator's
``static_pushes_links_4_7`` scenario (pushes on links 4-7 from six world directions), frames whose
contact is visible and unambiguous gave a median contact error of 2.9 mm with 99.8 % right links
from -x, against 12.6 mm / 87.5 % from +x, where the camera is 2 m from the arm (Kinect depth noise
grows with z²) and the elbow hides most of the forearm side. Both are settings.

Depth model (Kinect v1 is a structured-light triangulation sensor; numbers from the literature
on Kinect v1 depth accuracy, e.g. Khoshelham & Elberink 2012):

* 640x480 at 30 Hz, vertical field of view 43 deg, square pixels (horizontal 55.4 deg, close to
  the Kinect's 57 deg).
* The sensor measures disparity d = f b / z (baseline b = 7.5 cm) with Gaussian noise of
  ``disparity_noise_px`` (0.07 px) and 1/8-pixel sub-pixel quantisation, so the depth error grows
  with z²: σ_z ≈ 1.5 mm at 1 m, 6-7 mm at 2 m, and depth comes in steps of ~1.1 cm at 2 m.
* Output quantised to whole millimetres; 0 = invalid outside the range [0.8, 4.0] m, at random
  dropouts and in the projector's shadow (the far side of depth discontinuities, where the
  projector's pattern cannot reach).
* Every random draw comes from one seeded generator: the same seed gives the same frames.

Rendering (``backend``): ``analytic`` (the default; ``auto`` is the same) intersects every pixel's
ray with the scene's capsules, spheres and floor plane in closed form
(:class:`~anycontact.services.cameras.analytic_depth.AnalyticDepth`, compiled with numba): the
exact z-depth at the pixel centres, 640x480, no OpenGL. ``gl`` is MuJoCo's offscreen OpenGL
renderer with depth rendering (``MUJOCO_GL=egl``, headless Mesa EGL: llvmpipe on a machine
without a GPU), kept as the reference the analytic image is checked against: both draw the same
MJCF geoms, GL as tessellated meshes, so on the pixels both see they agree to the tessellation
(< 0.5 mm), well inside the Kinect's 1 mm output step. Measured on the project's 2-core machine
(``anycontact bench perception``), the analytic cast plus the noise model costs ~2 ms of CPU per
frame, GL ~12 ms for the render alone (llvmpipe in the calling thread), so analytic is the
default. The segmentation renderer is never used: perception must work from depth only.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from anycontact.common.robot_params import RobotParams, load_robot_params
from anycontact.services.cameras.common import DepthFrame, Intrinsics, intrinsics_from_fov, next_frame

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported anywhere in this process
import mujoco

from anycontact.hal.sim.mjcf import CameraSpec, build_mjcf
from anycontact.services.cameras.analytic_depth import AnalyticDepth
from anycontact.services.cameras.depth_kernels import kinect_noise

CAMERA_NAME = "kinect"
#: Scene passes that do not change the depth image (turned off for speed; see _open_backend).
DEPTH_ONLY_OFF_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
    mujoco.mjtRndFlag.mjRND_FOG,
    mujoco.mjtRndFlag.mjRND_HAZE,
)
#: Where build_mjcf parks the human when it is absent (below the floor, out of view).
HIDDEN_POS = np.array([2.0, 2.0, -2.0])


@dataclass(frozen=True)
class KinectSimConfig:
    """Camera placement, image format and the error model (lengths in m)."""

    position: tuple[float, float, float] = (-1.7, 0.0, 1.1)
    lookat: tuple[float, float, float] = (-0.3, 0.0, 0.55)
    width: int = 640
    height: int = 480
    fovy_deg: float = 43.0
    rate_hz: float = 30.0
    min_range_m: float = 0.8
    max_range_m: float = 4.0
    baseline_m: float = 0.075
    disparity_noise_px: float = 0.07
    disparity_subpixel: int = 8  # disparity quantised to 1/8 px
    dropout_prob: float = 0.003  # independent invalid pixels
    shadow_jump_m: float = 0.05  # a depth step larger than this casts a projector shadow ...
    shadow_prob: float = 0.5  # ... that invalidates each far-side edge pixel with this probability
    noise: bool = True
    seed: int = 0
    backend: str = "analytic"  # "analytic" (closed-form ray cast; "auto" = the same) or "gl" (MuJoCo's renderer)
    #: depth-only GL rendering (no MSAA, no shadow/reflection passes; same depth, ~4x cheaper)
    fast_depth: bool = True
    #: Mesa llvmpipe rasteriser threads (LP_NUM_THREADS; None = Mesa's default, one per CPU). 0 renders
    #: in the calling thread: ~20 % less CPU per frame and no worker threads spread over every core
    #: next to the 5 ms control processes. Applies to the first GL context of the process only; an
    #: LP_NUM_THREADS already in the environment wins.
    gl_threads: int | None = 0


def pose7(pos: np.ndarray, quat_wxyz: np.ndarray | None = None) -> np.ndarray:
    """A pose as the 7-vector (x, y, z, qw, qx, qy, qz) used for the human bodies [m]."""
    q = np.array([1.0, 0.0, 0.0, 0.0]) if quat_wxyz is None else np.asarray(quat_wxyz, float)
    return np.concatenate([np.asarray(pos, float), q / np.linalg.norm(q)])


class KinectNoise:
    """The Kinect v1 error model applied to an ideal z-depth image (see module docstring).

    For speed the Gaussian and uniform draws come from banks of ``BANK_FRAMES`` frames' worth of
    seeded samples, read from a random offset for every frame (a fresh, seeded pattern per frame at
    the cost of one integer draw); the model itself is one compiled pass over the image.
    """

    BANK_FRAMES = 4

    def __init__(self, cfg: KinectSimConfig, fx: float, shape: tuple[int, int] | None = None) -> None:
        """``shape`` (H, W): draw the banks now rather than on the first image (the same draws either way)."""
        self.cfg = cfg
        self.fb = fx * cfg.baseline_m  # [px m]: disparity = fb / z
        self.rng = np.random.default_rng(cfg.seed)
        self._shape: tuple[int, int] | None = None
        if shape is not None:
            self._allocate(shape)

    def _allocate(self, shape: tuple[int, int]) -> None:
        n = shape[0] * shape[1]
        k = self.BANK_FRAMES
        self._normal = self.rng.standard_normal(n * (k + 1), dtype=np.float32)
        self._normal *= np.float32(self.cfg.disparity_noise_px * self.cfg.disparity_subpixel)
        self._uniform = self.rng.random(n * (k + 1), dtype=np.float32)
        self._buf = np.empty(shape, np.float32)
        self._shape = shape

    def _draw(self, bank: np.ndarray) -> np.ndarray:
        n = self._buf.size
        off = int(self.rng.integers(0, bank.size - n))
        return bank[off : off + n]

    def warm_up(self) -> None:
        """Load (or compile) the noise kernel now rather than in the first frame (no random draw)."""
        z = np.ones((1, 2), np.float32)
        f32 = np.float32
        kinect_noise(z, np.zeros((1, 2), np.uint16), z[0], z[0], True, *(f32(1.0),) * 8)

    def apply(self, depth_m: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Ideal depth [m] (float32, HxW; inf = nothing) → uint16 mm with noise and invalid pixels.

        One compiled pass (:func:`~anycontact.services.cameras.depth_kernels.kinect_noise`);
        ``out`` (HxW uint16) is written in place when given, else a new image is returned.
        """
        c = self.cfg
        z = np.ascontiguousarray(depth_m, dtype=np.float32)
        if z.shape != self._shape:
            self._allocate(z.shape)
        if c.noise:  # two draws per frame, normal then uniform: the same seed gives the same frames
            normal, uniform = self._draw(self._normal), self._draw(self._uniform)
        else:
            normal = uniform = self._normal[:0]
        out = np.empty(z.shape, np.uint16) if out is None else out
        f32 = np.float32
        kinect_noise(
            z, out, normal, uniform, bool(c.noise), f32(c.disparity_subpixel * self.fb),
            f32(c.min_range_m * 1000.0), f32(c.max_range_m * 1000.0), f32(c.min_range_m), f32(c.max_range_m),
            f32(c.shadow_jump_m), f32(c.shadow_prob), f32(1.0 - c.dropout_prob),
        )
        return out


class KinectSim:
    """Renders depth frames of the robot and the virtual human (no I/O; not thread-safe).

    ``render(q, hand, forearm)`` takes the link positions q [rad] (FRI order) and the human body
    poses as 7-vectors (x, y, z, qw, qx, qy, qz) in the world frame, or None when the human is absent.
    """

    def __init__(self, cfg: KinectSimConfig | None = None, params: RobotParams | None = None) -> None:
        self.cfg = cfg = cfg or KinectSimConfig()
        self.params = params or load_robot_params("lwr4")
        spec = CameraSpec(CAMERA_NAME, cfg.position, cfg.lookat, cfg.fovy_deg)
        xml = build_mjcf(self.params, elastic=False, scene=True, human=True, cameras=(spec,))
        xml = xml.replace('offwidth="640" offheight="480"', f'offwidth="{cfg.width}" offheight="{cfg.height}"')
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA_NAME)
        self._hand_mocap = self.model.body_mocapid[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "hand")]
        self._forearm_mocap = self.model.body_mocapid[
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "forearm")
        ]
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        R_mj = self.data.cam_xmat[self.cam_id].reshape(3, 3)  # MuJoCo camera: x right, y up, looks -z
        self.T_world_cam = np.eye(4)
        self.T_world_cam[:3, :3] = R_mj @ np.diag([1.0, -1.0, -1.0])  # → optical frame
        self.T_world_cam[:3, 3] = self.data.cam_xpos[self.cam_id]
        self.T_world_cam.setflags(write=False)
        self.full_intrinsics = intrinsics_from_fov(cfg.width, cfg.height, cfg.fovy_deg)
        self.intrinsics = self.full_intrinsics
        self._renderer = None
        self._analytic: AnalyticDepth | None = None
        self.backend = self._open_backend(cfg.backend)
        self.noise = KinectNoise(cfg, self.intrinsics.fx, shape=(cfg.height, cfg.width))
        self.noise.warm_up()
        self._ideal = np.empty((cfg.height, cfg.width), np.float32)
        self.seq = 0
        #: the last :meth:`render`'s parts [ns]: scene update + ideal depth, noise model
        self.last_cast_ns = self.last_noise_ns = 0

    # -- backends --------------------------------------------------------------------------------
    def _open_backend(self, which: str) -> str:
        if which not in ("auto", "analytic", "gl"):
            raise ValueError(f"unknown kinect-sim backend {which!r} (analytic, gl; auto = analytic)")
        if which != "gl":
            self._analytic = AnalyticDepth(self.model, self.data, self.intrinsics, self.T_world_cam)
            return "analytic"
        if self.cfg.gl_threads is not None:
            os.environ.setdefault("LP_NUM_THREADS", str(int(self.cfg.gl_threads)))
        try:
            # Depth only: no multisampling (the depth blit keeps one sample anyway) and no shadow,
            # reflection, skybox, fog or haze passes. The depth image is bit-identical to the
            # default settings' and costs a fraction (on Mesa llvmpipe, 640x480: ~40 → ~9 ms p50
            # on a loaded 2-core machine; the 4096² shadow map and 4x MSAA were most of it).
            if self.cfg.fast_depth:
                self.model.vis.quality.offsamples = 0
            self._renderer = mujoco.Renderer(self.model, self.cfg.height, self.cfg.width)
            self._renderer.enable_depth_rendering()
            if self.cfg.fast_depth:
                for flag in DEPTH_ONLY_OFF_FLAGS:
                    self._renderer.scene.flags[flag] = 0
        except Exception as exc:  # no OpenGL / EGL on this machine
            raise RuntimeError(f"kinect-sim: OpenGL depth rendering unavailable: {exc}") from exc
        return "gl"

    # -- the scene -------------------------------------------------------------------------------
    def set_state(self, q: np.ndarray, hand: np.ndarray | None, forearm: np.ndarray | None) -> None:
        """Place the robot at q [rad] and the human bodies at their 7-vector poses (None = absent)."""
        d = self.data
        d.qpos[:7] = q
        for mocap, pose in ((self._hand_mocap, hand), (self._forearm_mocap, forearm)):
            if pose is None:
                d.mocap_pos[mocap] = HIDDEN_POS
                d.mocap_quat[mocap] = (1.0, 0.0, 0.0, 0.0)
            else:
                p = np.asarray(pose, float)
                d.mocap_pos[mocap] = p[:3]
                d.mocap_quat[mocap] = p[3:7] / np.linalg.norm(p[3:7])
        mujoco.mj_kinematics(self.model, d)

    def render_ideal(self) -> np.ndarray:
        """Noise-free z-depth [m] (float32, HxW, a new array) of the current scene; nothing seen → inf."""
        return self._render_ideal().copy() if self._analytic is not None else self._render_ideal()

    def _render_ideal(self) -> np.ndarray:
        """:meth:`render_ideal` into the analytic backend's own buffer (overwritten by the next frame)."""
        if self._analytic is not None:
            return self._analytic.render(self.data, self._ideal)
        self._renderer.update_scene(self.data, camera=self.cam_id)
        depth = self._renderer.render()
        far = self.model.stat.extent * self.model.vis.map.zfar
        return np.where(depth >= 0.999 * far, np.float32(np.inf), depth).astype(np.float32, copy=False)

    def render(
        self,
        q: np.ndarray,
        hand: np.ndarray | None = None,
        forearm: np.ndarray | None = None,
        *,
        robot_time_s: float = float("nan"),
        stamp_ns: int | None = None,
    ) -> DepthFrame:
        """One Kinect frame of the scene at (q, hand, forearm); see :meth:`set_state`."""
        t0 = time.monotonic_ns()
        self.set_state(q, hand, forearm)
        ideal = self._render_ideal()
        t1 = time.monotonic_ns()
        depth_mm = self.noise.apply(ideal)
        self.last_cast_ns, self.last_noise_ns = t1 - t0, time.monotonic_ns() - t1
        return next_frame(self, depth_mm, time.monotonic_ns() if stamp_ns is None else stamp_ns,
                          source=f"kinect-sim/{self.backend}", robot_time_s=robot_time_s)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self) -> KinectSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def intrinsics_of(cfg: KinectSimConfig) -> Intrinsics:
    """The intrinsics of kinect-sim's images for ``cfg`` (every backend renders at full resolution)."""
    return intrinsics_from_fov(cfg.width, cfg.height, cfg.fovy_deg)
