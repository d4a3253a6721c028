"""Intel RealSense depth source (D400/D405/L515 ...) through ``pyrealsense2``.

Optional extra, imported only when this source is opened: ``pip install pyrealsense2`` (the wheel
bundles librealsense; on Debian it also needs ``apt-get install libusb-1.0-0``).

The device streams z16 depth in units of its depth scale (1 mm on most D4xx, 0.1 mm on the D405)
with intrinsics of its own (fx, fy, ppx, ppy; the depth stream's distortion coefficients are zero).
:func:`realsense_depth_to_mm` and :func:`realsense_intrinsics` turn those into the project's frame;
they need no SDK and are unit-tested on synthetic buffers.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from anycontact.services.cameras.common import (
    DepthFrame,
    DeviceSource,
    Intrinsics,
    buffer_to_image,
    next_frame,
    scaled_depth_to_mm,
)

# Distortion models under which the depth image is a plain pinhole image (coefficients ~ 0).
_PINHOLE_MODELS = ("none", "brown_conrady", "inverse_brown_conrady", "modified_brown_conrady")


def realsense_depth_to_mm(
    buf: bytes | bytearray | memoryview | np.ndarray, width: int, height: int, depth_scale_m: float
) -> np.ndarray:
    """A z16 depth buffer (row-major, little-endian, depth units of ``depth_scale_m``) → uint16 mm."""
    raw = buf if isinstance(buf, np.ndarray) else buffer_to_image(buf, width, height)
    if raw.shape != (height, width):
        raise ValueError(f"RealSense depth has shape {raw.shape}, expected {(height, width)}")
    return scaled_depth_to_mm(raw, depth_scale_m)


def realsense_intrinsics(intr: Any) -> Intrinsics:
    """Intrinsics from a ``pyrealsense2.intrinsics`` (or any object with the same fields).

    Rejects a distorted depth stream (non-zero coefficients): perception assumes a pinhole image.
    """
    model = getattr(getattr(intr, "model", None), "name", str(getattr(intr, "model", "none")))
    coeffs = np.asarray(getattr(intr, "coeffs", [0.0] * 5), float)
    if model not in _PINHOLE_MODELS or np.any(np.abs(coeffs) > 1e-6):
        raise ValueError(f"RealSense depth stream is distorted (model {model}, coeffs {coeffs.tolist()})")
    return Intrinsics(
        int(intr.width), int(intr.height), float(intr.fx), float(intr.fy), float(intr.ppx), float(intr.ppy)
    )


class RealSenseSource(DeviceSource):
    """Depth frames from a RealSense camera (the first one, or the one with ``serial``)."""

    name = "realsense"

    def __init__(
        self, T_world_cam: np.ndarray, *, width: int = 640, height: int = 480, fps: int = 30, serial: str | None = None
    ) -> None:
        super().__init__(T_world_cam, width, height, fps)
        self.serial = serial
        self._rs = None
        self._pipeline = None
        self.depth_scale_m = 1e-3

    def open(self) -> None:
        try:
            import pyrealsense2 as rs
        except ImportError as exc:
            raise RuntimeError("the RealSense source needs 'pip install pyrealsense2' (and libusb-1.0-0)") from exc
        self._rs = rs
        config = rs.config()
        if self.serial:
            config.enable_device(self.serial)
        config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        pipeline = rs.pipeline()
        profile = pipeline.start(config)
        self._pipeline = pipeline
        self.depth_scale_m = float(profile.get_device().first_depth_sensor().get_depth_scale())
        stream = profile.get_stream(rs.stream.depth).as_video_stream_profile()
        self.intrinsics = realsense_intrinsics(stream.get_intrinsics())

    def read(self, timeout_s: float) -> DepthFrame | None:
        if self._pipeline is None:
            raise RuntimeError("RealSenseSource.read before open")
        ok, frames = self._pipeline.try_wait_for_frames(max(1, int(timeout_s * 1000)))
        if not ok:
            return None
        stamp = time.monotonic_ns()
        depth = frames.get_depth_frame()
        if not depth:
            return None
        img = realsense_depth_to_mm(
            np.asanyarray(depth.get_data()), depth.get_width(), depth.get_height(), self.depth_scale_m
        )
        return next_frame(self, img, stamp, meta={"device_timestamp_ms": float(depth.get_timestamp()),
                                                  "device_frame": int(depth.get_frame_number())})

    def close(self) -> None:
        if self._pipeline is not None:
            self._pipeline.stop()
            self._pipeline = None
