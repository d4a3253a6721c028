"""Every recorded JSON channel matches the JSON Schema stored with it (what Foxglove reads), every
stream decodes back to its wire message exactly, the depth channel is a protobuf foxglove.RawImage,
and recordings made with the earlier base64-JSON depth channel still read back."""

from __future__ import annotations

import base64
import json

import msgspec
import numpy as np
import pytest

from anycontact.common import messages as m
from anycontact.common import topics as tp
from anycontact.common.recording.derived import ViewDeriver
from anycontact.common.recording.mcap_log import LogContents, McapLogWriter, read_log
from anycontact.common.recording.protobuf import decode_raw_image
from anycontact.common.recording.streams import AnycontactStreams, decode_record, depth_header
from anycontact.services.recorder.core import Recorder

JSON_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool, "null": type(None)}
ROBOT = "schema-test"


def conforms(value, schema: dict, path: str = "$") -> list[str]:
    """Type-level JSON Schema check (type, properties, required, items, anyOf): the errors found."""
    if "anyOf" in schema:
        return [] if any(not conforms(value, s, path) for s in schema["anyOf"]) else [f"{path}: no anyOf matched"]
    t = schema.get("type")
    errors = []
    if t == "number":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif t == "integer":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif t is None:
        ok = True
    else:
        ok = isinstance(value, JSON_TYPES[t])
    if not ok:
        return [f"{path}: {type(value).__name__} is not {t}"]
    if isinstance(value, dict):
        for k in schema.get("required", []):
            if k not in value:
                errors.append(f"{path}: missing {k}")
        for k, sub in schema.get("properties", {}).items():
            if k in value:
                errors += conforms(value[k], sub, f"{path}.{k}")
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            errors += conforms(v, schema["items"], f"{path}[{i}]")
    return errors


def record_everything(path, n=60, wall_offset_ns=0):
    """Every stream type at its rate (depth every 7th cycle), plus one malformed message."""
    topics = tp.Topics(ROBOT)
    rec = Recorder(McapLogWriter(path), AnycontactStreams(None, wall_offset_ns),
                   derivers=[ViewDeriver(wall_offset_ns=wall_offset_ns)], wall_offset_ns=wall_offset_ns)
    rec.start()
    depth = (np.arange(64 * 48, dtype="<u2") * 7).tobytes()
    sent: dict[str, list] = {}

    def put(key: str, msg, t_ns: int) -> None:
        sent.setdefault(key, []).append(msg)
        rec.on_sample(key, m.encode(msg), t_ns)

    for i in range(n):
        t_ns = 10**9 + i * 5_000_000
        stamps = m.Stamps(meas_recv=t_ns, state_pub=t_ns + 1)
        q = [0.1 * i / n, 0.5, 0.0, -1.0, 0.2, 0.7, 0.0]
        state = m.RobotState(robot=ROBOT, seq=i, stamps=stamps, krc_time=i * 0.005, q=q)
        put(topics.state, state, t_ns)
        put(topics.estimate, m.ContactEstimate(seq=i, stamps=stamps, state=m.StateEcho.of(state),
                                               link=6, point_link=[0, 0.02, 0.05],
                                               detected=True, F_hat=[0.0, 12.0, 0.0], force_valid=True,
                                               point_status=m.POINT_OK), t_ns)
        put(topics.command(), m.TorqueCommand(seq=i, stamps=stamps, tau=[0.1 * i] * 7), t_ns)
        put(topics.timing, m.CycleTiming(seq=i, stamps=stamps), t_ns)
        put(topics.ground_truth, m.GroundTruth(fri_seq=i, contacts=[m.GroundTruthContact(
            link=6, point_link=[0, 0, 0], point_world=[0.1, 0.2, 0.8], force_world=[0, 12, 0])]), t_ns)
        if i % 7 == 0:
            put(topics.depth(), m.DepthFrame(source="test-cam", seq=i // 7, stamp=t_ns, width=64, height=48,
                                             depth=depth, fx=60.0, fy=61.0, cx=31.5, cy=23.5,
                                             T_world_camera=list(np.eye(4).ravel() + 0.01 * i)), t_ns)
            put(topics.contacts, m.ContactLocation(frame_seq=i // 7, contacts=[m.ContactPoint(
                link=6, point_link=[0, 0.02, 0.05], point_world=[0, 0, 0])]), t_ns)
            put(topics.status("robot"), m.ServiceStatus(name="robot", counters={"cycles": i}), t_ns)
    rec.on_sample(topics.state, b"\x93garbage", 0)  # malformed: counted, dropped
    report = rec.stop()
    assert report["malformed"] == 1 and report["missing"] == 0 and report["derive_errors"] == 0
    return report, sent


