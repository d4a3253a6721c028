"""The recorder's configuration (``[services.recorder.config]``), typed: unknown keys, wrong types
and out-of-range values stop the launch with the file, table and key named."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from anycontact.common.config import ConfigStruct, NonNegFloat

STREAMS = ("state", "timing", "estimate", "command", "contacts", "depth", "ground_truth", "status")
Stream = Literal["state", "timing", "estimate", "command", "contacts", "depth", "ground_truth", "status"]


class RecorderConfig(ConfigStruct):
    path: str = ""  # the file; empty: <directory>/<robot>-<utc>.mcap
    directory: str = ""  # empty: <run_dir>/recordings; relative: to the project root
    compression: Literal["zstd", "lz4", "none"] = "zstd"  # MCAP chunk compression (zstd at level 1)
    #: [s] a chunk is written at the latest this long after its first message: bounds what kill -9 loses
    flush_interval_s: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.2
    streams: list[Stream] | None = None  # record only these stream names (default: all)
    derived: bool = True  # the viewing channels (transforms, robot, scene, calibration, points, URDF)
    scene_hz: NonNegFloat = 20.0  # [Hz] contact scene; 0 = none
    tf_hz: NonNegFloat = 25.0  # [Hz] frame transforms of the links; 0 = none
    points_hz: NonNegFloat = 2.0  # [Hz] thinned depth point cloud; 0 = none
    points_stride: Annotated[int, msgspec.Meta(ge=1, le=64)] = 8  # every n-th pixel in both directions
    #: SCHED_FIFO priority of the Zenoh receive threads when the host permits it (0: leave them
    #: SCHED_OTHER). Below every control service (70-85): a starved receiver makes the publishers
    #: drop the recorder's copy of DROP streams; its writer thread (compression) stays SCHED_OTHER.
    receive_rt_priority: Annotated[int, msgspec.Meta(ge=0, le=49)] = 10
    #: samples Zenoh may hold for the recorder before its receive thread takes them (~20 s of the
    #: sim profile's traffic); only when it is full does Zenoh's receiving wait
    receive_queue: Annotated[int, msgspec.Meta(ge=100, le=1_000_000)] = 20000
    #: [s] the receive thread's pause between two drains of that channel (0: wake for every sample);
    #: arrival stamps (the log times) are at most this late
    receive_pause_s: Annotated[float, msgspec.Meta(ge=0.0, le=0.05)] = 0.01
    #: depth pixels in the file: ``raw`` = 16UC1 (Foxglove's Image panel shows them), ``rank-delta8`` =
    #: lossless rank differences (common/recording/depth_codec.py: 25 % smaller, about half the
    #: compression CPU; Foxglove cannot show that channel as an image, replay and plot read both)
    depth_encoding: Literal["raw", "rank-delta8"] = "raw"

# (no check(params, ...): validating needs nothing of the robot, and loading the robot's parameters
# would cost a restarted recorder a second before it subscribes)
