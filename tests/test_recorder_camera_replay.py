"""``driver = "replay"`` of the camera service plays the project's own MCAP recordings: the depth
frames come back exactly (image, intrinsics, camera pose per frame), paced like the recording,
one camera's channel at a time, up to the cut of a crashed recording; and the camera service
publishes them on its depth topic like a live camera."""

from __future__ import annotations

import itertools
import time

import numpy as np
import pytest
from test_cameras_sources import frames

from anycontact.common import messages as m
from anycontact.common import topics as tp
from anycontact.common.recording.mcap_log import McapLogWriter
from anycontact.common.recording.streams import AnycontactStreams
from anycontact.services.cameras.common import Intrinsics
from anycontact.services.cameras.replay import DepthRecorder, ReplaySource
from anycontact.services.recorder.core import Recorder

W, H = 32, 24


def _frame(k: int, camera_x: float = -1.7) -> m.DepthFrame:
    rng = np.random.default_rng(k)
    img = rng.integers(800, 4000, size=(H, W)).astype("<u2")
    img[:, :3] = 0
    T = np.eye(4)
    T[:3, 3] = (camera_x, 0.01 * k, 1.1)
    return m.DepthFrame(source="kinect-sim/gl", seq=100 + k, stamp=10**9 + k * 33_333_333, width=W, height=H,
                        depth=img.tobytes(), fx=30.0 + k, fy=31.0, cx=15.5, cy=11.5, T_world_camera=list(T.ravel()))


def record(path, n=6, cameras=("camera",), close=True, depth_encoding="raw"):
    rec = Recorder(McapLogWriter(path), AnycontactStreams(depth_encoding=depth_encoding))
    rec.start()
    sent = {c: [] for c in cameras}
    for k in range(n):
        for j, cam in enumerate(cameras):
            f = _frame(k + 10 * j, camera_x=-1.7 - j)
            sent[cam].append(f)
            rec.on_sample(tp.Topics("rp").depth(cam), m.encode(f), f.stamp)
        rec.on_sample(tp.Topics("rp").state, m.encode(m.RobotState(seq=k)), 10**9 + k * 33_333_333)
    if close:
        rec.stop()
    return sent, rec


def _check(got, f: m.DepthFrame) -> None:
    np.testing.assert_array_equal(got.depth_mm, f.image())
    assert got.intrinsics.as_tuple() == (W, H, f.fx, f.fy, f.cx, f.cy)
    np.testing.assert_array_equal(got.T_world_cam, np.reshape(f.T_world_camera, (4, 4)))
    assert got.meta == {"recorded_stamp_ns": f.stamp, "recorded_seq": f.seq}
    assert got.source == "replay" and np.isnan(got.robot_time_s)


@pytest.mark.parametrize("depth_encoding", ["raw", "rank-delta8"])
def test_mcap_replay_gives_back_every_frame_exactly(tmp_path, depth_encoding):
    path = tmp_path / "run.mcap"
    sent, _ = record(path, depth_encoding=depth_encoding)
    src = ReplaySource(path, realtime=False)
    src.open()
    assert src.format == "mcap" and src.intrinsics.width == W
    got = [src.read(0.1) for _ in range(7)]
    src.close()
    assert got[-1] is None
    for g, f in zip(got[:6], sent["camera"], strict=True):
        _check(g, f)
    assert [g.seq for g in got[:6]] == list(range(1, 7))  # the replay numbers its own frames
    assert all(g.stamp_ns > 0 for g in got[:6])  # a fresh capture stamp: the replay is the camera now


def _depthrec_of_3_frames_40_ms_apart(tmp_path):
    intr = Intrinsics(16, 12, 10.0, 10.0, 7.5, 5.5)
    path = tmp_path / "t.depthrec"
    with DepthRecorder(path, intr, np.eye(4)) as rec:
        for f in frames(3, intr, np.eye(4), 40_000_000):
            rec.write(f)
    return path, 3, 0.075  # 2 intervals of 40 ms


def _mcap_of_4_frames_33_ms_apart(tmp_path):
    path = tmp_path / "run.mcap"
    record(path, n=4)
    return path, 4, 0.09  # 3 intervals of 33 ms