def test_every_json_record_matches_its_schema_and_every_stream_decodes_back_exactly(tmp_path):
    path = tmp_path / "all.mcap"
    _, sent = record_everything(path)
    contents = LogContents()
    by_topic: dict[str, list] = {}
    for rec in read_log(path, contents):
        by_topic.setdefault(rec.topic, []).append(rec)
    streams = {tp.stream_of(k) for k in by_topic}
    assert streams == {"state", "estimate", "command", "timing", "ground_truth", "depth", "contacts", "status",
                       "tf", "scene", "robot", "robot_description", "camera_calibration", "depth_points"}
    for topic, recs in by_topic.items():
        enc = recs[0].encoding
        if enc == "json":
            schema = json.loads(contents.schemas[recs[0].schema_name])
            for r in recs:
                errors = conforms(json.loads(r.data), schema)
                assert not errors, (topic, errors[:5])
        if topic in sent:  # a recorded stream: back to the wire message, field for field, bit for bit
            back = [decode_record(r.schema_name, r.data, r.encoding) for r in recs]
            wire = [m.encode(m.Decoder(type(s)).decode(m.encode(s))) for s in sent[topic]]  # as the recorder got it
            assert [m.encode(b) for b in back] == wire, topic
    depth_recs = by_topic[f"anycontact/{ROBOT}/camera/depth"]
    assert depth_recs[0].schema_name == "foxglove.RawImage" and depth_recs[0].encoding == "protobuf"
    img = decode_raw_image(depth_recs[0].data)
    assert (img.width, img.height, img.encoding, img.step) == (64, 48, "16UC1", 128)
    assert img.frame_id == "camera_depth_optical" and img.data == sent[f"anycontact/{ROBOT}/camera/depth"][0].depth
    assert depth_header(depth_recs[3].data, "protobuf") == (3, 10**9 + 21 * 5_000_000)


def test_a_recording_with_the_old_json_depth_channel_still_reads_back(tmp_path):
    """Recordings made before the protobuf depth channel: depth as foxglove.RawImage JSON, base64."""
    frame = m.DepthFrame(source="old", seq=4, stamp=77, width=4, height=2, depth=bytes(range(16)), fx=1.5,
                         T_world_camera=[float(i) for i in range(16)])
    d = msgspec.structs.asdict(frame)
    d.pop("depth")
    d.update(timestamp={"sec": 0, "nsec": 77}, frame_id="old", encoding="16UC1", step=8,
             data=base64.b64encode(frame.depth).decode())
    path = tmp_path / "old.mcap"
    w = McapLogWriter(path)
    w.write(w.channel(f"anycontact/{ROBOT}/camera/depth", "foxglove.RawImage", b'{"type":"object"}'),
            msgspec.json.encode(d), 1, 1, 4)
    w.close()
    (rec,) = list(read_log(path))
    assert rec.encoding == "json"
    assert decode_record(rec.schema_name, rec.data, rec.encoding) == frame
    assert depth_header(rec.data, rec.encoding) == (4, 77)
    with pytest.raises(ValueError, match="encoding"):
        decode_record(rec.schema_name, rec.data, "flatbuffer")
    with pytest.raises(KeyError, match="unknown schema"):
        decode_record("NoSuchType", b"{}")


