"""OpenNI2 depth source: the Kinect v1 of the paper (or any PrimeSense/Asus/Orbbec OpenNI2 device).

Optional extra, imported only when this source is opened. The PyPI OpenCV wheels are built without
OpenNI, so this uses the ``openni`` Python bindings (PyPI ``openni``) on top of Debian's OpenNI2
runtime::

    apt-get install libopenni2-0 libopenni2-dev   # libOpenNI2.so + the PS1080 (Kinect/Xtion) driver
    pip install openni

``libopenni2-dev`` provides the unversioned ``libOpenNI2.so`` the bindings load; the bindings are
initialised with the directory that holds it (``/usr/lib/x86_64-linux-gnu`` on Debian amd64; checked
here: initialisation works and reports "no devices found" without a camera). Debian's package
carries the PS1080 driver (PrimeSense / Asus Xtion); a Kinect v1 needs libfreenect's OpenNI2 driver
(``libFreenectDriver.so``) in OpenNI2's ``Drivers`` directory, which was not verified here.

The conversion from the driver's buffer to the project's frame (:func:`openni_buffer_to_mm`,
:func:`openni_intrinsics`) has no dependency on the bindings and is unit-tested on synthetic
buffers; the device wrapper only moves bytes.
"""

from __future__ import annotations

import time

import numpy as np

from anycontact.services.cameras.common import DepthFrame, DeviceSource, Intrinsics, next_frame, scaled_depth_to_mm

# OniPixelFormat values (OpenNI2 OniCTypes.h); kept here so the conversion needs no bindings.
PIXEL_FORMAT_DEPTH_1_MM = 100
PIXEL_FORMAT_DEPTH_100_UM = 101
PIXEL_FORMAT_SHIFT_9_2 = 102
PIXEL_FORMAT_SHIFT_9_3 = 103
_UNIT_M = {PIXEL_FORMAT_DEPTH_1_MM: 1e-3, PIXEL_FORMAT_DEPTH_100_UM: 1e-4}

DEFAULT_LIB_DIR = "/usr/lib/x86_64-linux-gnu"


def openni_buffer_to_mm(
    buf: bytes | bytearray | memoryview, width: int, height: int, stride_bytes: int, pixel_format: int
) -> np.ndarray:
    """An OpenNI2 depth frame buffer → (H, W) uint16 depth [mm], 0 = invalid.

    ``stride_bytes`` is the length of one row in the buffer (>= 2 * width; rows may be padded).
    Only the metric formats are accepted; the raw disparity "shift" formats are rejected.
    """
    if pixel_format not in _UNIT_M:
        raise ValueError(f"OpenNI pixel format {pixel_format} is not a metric depth format (100 or 101)")
    if stride_bytes < 2 * width or stride_bytes % 2:
        raise ValueError(f"row stride {stride_bytes} too small or odd for width {width}")
    raw = memoryview(buf).cast("B")
    if len(raw) < stride_bytes * (height - 1) + 2 * width:
        raise ValueError(f"OpenNI buffer has {len(raw)} bytes, too few for {width}x{height} stride {stride_bytes}")
    rows = np.frombuffer(raw, dtype="<u2", count=(len(raw) // 2))
    img = np.lib.stride_tricks.as_strided(rows, shape=(height, width), strides=(stride_bytes, 2))
    return scaled_depth_to_mm(np.ascontiguousarray(img), _UNIT_M[pixel_format])


def openni_intrinsics(width: int, height: int, hfov_rad: float, vfov_rad: float, mirrored: bool = False) -> Intrinsics:
    """Pinhole intrinsics from the fields of view an OpenNI2 depth stream reports (centred axis)."""
    if mirrored:
        raise ValueError("mirrored OpenNI depth is not a pinhole image; disable mirroring")
    fx = 0.5 * width / np.tan(0.5 * hfov_rad)
    fy = 0.5 * height / np.tan(0.5 * vfov_rad)
    return Intrinsics(width, height, float(fx), float(fy), (width - 1) / 2.0, (height - 1) / 2.0)


class OpenNISource(DeviceSource):
    """Depth frames from the first (or the given) OpenNI2 device, or from an ``.oni`` recording."""

    name = "openni"

    def __init__(
        self,
        T_world_cam: np.ndarray,
        *,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        lib_dir: str = DEFAULT_LIB_DIR,
        uri: str | None = None,
    ) -> None:
        super().__init__(T_world_cam, width, height, fps)
        self.lib_dir, self.uri = lib_dir, uri
        self._openni2 = None
        self._device = None
        self._stream = None

    def open(self) -> None:
        try:
            from openni import _openni2 as c_api
            from openni import openni2
        except ImportError as exc:
            raise RuntimeError("the OpenNI2 source needs 'pip install openni' and Debian's libopenni2") from exc
        openni2.initialize(self.lib_dir)
        self._openni2 = openni2
        self._device = openni2.Device.open_file(self.uri.encode()) if self.uri else openni2.Device.open_any()
        stream = self._device.create_depth_stream()
        stream.set_video_mode(
            c_api.OniVideoMode(
                pixelFormat=c_api.OniPixelFormat.ONI_PIXEL_FORMAT_DEPTH_1_MM,
                resolutionX=self.width,
                resolutionY=self.height,
                fps=self.fps,
            )
        )
        stream.set_mirroring_enabled(False)
        stream.start()
        self._stream = stream
        self.intrinsics = openni_intrinsics(
            self.width,
            self.height,
            stream.get_horizontal_fov(),
            stream.get_vertical_fov(),
            stream.get_mirroring_enabled(),
        )

    def read(self, timeout_s: float) -> DepthFrame | None:
        if self._stream is None:
            raise RuntimeError("OpenNISource.read before open")
        if self._openni2.wait_for_any_stream([self._stream], timeout_s) is None:
            return None
        frame = self._stream.read_frame()
        stamp = time.monotonic_ns()
        f = frame  # the bindings expose the OniFrame fields (width, height, stride, videoMode, ...)
        buf = memoryview(frame.get_buffer_as_uint8()).cast("B")
        depth = openni_buffer_to_mm(buf, f.width, f.height, f.stride, int(f.videoMode.pixelFormat))
        frame.close()
        return next_frame(self, depth, stamp,
                          meta={"device_timestamp_us": int(f.timestamp), "device_frame": int(f.frameIndex)})

    def close(self) -> None:
        if self._stream is not None:
            self._stream.stop()
            self._stream = None
        if self._openni2 is not None:
            self._openni2.unload()
            self._openni2 = None