@pytest.mark.parametrize("write", [_depthrec_of_3_frames_40_ms_apart, _mcap_of_4_frames_33_ms_apart])
def test_replay_keeps_the_recorded_pace_and_loops(tmp_path, write):
    """Both replay formats: real-time pacing as recorded (a lower bound only: CI is noisy), then
    back at the first frame."""
    path, n, min_s = write(tmp_path)
    src = ReplaySource(path, realtime=True, loop=True)
    src.open()
    try:
        t0 = time.monotonic()
        got = []
        for _ in range(4 * n):  # a read may time out under load; the frames still come in order
            f = src.read(0.5)
            if f is not None:
                got.append(f)
            if len(got) == n:
                break
        assert len(got) == n
        assert time.monotonic() - t0 >= min_s
        again = src.read(0.5)
        assert again is not None and again.meta["recorded_seq"] == got[0].meta["recorded_seq"]  # looped
    finally:
        src.close()


def test_one_camera_at_a_time_and_clear_errors(tmp_path):
    path = tmp_path / "two.mcap"
    sent, _ = record(path, n=3, cameras=("camera", "camera2"))
    for topic, cam in (("", "camera"), ("camera2/depth", "camera2"), (tp.Topics("rp").depth("camera2"), "camera2")):
        src = ReplaySource(path, realtime=False, topic=topic)
        src.open()
        got = [src.read(0.1) for _ in range(3)]
        assert src.read(0.1) is None
        src.close()
        for g, f in zip(got, sent[cam], strict=True):
            _check(g, f)
    with pytest.raises(ValueError, match="no depth frames on 'camera9/depth'"):
        ReplaySource(path, topic="camera9/depth").open()
    empty = tmp_path / "nodepth.mcap"
    w = McapLogWriter(empty)
    w.close()
    with pytest.raises(ValueError, match="no depth frames"):
        ReplaySource(empty).open()
    with pytest.raises(FileNotFoundError):
        ReplaySource(tmp_path / "missing.mcap").open()


def test_a_crashed_recording_plays_up_to_its_last_whole_chunk(tmp_path):
    path = tmp_path / "cut.mcap"
    sent, rec = record(path, n=5, close=False)
    time.sleep(0.3)  # the writer thread wrote the chunk (flush interval 0.2 s); the file was never closed
    src = ReplaySource(path, realtime=False)
    src.open()
    got = []
    while (f := src.read(0.1)) is not None:
        got.append(f)
    src.close()
    assert len(got) == 5
    for g, f in zip(got, sent["camera"], strict=True):
        _check(g, f)
    rec.stop()


@pytest.mark.integration
def test_camera_service_publishes_a_recording_like_a_live_camera(tmp_path):
    """The camera service of a profile with ``driver = "replay"`` on an MCAP file: its depth topic
    carries the recorded frames (same images, intrinsics, poses), in order, looping."""
    from stack import Collector, Stack

    from anycontact.common.profile import load_profile

    path = tmp_path / "run.mcap"
    sent, _ = record(path, n=6)
    prof = load_profile("sim-inproc")
    prof.services["camera"].config = {"driver": "replay", "path": str(path), "realtime": True, "loop": True}
    prof.services["camera"].after = []
    profile = prof.save_json(tmp_path / "replay-profile.json")
    stack = Stack(tmp_path, profile=str(profile), only="camera", light=False)
    try:
        zs = stack.connect()
        frames = Collector(m.DepthFrame)
        zs.subscriber(stack.topics.depth(), frames)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(frames.snapshot()) < 9:
            time.sleep(0.1)
        got = frames.snapshot()
        assert len(got) >= 9, stack.launcher_log()[-2000:]
        by_image = {f.depth: f for f in sent["camera"]}
        for g in got:
            f = by_image[g.depth]  # every published frame is one of the recorded ones, exactly
            assert (g.width, g.height, g.fx, g.fy, g.cx, g.cy) == (W, H, f.fx, f.fy, f.cx, f.cy)
            assert g.T_world_camera == f.T_world_camera and g.source == "replay"
        order = [sent["camera"].index(by_image[g.depth]) for g in got]
        assert all(b == (a + 1) % 6 for a, b in itertools.pairwise(order))  # in order, looping
    finally:
        stack.close()
