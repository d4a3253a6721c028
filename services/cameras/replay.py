"""Replay recorded depth as a depth source (``driver = "replay"``): the project's own MCAP
recordings, or the small ``.depthrec`` format of :class:`DepthRecorder`.

MCAP (what the recorder writes, ``<run_dir>/recordings/*.mcap``; recognised by its magic bytes):
the frames of one depth channel (``anycontact/<robot>/<camera>/depth``: protobuf
``foxglove.RawImage`` with the anycontact fields, or the base64-JSON channel of older
recordings), each with its own intrinsics and camera pose as recorded. ``topic`` picks the channel
(the full key or its ``<camera>/depth`` end) when a file holds more than one camera; by default the
first depth channel in the file. A recording cut by a crash plays up to its last whole chunk.
Frames carry no robot clock (``robot_time_s`` is NaN). Profile::

    [services.camera.config]
    driver = "replay"
    path = ".run/sim/recordings/lwr4-sim-20261217T101628Z.mcap"
    realtime = true      # the recorded frame timing (false: as fast as perception reads)
    loop = false         # start over at the end

``.depthrec`` (little-endian), written incrementally so a crash loses one frame at most:

* magic ``b"ACDEPTH1"``, uint32 n, then n bytes of UTF-8 JSON: ``width, height, fx, fy, cx, cy``
  [px], ``T_world_cam`` (16 numbers, row-major, m), ``source`` (what recorded it);
* per frame: the record header ``<qqdBI`` = stamp_ns (host monotonic at capture), seq,
  robot_time_s (NaN when unknown), codec (0 raw, 1 zlib), payload bytes; then the payload: the
  uint16 depth image in mm, row-major, raw or zlib-compressed.

:class:`ReplaySource` plays a file back with the recorded inter-frame timing (``realtime=True``)
or as fast as it is read; each frame gets a fresh ``stamp_ns`` (the replay is the capture for the
rest of the system) and keeps the recorded stamp in ``meta["recorded_stamp_ns"]``. A truncated last
frame ends the stream (counted in ``truncated``); a file that is not a recording is a clear error.
"""

from __future__ import annotations

import json
import struct
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

from anycontact.services.cameras.common import DepthFrame, Intrinsics, next_frame

MAGIC = b"ACDEPTH1"
MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<qqdBI")
CODEC_RAW, CODEC_ZLIB = 0, 1


class DepthRecorder:
    """Appends DepthFrames of one camera to a ``.depthrec`` file."""

    def __init__(
        self,
        path: str | Path,
        intrinsics: Intrinsics,
        T_world_cam: np.ndarray,
        *,
        source: str = "",
        compress: bool = True,
    ) -> None:
        self.path = Path(path)
        self.intrinsics = intrinsics
        self.compress = compress
        header = {
            "width": intrinsics.width,
            "height": intrinsics.height,
            "fx": intrinsics.fx,
            "fy": intrinsics.fy,
            "cx": intrinsics.cx,
            "cy": intrinsics.cy,
            "T_world_cam": [float(x) for x in np.asarray(T_world_cam, float).ravel()],
            "source": source,
        }
        text = json.dumps(header).encode()
        self._f: BinaryIO = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._f.write(MAGIC + struct.pack("<I", len(text)) + text)
        self.frames = 0

    def write(self, frame: DepthFrame) -> None:
        if frame.intrinsics != self.intrinsics:
            raise ValueError("a recording holds frames of one camera (intrinsics changed)")
        data = np.ascontiguousarray(frame.depth_mm, dtype="<u2").tobytes()
        codec = CODEC_RAW
        if self.compress:
            data, codec = zlib.compress(data, 1), CODEC_ZLIB
        self._f.write(_RECORD.pack(frame.stamp_ns, frame.seq, frame.robot_time_s, codec, len(data)))
        self._f.write(data)
        self.frames += 1

    def close(self) -> None:
        if not self._f.closed:
            self._f.close()

    def __enter__(self) -> DepthRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_header(f: BinaryIO) -> tuple[Intrinsics, np.ndarray, dict]:
    """Parse a recording's header: (intrinsics, T_world_cam, the header dict)."""
    magic = f.read(len(MAGIC))
    if magic != MAGIC:
        raise ValueError(f"not a depth recording (magic {magic!r})")
    (n,) = struct.unpack("<I", f.read(4))
    try:
        h = json.loads(f.read(n).decode())
        intr = Intrinsics(
            int(h["width"]), int(h["height"]), float(h["fx"]), float(h["fy"]), float(h["cx"]), float(h["cy"])
        )
        T = np.asarray(h["T_world_cam"], float).reshape(4, 4)
    except (ValueError, KeyError, TypeError) as exc:
        raise ValueError(f"depth recording header is malformed: {exc}") from exc
    return intr, T, h


