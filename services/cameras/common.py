"""What every depth source shares: the frame it produces, pinhole intrinsics and the conversions.

A depth source (kinect-sim, OpenNI2, RealSense, replay) turns whatever its device or file gives it
into one :class:`DepthFrame`: a uint16 image of z-depth in millimetres (0 = no measurement), the
pinhole intrinsics of that image and the camera's pose in the world (robot base) frame. The
perception service only ever sees DepthFrames, so it cannot tell the sources apart.

Frames and units:

* Camera frame = optical frame (OpenCV convention): x right, y down, z forward along the optical
  axis; pixel (u, v) = (column, row) with integer coordinates at pixel centres.
* ``depth_mm[v, u]`` is the z coordinate [mm] of the surface seen by pixel (u, v) in the camera
  frame (the distance to the camera plane, as Kinect, OpenNI and RealSense report it), not the ray
  length.
* ``T_world_cam`` is the 4x4 pose of the camera frame in the world frame (robot base, z up) [m].
* Stamps: ``stamp_ns`` is the capture time on the host's monotonic clock
  (``time.monotonic_ns()``); ``robot_time_s`` is the robot's clock at capture when the source knows
  it (kinect-sim renders a given robot state), else NaN.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from anycontact.common.perception.intrinsics import Intrinsics, intrinsics_from_fov  # noqa: F401 - re-exported

#: The value of an invalid (unmeasured) depth pixel.
INVALID_DEPTH = 0
#: Largest representable depth [mm] (uint16).
MAX_DEPTH_MM = 65535


@dataclass
class DepthFrame:
    """One depth image with everything needed to turn it into world points (see module docstring)."""

    depth_mm: np.ndarray  # (H, W) uint16, 0 = invalid
    intrinsics: Intrinsics
    T_world_cam: np.ndarray  # (4, 4) [m]
    stamp_ns: int  # host monotonic clock at capture [ns]
    seq: int = 0  # frame counter of the source
    robot_time_s: float = float("nan")  # robot clock at capture, when known [s]
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = self.depth_mm
        if d.dtype != np.uint16 or d.ndim != 2:
            raise ValueError(f"depth_mm must be a 2-D uint16 array, got {d.dtype} {d.shape}")
        if d.shape != (self.intrinsics.height, self.intrinsics.width):
            raise ValueError(f"depth image {d.shape} does not match intrinsics {self.intrinsics}")
        if np.shape(self.T_world_cam) != (4, 4):
            raise ValueError("T_world_cam must be 4x4")


class DepthSource(Protocol):
    """A producer of :class:`DepthFrame` s (a device, a simulator or a file)."""

    name: str

    def open(self) -> None: ...

    def read(self, timeout_s: float) -> DepthFrame | None:
        """The next frame, or None when none arrived within ``timeout_s`` (or the stream ended)."""
        ...

    def close(self) -> None: ...


class DeviceSource:
    """The state a camera-device source (OpenNI2, RealSense) starts with: the camera's pose
    ``T_world_cam`` (4x4, world frame, [m]), the requested stream mode (``width`` x ``height`` [px] at
    ``fps`` [Hz]), no intrinsics until :meth:`open` asks the device, and the frame counter at 0."""

    name: str

    def __init__(self, T_world_cam: np.ndarray, width: int, height: int, fps: int) -> None:
        self.T_world_cam = np.asarray(T_world_cam, float)
        self.width, self.height, self.fps = width, height, fps
        self.intrinsics: Intrinsics | None = None
        self.seq = 0


def next_frame(src: Any, depth_mm: np.ndarray, stamp_ns: int, *, source: str | None = None,
               robot_time_s: float = float("nan"), meta: dict | None = None) -> DepthFrame:
    """The next :class:`DepthFrame` of the depth source ``src``: its frame counter ``src.seq``
    counted up, its ``intrinsics`` and camera pose ``T_world_cam`` [m] attached; ``stamp_ns`` host
    monotonic capture time [ns]; ``source`` defaults to ``src.name``."""
    src.seq += 1
    return DepthFrame(
        depth_mm=depth_mm,
        intrinsics=src.intrinsics,
        T_world_cam=src.T_world_cam,
        stamp_ns=stamp_ns,
        seq=src.seq,
        robot_time_s=robot_time_s,
        source=src.name if source is None else source,
        meta={} if meta is None else meta,
    )


# -- conversions shared by the sources -----------------------------------------------------------


def metres_to_mm(depth_m: np.ndarray, min_m: float, max_m: float, out: np.ndarray | None = None) -> np.ndarray:
    """Float depth [m] → uint16 [mm], rounding to the nearest mm; outside [min_m, max_m] or NaN → 0."""
    d = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(d) & (d >= min_m) & (d <= max_m)
    mm = np.where(valid, np.rint(np.where(valid, d, 0.0) * 1000.0), 0.0)
    out = np.empty(d.shape, np.uint16) if out is None else out
    out[...] = np.clip(mm, 0, MAX_DEPTH_MM)
    return out


def scaled_depth_to_mm(raw: np.ndarray, unit_m: float) -> np.ndarray:
    """Integer depth in device units of ``unit_m`` metres (0 = invalid) → uint16 [mm].

    OpenNI's PIXEL_FORMAT_DEPTH_1_MM has unit 1e-3, DEPTH_100_UM 1e-4; RealSense z16 has the
    device's depth scale (often 1e-3, 1e-4 on the D405). Values that overflow 16 bits are invalid.
    """
    raw = np.asarray(raw)
    if raw.dtype.kind not in "ui":
        raise ValueError(f"raw depth must be integer, got {raw.dtype}")
    if unit_m <= 0 or not np.isfinite(unit_m):
        raise ValueError(f"depth unit must be positive, got {unit_m}")
    if abs(unit_m - 1e-3) < 1e-12:
        mm = raw.astype(np.int64)
    else:
        mm = np.rint(raw.astype(np.float64) * (unit_m * 1000.0)).astype(np.int64)
    mm[(mm < 0) | (mm > MAX_DEPTH_MM)] = INVALID_DEPTH
    return mm.astype(np.uint16)


def buffer_to_image(buf: bytes | bytearray | memoryview, width: int, height: int, dtype: str = "<u2") -> np.ndarray:
    """A raw row-major depth buffer → (H, W) array; a clear error when the size does not match."""
    item = np.dtype(dtype).itemsize
    if len(memoryview(buf).cast("B")) != width * height * item:
        raise ValueError(f"depth buffer has {len(memoryview(buf).cast('B'))} bytes, expected {width}x{height}x{item}")
    return np.frombuffer(buf, dtype=dtype).reshape(height, width)


def look_at_pose(
    position: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """4x4 world pose of an optical camera frame at ``position`` whose +z looks at ``target``.

    x points right in the image and y down; the image's "up" is as close to ``up`` as possible.
    """
    p, t = np.asarray(position, float), np.asarray(target, float)
    z = t - p
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        x = np.array([0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, p
    return T


def deproject(depth_mm: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """(H, W, 3) camera-frame points [m] of a depth image (invalid pixels give z = 0)."""
    h, w = depth_mm.shape
    u = (np.arange(w) - intr.cx) / intr.fx
    v = (np.arange(h) - intr.cy) / intr.fy
    z = depth_mm.astype(np.float64) * 1e-3
    return np.stack([z * u[None, :], z * v[:, None], z], axis=-1)


def project(points_cam: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """(N, 2) pixel coordinates (u, v) of camera-frame points (N, 3) [m] in front of the camera."""
    p = np.asarray(points_cam, float)
    return np.stack([intr.fx * p[:, 0] / p[:, 2] + intr.cx, intr.fy * p[:, 1] / p[:, 2] + intr.cy], axis=-1)


class LatencyWindow:
    """The last ``size`` samples of a few named durations [ns], reported as ``<name>_us_p50/p99`` counters.

    For the status counters of the depth services (a ServiceStatus carries integers): cheap to
    add to (one row write, no allocation), percentiles computed only when a status is published.
    """

    def __init__(self, names: tuple[str, ...], size: int = 256) -> None:
        self.names = names
        self._v = np.zeros((size, len(names)), np.int64)
        self._n = 0

    def add(self, *durations_ns: int) -> None:
        self._v[self._n % len(self._v)] = durations_ns
        self._n += 1

    def counters(self) -> dict[str, int]:
        n = min(self._n, len(self._v))
        if n == 0:
            return {}
        p50, p99 = np.percentile(self._v[:n], [50, 99], axis=0) / 1e3
        out = {}
        for k, name in enumerate(self.names):
            out[f"{name}_us_p50"], out[f"{name}_us_p99"] = int(p50[k]), int(p99[k])
        return out


def lower_priority(nice: int) -> str:
    """Raise the nice value of every thread of this process by ``nice`` (0 = leave it); a log line.

    Linux nice values are per thread: the Zenoh threads that run the subscriber callbacks exist
    already when a service's setup runs, so each one in /proc/self/task is set; threads created
    later inherit the value of their creator. Used by the camera and perception services so that,
    should the control processes not get SCHED_FIFO (unprivileged host), the depth pipeline still
    yields the CPU to them; with SCHED_FIFO control it only orders the depth pipeline among the
    other best-effort processes.
    """
    if not nice:
        return "nice: unchanged"
    done, failed = 0, ""
    for tid in sorted(int(t) for t in os.listdir("/proc/self/task")):
        try:
            os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + int(nice))
            done += 1
        except OSError as exc:  # the thread ended meanwhile, or not permitted
            failed = str(exc)
    return f"nice: +{nice} for {done} threads" + (f" ({failed})" if failed else "")
