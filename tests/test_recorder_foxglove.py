"""A recording opens in Foxglove as a robotics user expects, checked with the standard ``mcap``
reader: wall-clock log times (monotonic in file order; the robot's monotonic stamps untouched in
the messages), a frame transform for every link and the camera that reproduces the model's
kinematics, the URDF embedded (topic + attachment) and loadable by Pinocchio with the same
kinematics and inertias as ``anycontact.common.lwr_model``, the depth camera's calibration, the
depth points where the pixels say, the contact point and force arrow where the model puts them."""

from __future__ import annotations

import base64
import json
import struct
import time

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader

from anycontact.common import messages as m
from anycontact.common import topics as tp
from anycontact.common.lwr_model import build_pinocchio_model
from anycontact.common.recording.mcap_log import read_log
from anycontact.common.recording.protobuf import decode_raw_image
from anycontact.common.scene import FORCE_SCALE_M_PER_N
from anycontact.common.urdf import urdf_text
from anycontact.services.recorder.service import RecorderService
from anycontact.urdf import main as urdf_main

ROBOT = "fox-test"
N = 200  # 1 s of 200 Hz cycles


def _q(i: int) -> list[float]:
    return [0.3 * np.sin(0.01 * i), 0.5, -0.2, -1.1 + 0.001 * i, 0.4, 0.8, 0.05 * np.cos(0.02 * i)]