class ReplaySource:
    """A recorded depth stream as a depth source (see module docstring)."""

    name = "replay"

    def __init__(self, path: str | Path, *, realtime: bool = True, loop: bool = False, topic: str = "") -> None:
        self.path = Path(path)
        self.realtime, self.loop = realtime, loop
        self.topic = topic
        self._f: BinaryIO | None = None
        self._data_start = 0
        self.intrinsics: Intrinsics | None = None
        self.T_world_cam = np.eye(4)
        self.truncated = 0
        self.seq = 0
        self._t0_rec: int | None = None
        self._t0_play = 0
        self._pending: tuple[int, int, float, np.ndarray] | None = None
        self._mcap: Iterator[tuple[int, int, float, np.ndarray, Intrinsics, np.ndarray]] | None = None
        self.format = ""

    def open(self) -> None:
        if not self.path.is_file():
            raise FileNotFoundError(f"depth replay: no such file {self.path}")
        with open(self.path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
        if head == MCAP_MAGIC:
            self.format = "mcap"
            self._mcap = self._mcap_frames()
            first = next(self._mcap, None)
            if first is None:
                raise ValueError(f"{self.path}: no depth frames" + (f" on {self.topic!r}" if self.topic else "")
                                 + " in this MCAP recording")
            self._pending = self._adopt(first)
            return
        self.format = "depthrec"
        self._f = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        try:
            self.intrinsics, self.T_world_cam, _ = read_header(self._f)
        except Exception:
            self.close()
            raise
        self._data_start = self._f.tell()
        self._n_pixels = self.intrinsics.width * self.intrinsics.height

    # -- MCAP --------------------------------------------------------------------------------
    def _mcap_frames(self) -> Iterator[tuple[int, int, float, np.ndarray, Intrinsics, np.ndarray]]:
        """(stamp, seq, robot time, image, intrinsics, T_world_cam) of every frame of one depth channel."""
        from anycontact.common import topics as tp
        from anycontact.common.recording.mcap_log import LogContents, read_log
        from anycontact.common.recording.streams import decode_record

        contents = LogContents()
        chosen = ""
        for rec in read_log(self.path, contents):
            if tp.stream_of(rec.topic) != tp.DEPTH:
                continue
            if not chosen:
                if self.topic and rec.topic != self.topic and not rec.topic.endswith("/" + self.topic):
                    continue
                chosen = rec.topic
            elif rec.topic != chosen:
                continue
            try:
                fr = decode_record(rec.schema_name, rec.data, rec.encoding)
            except Exception:  # a malformed record: counted, skipped (like a cut .depthrec frame)
                self.truncated += 1
                continue
            intr = Intrinsics(int(fr.width), int(fr.height), float(fr.fx), float(fr.fy), float(fr.cx), float(fr.cy))
            T = np.asarray(fr.T_world_camera, float).reshape(4, 4)
            yield int(fr.stamp), int(fr.seq), float("nan"), fr.image().astype(np.uint16), intr, T
        if contents.truncated_reason:
            self.truncated += 1

    def _adopt(self, rec: tuple[int, int, float, np.ndarray, Intrinsics, np.ndarray]) -> tuple[int, int, float,
                                                                                                np.ndarray]:
        stamp, seq, robot_t, img, intr, T = rec
        self.intrinsics, self.T_world_cam = intr, T
        return stamp, seq, robot_t, img

    def _next_record(self) -> tuple[int, int, float, np.ndarray] | None:
        if self._mcap is not None:
            rec = next(self._mcap, None)
            return None if rec is None else self._adopt(rec)
        head = self._f.read(_RECORD.size)
        if len(head) < _RECORD.size:
            self.truncated += int(len(head) > 0)
            return None
        stamp, seq, robot_t, codec, n = _RECORD.unpack(head)
        payload = self._f.read(n)
        if len(payload) < n:
            self.truncated += 1
            return None
        try:
            raw = zlib.decompress(payload) if codec == CODEC_ZLIB else payload
        except zlib.error:
            self.truncated += 1
            return None
        if codec not in (CODEC_RAW, CODEC_ZLIB) or len(raw) != 2 * self._n_pixels:
            self.truncated += 1
            return None
        img = np.frombuffer(raw, dtype="<u2").reshape(self.intrinsics.height, self.intrinsics.width)
        return stamp, seq, robot_t, img.astype(np.uint16)

    def read(self, timeout_s: float) -> DepthFrame | None:
        """The next recorded frame (paced like the recording when realtime), None at the end."""
        if self._f is None and self._mcap is None:
            raise RuntimeError("ReplaySource.read before open")
        rec, self._pending = (self._pending, None) if self._pending is not None else (self._next_record(), None)
        if rec is None and self.loop:
            if self._mcap is not None:
                self._mcap = self._mcap_frames()
            else:
                self._f.seek(self._data_start)
            self._t0_rec = None
            rec = self._next_record()
        if rec is None:
            return None
        stamp, seq, robot_t, img = rec
        if self.realtime:
            if self._t0_rec is None:
                self._t0_rec, self._t0_play = stamp, time.monotonic_ns()
            wait = (self._t0_play + (stamp - self._t0_rec) - time.monotonic_ns()) * 1e-9
            if wait > timeout_s:  # not due within this read's budget: keep it for the next read
                self._pending = rec
                time.sleep(max(timeout_s, 0.0))
                return None
            if wait > 0:
                time.sleep(wait)
        return next_frame(self, img, time.monotonic_ns(), robot_time_s=robot_t,
                          meta={"recorded_stamp_ns": stamp, "recorded_seq": seq})

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
        if self._mcap is not None:
            self._mcap.close()
            self._mcap = None