def test_a_writer_far_behind_is_cut_short_at_stop_and_the_file_still_closed(tmp_path):
    """stop() drains for at most its budget; the rest is counted, and the file ends with its summary."""
    path = tmp_path / "slow.mcap"
    rec = Recorder(McapLogWriter(path), AnycontactStreams())
    slow = rec._write_one

    def write_slowly(*item):  # a starved writer: 20 ms per message
        import time

        time.sleep(0.02)
        slow(*item)

    rec._write_one = write_slowly
    rec.start()
    topics = tp.Topics(ROBOT)
    for i in range(400):  # 8 s of work queued
        rec.on_sample(topics.state, m.encode(m.RobotState(seq=i)), 10**9 + i)
    report = rec.stop(timeout_s=0.5)
    assert 0 < report["written"] < 400 and report["written"] + report["dropped_at_stop"] == 400
    assert not rec.lossless
    contents = LogContents()
    assert len(list(read_log(path, contents))) == report["written"] and contents.complete


def test_a_depth_frame_is_recorded_from_its_payload_without_copying_the_pixels_and_reads_back_exactly():
    """The recorder's depth path: the pixels stay a view into the received payload up to the chunk,
    the pieces written are byte for byte the RawImage encoding, and the frame decodes back equal."""
    from anycontact.common.recording.streams import (
        camera_frame_id,
        depth_to_raw_image,
        make_spec,
    )

    depth = np.arange(64 * 48, dtype="<u2").tobytes()
    frame = m.DepthFrame(source="cam", seq=9, stamp=5_000_000_123, width=64, height=48, depth=depth,
                         fx=52.5, fy=52.5, cx=31.5, cy=23.5)
    payload = m.encode(frame)
    spec = make_spec(tp.DEPTH, wall_offset_ns=1_000)
    msg = spec.decode(payload)
    assert isinstance(msg.depth, memoryview) and msg.depth.obj is payload  # no copy of the pixels
    parts, seq, publish_ns = spec.to_record(msg)
    assert isinstance(parts, tuple) and parts[1] is msg.depth
    record = b"".join(parts)
    assert record == depth_to_raw_image(frame, camera_frame_id(tp.CAMERA), 1_000)
    assert (seq, publish_ns) == (9, 5_000_001_123)
    assert decode_record(spec.schema_name, record, spec.message_encoding) == frame
    with pytest.raises(ValueError):  # a malformed payload is refused, not recorded
        spec.decode(payload[: len(payload) // 2])


def test_the_writer_writes_a_tuple_of_buffers_as_one_message(tmp_path):
    path = tmp_path / "parts.mcap"
    w = McapLogWriter(path)
    ch = w.channel("t", "x", b"{}")
    w.write(ch, (b"ab", memoryview(b"cdef")[1:3], b""), 10, 10, 0)
    w.write(ch, b"whole", 11, 11, 1)
    w.close(fsync=False)
    assert [(r.data, r.sequence) for r in read_log(path)] == [(b"abde", 0), (b"whole", 1)]


def test_streams_left_out_by_the_configuration_are_counted_apart_from_unknown_keys(tmp_path):
    """With ``streams`` chosen, a known stream outside the choice is counted as excluded, a key that
    is no stream at all as unknown; only the chosen stream is written."""
    path = tmp_path / "chosen.mcap"
    rec = Recorder(McapLogWriter(path), AnycontactStreams(["estimate"]))
    rec.start()
    topics = tp.Topics(ROBOT)
    for i in range(3):
        rec.on_sample(topics.estimate, m.encode(m.ContactEstimate(seq=i)), 10**9 + i)
        rec.on_sample(topics.state, m.encode(m.RobotState(seq=i)), 10**9 + i)
    rec.on_sample(f"{tp.ROOT}/{ROBOT}/robot/no_such_stream", b"{}", 10**9 + 9)
    report = rec.stop(timeout_s=5.0)
    assert (report["written"], report["excluded_streams"], report["unknown_streams"]) == (3, 3, 1)