def _T_world_camera() -> list[float]:
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # optical z along world x
    T[:3, 3] = [-1.7, 0.0, 1.1]
    return list(T.ravel())


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A recording made by the recorder service itself (its writer, metadata, derived channels)."""
    path = tmp_path_factory.mktemp("fox") / "run.mcap"
    wall0 = time.time_ns()
    svc = RecorderService(None, ROBOT, path, publish_status=False)
    svc.open()
    svc.wait_derived()
    rec = svc.recorder
    rec.start()
    topics = tp.Topics(ROBOT)
    depth = np.full((48, 64), 1500, "<u2")
    depth[10:20, 30:40] = 900
    depth[0:5, :] = 0
    mono0 = time.monotonic_ns()
    sent_states = []
    for i in range(N):
        t_ns = mono0 + i * 5_000_000
        stamps = m.Stamps(meas_recv=t_ns, state_pub=t_ns + 30_000)
        state = m.RobotState(robot=ROBOT, seq=i, stamps=stamps, krc_time=i * 0.005, q=_q(i))
        sent_states.append(state)
        rec.on_sample(topics.state, m.encode(state), t_ns + 40_000)
        rec.on_sample(topics.estimate, m.encode(m.ContactEstimate(
            seq=i, stamps=stamps, state=m.StateEcho.of(state), link=6, point_link=[0.0, 0.03, 0.05], detected=i > 50,
            F_hat=[0.0, 12.0, 3.0], force_valid=i > 50, point_status=m.POINT_OK)), t_ns + 400_000)
        rec.on_sample(topics.ground_truth, m.encode(m.GroundTruth(seq=i, time=i * 0.005, stamp=t_ns, contacts=[
            m.GroundTruthContact(link=6, point_link=[0, 0.03, 0.05], point_world=[0.1, 0.2, 0.8],
                                 force_world=[0, 11, 3])])), t_ns + 50_000)
        if i % 7 == 0:
            rec.on_sample(topics.depth(), m.encode(m.DepthFrame(
                source="kinect-sim/test", seq=i // 7, stamp=t_ns, width=64, height=48, depth=depth.tobytes(),
                fx=60.0, fy=60.0, cx=31.5, cy=23.5, T_world_camera=_T_world_camera())), t_ns + 2_000_000)
    report = svc.recorder.stop()
    wall1 = time.time_ns()
    assert report["written"] == 3 * N + len(range(0, N, 7)) and report["derive_errors"] == 0
    return path, wall0, wall1, sent_states


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [(ch.topic, sch, msg) for sch, ch, msg in reader.iter_messages(log_time_order=False)]
        attachments = {a.name: a for a in reader.iter_attachments()}
        metadata = {md.name: md.metadata for md in reader.iter_metadata()}
    return summary, msgs, attachments, metadata


def _short(topic: str) -> str:
    return topic.split("/", 2)[-1]


def test_channels_schemas_and_wall_clock_log_times(recording):
    path, wall0, wall1, sent = recording
    summary, msgs, attachments, metadata = _messages(path)
    channels = {_short(c.topic): (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                                  c.message_encoding) for c in summary.channels.values()}
    assert channels == {
        "robot/state": ("RobotState", "jsonschema", "json"),
        "estimator/estimate": ("ContactEstimate", "jsonschema", "json"),
        "sim/ground_truth": ("GroundTruth", "jsonschema", "json"),
        "camera/depth": ("foxglove.RawImage", "protobuf", "protobuf"),
        "recorder/tf": ("foxglove.FrameTransforms", "jsonschema", "json"),
        "recorder/scene": ("foxglove.SceneUpdate", "jsonschema", "json"),
        "recorder/robot": ("foxglove.SceneUpdate", "jsonschema", "json"),
        "recorder/robot_description": ("std_msgs/msg/String", "ros2msg", "cdr"),
        "recorder/camera_calibration": ("foxglove.CameraCalibration", "jsonschema", "json"),
        "recorder/depth_points": ("foxglove.PointCloud", "jsonschema", "json"),
    }
    log = sorted(msg.log_time for _, _, msg in msgs)
    # file order: the small channels' chunk and the depth chunk of the same span overlap in time;
    # read_log merges them back into time order (the indexed readers sort by the message indexes)
    assert [m.log_time_ns for m in read_log(path)] == log
    assert wall0 <= log[0] and log[-1] <= wall1 + 10**9  # wall-clock ns, not the host's uptime
    assert summary.statistics.message_start_time == log[0] and summary.statistics.message_end_time == log[-1]
    assert metadata["run"]["log_time"] == "wall" and metadata["run"]["robot"] == ROBOT
    offset = int(metadata["run"]["wall_minus_monotonic_ns"])
    states = [json.loads(msg.data) for t, _, msg in msgs if _short(t) == "robot/state"]
    # the robot's monotonic stamps travel unchanged; the log time is their arrival on the wall clock
    assert [s["stamps"]["meas_recv"] for s in states] == [s.stamps.meas_recv for s in sent]
    for (_, _, msg), st in zip([x for x in msgs if _short(x[0]) == "robot/state"], sent, strict=True):
        assert msg.log_time == st.stamps.meas_recv + 40_000 + offset
        assert msg.publish_time == st.stamps.state_pub + offset
    assert "lwr4.urdf" in attachments


def _compose(transforms: dict[str, dict], frame: str) -> np.ndarray:
    """World pose (4x4) of ``frame`` by walking the recorded parent chain up to ``world``."""
    T = np.eye(4)
    while frame != "world":
        tr = transforms[frame]
        q = tr["rotation"]
        R = pin.Quaternion(q["w"], q["x"], q["y"], q["z"]).toRotationMatrix()
        H = np.eye(4)
        H[:3, :3] = R
        H[:3, 3] = [tr["translation"][k] for k in "xyz"]
        T = H @ T
        frame = tr["parent_frame_id"]
    return T


def test_frame_transforms_reproduce_the_model_and_place_the_camera(recording, model):
    path, _, _, _ = recording
    _, msgs, _, metadata = _messages(path)
    offset = int(metadata["run"]["wall_minus_monotonic_ns"])
    states = {json.loads(msg.data)["stamps"]["meas_recv"]: json.loads(msg.data)
              for t, _, msg in msgs if _short(t) == "robot/state"}
    tfs = [json.loads(msg.data) for t, _, msg in msgs if _short(t) == "recorder/tf"]
    assert 20 <= len(tfs) <= 40  # 25 Hz over 1 s, plus the camera's
    known: dict[str, dict] = {}
    checked = 0
    for msg in tfs:
        for tr in msg["transforms"]:
            known[tr["child_frame_id"]] = tr
        stamp = msg["transforms"][0]["timestamp"]
        t_ns = stamp["sec"] * 10**9 + stamp["nsec"] - offset
        if len(msg["transforms"]) < 9 or t_ns not in states:
            continue
        q = np.array(states[t_ns]["q"])
        poses = model.link_poses(q)
        for k in range(1, 8):
            np.testing.assert_allclose(_compose(known, f"link{k}"), poses[k - 1], atol=1e-9)
        np.testing.assert_allclose(_compose(known, "flange"), model.flange_pose(q), atol=1e-9)
        checked += 1
    assert checked >= 20
    np.testing.assert_allclose(_compose(known, "camera_depth_optical"), np.reshape(_T_world_camera(), (4, 4)),
                               atol=1e-12)
    # the camera's transform is in the file before the first image that needs it
    first_cam = next(i for i, (t, _, msg) in enumerate(msgs) if _short(t) == "recorder/tf" and any(
        tr["child_frame_id"] == "camera_depth_optical" for tr in json.loads(msg.data)["transforms"]))
    first_img = next(i for i, (t, _, _) in enumerate(msgs) if _short(t) == "camera/depth")
    assert first_cam < first_img


def test_depth_image_calibration_and_points_line_up(recording):
    path, _, _, _ = recording
    _, msgs, _, metadata = _messages(path)
    offset = int(metadata["run"]["wall_minus_monotonic_ns"])
    img = decode_raw_image(next(msg.data for t, _, msg in msgs if _short(t) == "camera/depth"))
    assert img.timestamp_ns == img.stamp_ns + offset  # Foxglove's timestamp: the capture on the wall clock
    assert img.frame_id == "camera_depth_optical" and img.source == "kinect-sim/test"
    cal = json.loads(next(msg.data for t, _, msg in msgs if _short(t) == "recorder/camera_calibration"))
    assert cal["frame_id"] == img.frame_id and (cal["width"], cal["height"]) == (64, 48)
    assert cal["K"] == [60.0, 0.0, 31.5, 0.0, 60.0, 23.5, 0.0, 0.0, 1.0]
    assert cal["timestamp"]["sec"] * 10**9 + cal["timestamp"]["nsec"] == img.timestamp_ns
    pc = json.loads(next(msg.data for t, _, msg in msgs if _short(t) == "recorder/depth_points"))
    assert pc["frame_id"] == img.frame_id and pc["point_stride"] == 12
    pts = np.frombuffer(base64.b64decode(pc["data"]), "<f4").reshape(-1, 3)
    depth = np.frombuffer(img.data, "<u2").reshape(48, 64)
    u = np.rint(60.0 * pts[:, 0] / pts[:, 2] + 31.5).astype(int)
    v = np.rint(60.0 * pts[:, 1] / pts[:, 2] + 23.5).astype(int)
    assert np.all(u % 8 == 0) and np.all(v % 8 == 0)  # every 8th pixel
    np.testing.assert_allclose(pts[:, 2], depth[v, u] / 1000.0, rtol=1e-6)
    assert len(pts) == np.count_nonzero(depth[::8, ::8])  # invalid pixels are not points


def test_scene_draws_contact_point_and_force_where_the_model_puts_them(recording, model):
    path, _, _, _ = recording
    _, msgs, _, _ = _messages(path)
    scenes = [json.loads(msg.data) for t, _, msg in msgs if _short(t) == "recorder/scene"]
    assert 15 <= len(scenes) <= 25  # 20 Hz
    estimates = {json.loads(msg.data)["stamps"]["meas_recv"]: json.loads(msg.data)
                 for t, _, msg in msgs if _short(t) == "estimator/estimate"}
    last = {e["id"]: e for e in scenes[-1]["entities"]}
    contact = last["contact"]
    assert contact["metadata"] == [{"key": "link", "value": "6"}, {"key": "detected", "value": "true"}]
    sphere = contact["spheres"][0]["pose"]["position"]
    arrow = contact["arrows"][0]
    # the scene is drawn from one of the estimates: its contact point is that estimate's FK, exactly
    candidates = []
    for e in estimates.values():
        model.update(np.array(e["state"]["q"]), np.zeros(7))
        candidates.append(np.abs(model.point_world(6, np.array([0.0, 0.03, 0.05])) - [sphere[k] for k in "xyz"]).max())
    assert min(candidates) < 1e-12
    assert abs(arrow["shaft_length"] + arrow["head_length"] - np.hypot(12.0, 3.0) * FORCE_SCALE_M_PER_N) < 1e-12
    assert "link 6" in contact["texts"][0]["text"] and "12.4 N" in contact["texts"][0]["text"]
    assert len(last["true_force"]["arrows"]) == 1
    robot = json.loads(next(msg.data for t, _, msg in msgs if _short(t) == "recorder/robot"))
    frames = {e["frame_id"] for e in robot["entities"]}
    assert frames == {"base", *(f"link{k}" for k in range(1, 8))}
    assert all(e["frame_locked"] for e in robot["entities"])


def test_urdf_is_embedded_and_matches_the_model_in_pinocchio(recording, params, tmp_path):
    path, _, _, _ = recording
    _, msgs, attachments, _ = _messages(path)
    cdr = next(msg.data for t, _, msg in msgs if _short(t) == "recorder/robot_description")
    assert cdr[:4] == b"\x00\x01\x00\x00"
    (n,) = struct.unpack_from("<I", cdr, 4)
    text = cdr[8:8 + n - 1].decode()
    assert cdr[8 + n - 1] == 0 and text == urdf_text(params) == attachments["lwr4.urdf"].data.decode()
    assert urdf_main(["--out", str(tmp_path / "lwr4.urdf")]) == 0
    assert (tmp_path / "lwr4.urdf").read_text() == text

    urdf_model = pin.buildModelFromXML(text)
    ours = build_pinocchio_model(params)
    urdf_model.gravity = ours.gravity  # URDF has no gravity element
    assert urdf_model.nq == ours.nq == 7
    assert [urdf_model.names[i] for i in range(1, 8)] == list(params.joint_names)
    for i in range(1, 8):
        np.testing.assert_allclose(urdf_model.jointPlacements[i].homogeneous, ours.jointPlacements[i].homogeneous,
                                   atol=1e-9)
        np.testing.assert_allclose(urdf_model.inertias[i].toDynamicParameters(),
                                   ours.inertias[i].toDynamicParameters(), atol=1e-9)
    for attr in ("lowerPositionLimit", "upperPositionLimit", "velocityLimit", "effortLimit"):
        np.testing.assert_allclose(getattr(urdf_model, attr), getattr(ours, attr), atol=1e-9)
    du, do = urdf_model.createData(), ours.createData()
    rng = np.random.default_rng(7)
    for _ in range(20):
        q, v, a = rng.uniform(params.q_min, params.q_max), rng.normal(size=7), rng.normal(size=7)
        pin.forwardKinematics(urdf_model, du, q)
        pin.forwardKinematics(ours, do, q)
        for k in range(1, 8):
            np.testing.assert_allclose(du.oMi[k].homogeneous, do.oMi[k].homogeneous, atol=1e-9)
        np.testing.assert_allclose(np.triu(pin.crba(urdf_model, du, q)), np.triu(pin.crba(ours, do, q)), atol=1e-9)
        np.testing.assert_allclose(pin.rnea(urdf_model, du, q, v, a), pin.rnea(ours, do, q, v, a), atol=1e-9)
    flange = urdf_model.getFrameId("flange")
    pin.framesForwardKinematics(urdf_model, du, q)
    pin.framesForwardKinematics(ours, do, q)
    np.testing.assert_allclose(du.oMf[flange].homogeneous, do.oMf[ours.getFrameId("flange")].homogeneous, atol=1e-9)
