"""The MCAP layer: round trip, what the standard readers see, a file valid after every chunk,
indexes that point where they say, crash tolerance and repair, gap accounting, the protobuf depth
encoding against Foxglove's own."""

from __future__ import annotations

import io
import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time

import msgspec
import pytest
import zstandard
from mcap.reader import NonSeekingReader, make_reader
from mcap.stream_reader import StreamReader

from anycontact.common.recording.gaps import GapTracker
from anycontact.common.recording.jsonschema import schema_dict, schema_json
from anycontact.common.recording.mcap_log import (
    OP_MESSAGE_INDEX,
    LogContents,
    McapLogWriter,
    is_ended,
    read_log,
    repair_log,
)
from anycontact.common.recording.protobuf import (
    RAW_IMAGE_DESCRIPTOR,
    RawImage,
    decode_raw_image,
    encode_raw_image,
    iter_fields,
)


class Sample(msgspec.Struct):
    seq: int
    t_ns: int
    q: list[float]


SCHEMA = schema_json(Sample)


def _write(path, n, compression="zstd", close=True, **kw):
    w = McapLogWriter(path, compression=compression, **kw)
    ch = w.channel("anycontact/r1/robot/state", "Sample", SCHEMA)
    sent = []
    for i in range(n):
        msg = Sample(seq=i, t_ns=1000 * i, q=[0.1 * i, -1.0 / (i + 1), 1e-300 * i])
        w.write(ch, msgspec.json.encode(msg), log_time_ns=10_000 + i, publish_time_ns=1000 * i, sequence=i)
        sent.append(msg)
    if close:
        w.close()
    return w, sent


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_round_trip_is_exact_and_standard_readers_agree(tmp_path, compression):
    path = tmp_path / "run.mcap"
    w = McapLogWriter(path, compression=compression, chunk_size=4096)
    ch = w.channel("anycontact/r1/robot/state", "Sample", SCHEMA)
    pb = w.channel("anycontact/r1/camera/depth", "foxglove.RawImage", RAW_IMAGE_DESCRIPTOR,
                   schema_encoding="protobuf", message_encoding="protobuf")
    w.add_metadata("run", {"robot": "r1"})
    w.add_attachment("robot.urdf", "application/xml", b"<robot name='r'/>", log_time_ns=5)
    sent = []
    for i in range(500):
        msg = Sample(seq=i, t_ns=1000 * i, q=[0.1 * i, -1.0 / (i + 1), 1e-300 * i])
        w.write(ch, msgspec.json.encode(msg), log_time_ns=10_000 + i, publish_time_ns=1000 * i, sequence=i)
        sent.append(msg)
        if i % 50 == 0:
            w.write(pb, encode_raw_image(RawImage(width=2, height=1, encoding="16UC1", step=4, data=b"\x01\x02\x03\x04",
                                                  seq=i)), 10_000 + i, 0, i // 50)
    w.close()

    contents = LogContents()
    got = [r for r in read_log(path, contents) if r.topic.endswith("state")]
    assert contents.complete and contents.ended and not contents.truncated_reason
    assert contents.chunks > 1  # small chunk size: really chunked
    assert contents.metadata["run"] == {"robot": "r1"}
    assert contents.attachments == {"robot.urdf": b"<robot name='r'/>"}
    assert [msgspec.json.decode(m.data, type=Sample) for m in got] == sent  # floats bit-exact
    assert [m.sequence for m in got] == list(range(500))
    assert got[0].topic == "anycontact/r1/robot/state" and got[0].schema_name == "Sample" and got[0].encoding == "json"

    # The standard seeking reader (what Foxglove-like tools use) sees the same file through its summary.
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 510
        assert summary.statistics.channel_message_counts == {ch: 500, pb: 10}
        assert summary.statistics.chunk_count == len(summary.chunk_indexes) == contents.chunks
        assert summary.statistics.message_start_time == 10_000 and summary.statistics.message_end_time == 10_499
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas["Sample"].encoding == "jsonschema" and json.loads(schemas["Sample"].data)["title"] == "Sample"
        assert schemas["foxglove.RawImage"].encoding == "protobuf"
        assert {c.topic: c.message_encoding for c in summary.channels.values()} == {
            "anycontact/r1/robot/state": "json", "anycontact/r1/camera/depth": "protobuf"}
        msgs = list(reader.iter_messages(topics=["anycontact/r1/robot/state"]))
        assert [m.sequence for _, _, m in msgs] == list(range(500))
        assert [m.name for m in reader.iter_metadata()] == ["run"]
        assert [a.name for a in reader.iter_attachments()] == ["robot.urdf"]
        back = list(reader.iter_messages(log_time_order=True, reverse=True))
        assert len(back) == 510 and back[0][2].log_time == 10_499
    with open(path, "rb") as f:  # and the non-seeking reader, checking the attachment CRC on the way
        assert sum(1 for _ in NonSeekingReader(f, validate_crcs=True).iter_messages()) == 510


def test_message_and_summary_indexes_point_at_what_they_index(tmp_path):
    """An independent walk over the indexes: every message index entry is a message with that log
    time on that channel, every chunk index spans its chunk, every summary offset its group."""
    path = tmp_path / "idx.mcap"
    w = McapLogWriter(path, chunk_size=3000)
    chans = [w.channel(f"t/{k}", "Sample", SCHEMA) for k in range(3)]
    for i in range(600):
        w.write(chans[i % 3], msgspec.json.encode(Sample(seq=i, t_ns=i, q=[i])), 1_000 + i, 0, i)
    w.close()
    blob = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    checked = 0
    for ci in summary.chunk_indexes:
        opcode, length = struct.unpack_from("<BQ", blob, ci.chunk_start_offset)
        assert opcode == 0x06 and 9 + length == ci.chunk_length
        stream = io.BytesIO(b"\x89MCAP0\r\n" + blob[ci.chunk_start_offset:])
        chunk = next(StreamReader(stream, emit_chunks=True).records)
        records = zstandard.decompress(chunk.data, chunk.uncompressed_size)
        for channel_id, offset in ci.message_index_offsets.items():
            op, _ = struct.unpack_from("<BQ", blob, offset)
            assert op == OP_MESSAGE_INDEX
            (ch,) = struct.unpack_from("<H", blob, offset + 9)
            (n_bytes,) = struct.unpack_from("<I", blob, offset + 11)
            entries = struct.unpack_from(f"<{n_bytes // 8}Q", blob, offset + 15)
            assert ch == channel_id
            for log_time, rec_off in zip(entries[::2], entries[1::2], strict=True):
                op, _, mch, seq, lt = struct.unpack_from("<BQHIQ", records, rec_off)
                assert (op, mch, lt) == (0x05, channel_id, log_time) and lt == 1_000 + seq
                assert ci.message_start_time <= lt <= ci.message_end_time
                checked += 1
    assert checked == 600
    summary_start, summary_offset_start = struct.unpack_from("<QQ", blob, len(blob) - 8 - 29 + 9)
    pos, groups = summary_offset_start, {}
    while blob[pos] == 0x0E:  # summary offset records up to the footer
        opcode, start, length = struct.unpack_from("<BQQ", blob, pos + 9)
        assert summary_start <= start < summary_offset_start and blob[start] == opcode
        end, n = start, 0
        while end < start + length:  # the group is exactly records of that opcode
            assert blob[end] == opcode
            end += 9 + struct.unpack_from("<Q", blob, end + 1)[0]
            n += 1
        assert end == start + length
        groups[opcode] = n
        pos += 9 + 17
    assert blob[pos] == 0x02  # the footer
    assert groups == {0x03: 1, 0x04: 3, 0x0B: 1, 0x08: len(summary.chunk_indexes)}


def test_file_is_a_valid_mcap_after_every_chunk(tmp_path):
    """While the writer is still open, the standard reader opens the file (no summary: it reads it
    sequentially) and finds every message of every chunk written so far."""
    path = tmp_path / "open.mcap"
    w = McapLogWriter(path, chunk_size=2048, flush_interval_s=3600)
    ch = w.channel("t", "Sample", SCHEMA)
    assert is_ended(path)  # even before the first message
    with open(path, "rb") as f:
        assert list(make_reader(f).iter_messages()) == []
    for i in range(400):
        w.write(ch, msgspec.json.encode(Sample(seq=i, t_ns=i, q=[])), 10 + i, 0, i)
        if i % 37 == 0:
            in_chunks = i + 1 - w.open_messages  # what the closed chunks hold
            with open(path, "rb") as f:
                seqs = [m.sequence for _, _, m in make_reader(f).iter_messages()]
            assert seqs == list(range(in_chunks)) and is_ended(path)
    w.close()
    assert is_ended(path)


def test_file_cut_anywhere_reads_up_to_the_last_whole_chunk(tmp_path):
    path = tmp_path / "run.mcap"
    _, sent = _write(path, 2000, chunk_size=8192)
    blob = path.read_bytes()
    assert len(list(read_log(path))) == 2000
    previous = 0
    for cut in range(64, len(blob), max(1, len(blob) // 41)):
        cut_path = tmp_path / "cut.mcap"
        cut_path.write_bytes(blob[:cut])
        contents = LogContents()
        got = list(read_log(cut_path, contents))
        assert not contents.complete and contents.truncated_reason
        # a prefix of what was written, in order, never a corrupt message
        assert [msgspec.json.decode(m.data, type=Sample) for m in got] == sent[: len(got)]
        assert len(got) >= previous  # more file, never fewer messages
        previous = len(got)
        # and a repair makes it a file the standard reader opens, with the same messages
        r = repair_log(cut_path)
        assert r.repaired and is_ended(cut_path)
        with open(cut_path, "rb") as f:
            assert [m.sequence for _, _, m in make_reader(f).iter_messages()] == [m.sequence for m in got]
    assert previous > 1500  # the last cut misses at most a chunk or so


class _WriteLog:
    """Stands in for ``os`` inside the writer: records every positional write and truncate."""

    def __init__(self) -> None:
        self.ops: list[tuple[str, int, bytes]] = []

    def __getattr__(self, name):
        return getattr(os, name)

    def pwrite(self, fd, data, at):
        self.ops.append(("w", at, bytes(data)))
        return os.pwrite(fd, data, at)

    def pwritev(self, fd, parts, at):
        self.ops.append(("w", at, b"".join(bytes(p) for p in parts)))
        return os.pwritev(fd, parts, at)

    def ftruncate(self, fd, n):
        self.ops.append(("t", n, b""))
        return os.ftruncate(fd, n)


def _apply(img: bytearray, op: tuple[str, int, bytes], upto: int | None = None) -> None:
    kind, at, data = op
    if kind == "t":
        del img[at:]
        return
    data = data if upto is None else data[:upto]
    if len(img) < at + len(data):
        img.extend(bytes(at + len(data) - len(img)))
    img[at:at + len(data)] = data


def _readable_sequences(img: bytes, tmp_path) -> list[int]:
    f = tmp_path / "state.mcap"
    f.write_bytes(img)
    with open(f, "rb") as fh:
        return [m.sequence for _, _, m in make_reader(fh).iter_messages(log_time_order=False)]


def test_a_kill_at_any_point_of_a_bulk_write_leaves_a_valid_file(tmp_path, monkeypatch):
    """Replays the writer's exact writes onto a file image and cuts every bulk write at several
    points (what a kill inside it leaves): the standard reader opens every such image, and sees
    either the messages before that write or, once the closing 9-byte write is done, after it.
    Growth of the file (a small reserve forces it) and the closing summary are covered too."""
    from anycontact.common.recording import mcap_log

    log = _WriteLog()
    monkeypatch.setattr(mcap_log, "os", log)
    path = tmp_path / "ops.mcap"
    w = McapLogWriter(path, chunk_size=2000, flush_interval_s=3600, reserve_bytes=6000)
    ch = w.channel("t", "Sample", SCHEMA)
    flushed = [0]
    for i in range(120):
        w.write(ch, msgspec.json.encode(Sample(seq=i, t_ns=i, q=[0.5] * (i % 9))), 100 + i, 0, i)
        if w.chunks_written and not w.open_messages:
            flushed.append(i + 1)
    w.add_metadata("run", {"robot": "r"})
    w.close()
    assert len(flushed) > 3 and any(len(d) == 50 for k, _, d in log.ops if k == "w")  # chunks, and growth
    img = bytearray()
    _apply(img, log.ops[0])
    _apply(img, log.ops[1])  # the file as created: magic, header, padding, provisional end
    seen: set[int] = set()
    for op in log.ops[2:]:
        before = _readable_sequences(bytes(img), tmp_path)
        assert before == list(range(len(before)))
        seen.add(len(before))
        kind, _, data = op
        if kind == "w" and len(data) > 50:  # a bulk write: a kill may cut it anywhere
            for cut in (1, 9, len(data) // 2, len(data) - 1):
                torn = bytearray(img)
                _apply(torn, op, cut)
                assert _readable_sequences(bytes(torn), tmp_path) == before, (len(data), cut)
        _apply(img, op)
    assert bytes(img) == path.read_bytes()  # the replayed image is the real file
    assert seen >= set(flushed)  # every chunk boundary was a readable state
    assert _readable_sequences(bytes(img), tmp_path) == list(range(120))


def test_cut_files_are_repaired_and_a_good_file_left_alone(tmp_path):
    """What only a kill inside a 50-byte end write (or a copy cut short) can leave: no valid end.
    The repair keeps every whole record and ends the file; a file that ends properly is untouched."""
    path = tmp_path / "open.mcap"
    w, _ = _write(path, 300, close=False, chunk_size=4096, flush_interval_s=3600)
    w.flush()
    n_in_file = len(list(read_log(path)))
    blob = path.read_bytes()
    for cut in (len(blob) - 30, len(blob) // 2, 200):
        torn = tmp_path / f"torn-{cut}.mcap"
        torn.write_bytes(blob[:cut] + b"\x5a" * 7)
        assert not is_ended(torn)
        with pytest.raises(Exception), open(torn, "rb") as f:  # noqa: B017 - any error of the standard reader
            list(make_reader(f).iter_messages())
        r = repair_log(torn)
        assert r.repaired and is_ended(torn)
        with open(torn, "rb") as f:
            seqs = [m.sequence for _, _, m in make_reader(f).iter_messages()]
        assert seqs == list(range(len(seqs))) and len(seqs) <= n_in_file
        if cut == len(blob) - 30:
            assert len(seqs) == n_in_file  # cut in the end: nothing of the data lost
    assert not repair_log(path).repaired  # the open file ends properly: nothing to do
    w.close()
    closed = path.read_bytes()
    assert not repair_log(path).repaired and path.read_bytes() == closed
    with pytest.raises(ValueError, match="not an MCAP"):
        (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all, really")
        repair_log(tmp_path / "junk.mcap")


def test_an_existing_file_is_never_overwritten(tmp_path):
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        McapLogWriter(path)
    assert path.read_bytes() == b"precious"


# a writer process and a 0.4 s bound on what its kill loses: an integration test (3.11's run, on a
# machine it has to itself), not one of every Python's unit tests
@pytest.mark.integration
def test_killed_writer_leaves_a_standard_file_missing_at_most_the_flush_interval(tmp_path):
    """A writer process killed with SIGKILL: ``make_reader`` opens the file and finds everything
    but the last flush interval (0.2 s), judged by the messages' own wall-clock stamps."""
    path = tmp_path / "killed.mcap"
    progress = tmp_path / "progress"
    code = textwrap.dedent(
        f"""
        import time, msgspec
        from anycontact.common.recording.mcap_log import McapLogWriter
        w = McapLogWriter({str(path)!r}, chunk_size=1 << 30, flush_interval_s=0.2)
        ch = w.channel("t", "Sample", b'{{"type": "object"}}')
        i = 0
        while True:
            w.write(ch, msgspec.json.encode({{"seq": i}}), time.time_ns(), 0, i)
            if i % 100 == 0:
                open({str(progress)!r}, "w").write(str(i))
            i += 1
            time.sleep(0.0005)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=os.getcwd())
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if progress.exists() and int(progress.read_text() or 0) >= 1500:
                break
            time.sleep(0.05)
        t_kill = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert is_ended(path)
    with open(path, "rb") as f:
        msgs = [m for _, _, m in make_reader(f).iter_messages()]
    assert [m.sequence for m in msgs] == list(range(len(msgs)))  # contiguous prefix
    assert len(msgs) >= 1000
    lost_s = (t_kill - msgs[-1].log_time) / 1e9
    # the open chunk is at most 0.2 s old; 0.2 s of margin for a loaded machine's scheduling
    assert 0 <= lost_s < 0.4, lost_s


def test_protobuf_depth_round_trips_every_field_and_rejects_garbage():
    img = RawImage(timestamp_ns=1_765_950_000_123_456_789, frame_id="camera_depth_optical", width=3, height=2,
                   encoding="16UC1", step=6, data=bytes(range(12)), source="kinect-sim/gl", seq=2**40,
                   stamp_ns=123_456_789_012, fx=525.0, fy=-0.0, cx=1e-300, cy=319.5,
                   T_world_camera=[float(i) / 7 for i in range(16)], v=1)
    assert decode_raw_image(encode_raw_image(img)) == img
    for bad in (b"\x0a\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff", b"\x32\x10abc", b"\x07", b"\x00\x01"):
        with pytest.raises(ValueError):
            decode_raw_image(bad)


def test_depth_bytes_and_schema_match_foxglove_sdk():
    """Our RawImage bytes equal foxglove-sdk's encoder's, and our descriptor declares Foxglove's
    fields 1-7 with the same names, numbers and types (plus the anycontact fields from 100)."""
    messages = pytest.importorskip("foxglove.messages")
    ours = encode_raw_image(RawImage(timestamp_ns=5_000_000_007, frame_id="cam", width=640, height=480,
                                     encoding="16UC1", step=1280, data=b"\x01\x02" * 50))
    sdk = messages.RawImage(timestamp=messages.Timestamp(sec=5, nsec=7), frame_id="cam", width=640, height=480,
                            encoding="16UC1", step=1280, data=b"\x01\x02" * 50).encode()
    assert ours == sdk

    def fields_of(descriptor: bytes, message: str) -> dict[int, tuple[str, int, str]]:
        out = {}
        for n1, _, file in iter_fields(descriptor):
            assert n1 == 1
            for n2, _, msg in iter_fields(file):
                if n2 != 4:
                    continue
                parts = list(iter_fields(msg))
                if bytes(parts[0][2]).decode() != message:
                    continue
                for n3, _, fld in parts[1:]:
                    if n3 == 2:
                        f = {n: v for n, _, v in iter_fields(fld)}
                        out[f[3]] = (bytes(f[1]).decode(), f[5], bytes(f.get(6, b"")).decode())
        return out

    theirs = fields_of(messages.RawImage.get_schema().data, "RawImage")
    mine = fields_of(RAW_IMAGE_DESCRIPTOR, "RawImage")
    assert {k: v for k, v in mine.items() if k < 100} == theirs
    assert fields_of(RAW_IMAGE_DESCRIPTOR, "Timestamp") == fields_of(messages.RawImage.get_schema().data, "Timestamp")
    assert {v[0] for k, v in mine.items() if k >= 100} >= {"anycontact_seq", "anycontact_stamp_ns",
                                                            "anycontact_T_world_camera"}


class Inner(msgspec.Struct):
    x: float


class Outer(msgspec.Struct):
    a: Inner
    b: list[Inner]


def test_schema_is_self_contained():
    s = schema_dict(Outer)
    text = json.dumps(s)
    assert "$ref" not in text and "$defs" not in text
    assert s["title"] == "Outer" and s["properties"]["a"]["properties"]["x"]["type"] == "number"
    assert s["properties"]["b"]["items"]["required"] == ["x"]


def test_gap_tracker_counts_missing_reordered_and_restarts():
    g = GapTracker(restart_window=100)
    for s in [5, 6, 7, 10, 11, 11, 9, 12]:
        g.observe("a", s)
    a = g.streams["a"]
    assert a.missing == 2 and a.gaps == 1 and a.examples == [(8, 2)]
    assert a.reordered == 2  # duplicate 11 and late 9
    assert a.restarts == 0 and a.last_seq == 12
    g2 = GapTracker(restart_window=100)
    for s in [*range(1000, 1010), *range(0, 5)]:
        g2.observe("b", s)
    assert g2.streams["b"].restarts == 1 and g2.streams["b"].missing == 0
    assert g2.total_missing == 0


def test_bulk_channels_fill_chunks_of_their_own_and_read_back_in_time_order(tmp_path):
    """A bulk channel (depth images) gets chunks apart from the small channels, written in pairs
    over the same span; read_log merges each pair by log time (ties in file order), the indexed
    reader finds every message, and a file cut inside the second chunk of a pair still yields
    the whole first one."""
    path = tmp_path / "bulk.mcap"
    w = McapLogWriter(path, chunk_size=20_000, flush_interval_s=3600)
    small = w.channel("anycontact/r1/robot/state", "Sample", SCHEMA)
    big = w.channel("anycontact/r1/camera/depth", "Img", b"", schema_encoding="", message_encoding="raw",
                    bulk=True)
    sent = []
    for i in range(300):
        t = 1_000 + 10 * (i // 2)  # pairs of equal log times
        if i % 10 == 5:
            w.write(big, bytes([i % 251]) * 3000, t, t, i)
            sent.append(("depth", t, i))
        else:
            w.write(small, msgspec.json.encode(Sample(seq=i, t_ns=t, q=[0.1 * i])), t, t, i)
            sent.append(("state", t, i))
    w.close()
    got = [(r.topic.rsplit("/", 1)[-1], r.log_time_ns, r.sequence) for r in read_log(path)]
    assert got == sent  # time order, and messages of equal time in the order they were written
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        indexed = [(c.topic.rsplit("/", 1)[-1], m.log_time, m.sequence)
                   for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
    assert sorted(indexed) == sorted(sent)
    by_chunk = [set(ci.message_index_offsets) for ci in summary.chunk_indexes]
    assert {small} in by_chunk and {big} in by_chunk and all(len(c) == 1 for c in by_chunk)  # never mixed
    # cut the file inside the last bulk chunk: everything before it still comes out, in time order
    last = max(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:last.chunk_start_offset + last.chunk_length // 2])
    contents = LogContents()
    partial = [(r.topic.rsplit("/", 1)[-1], r.log_time_ns, r.sequence) for r in read_log(cut, contents)]
    assert contents.truncated_reason and partial == [s for s in sent if s in set(partial)]
    assert len(partial) >= len(sent) - sum(1 for s in sent if s[0] == "depth") and partial == sorted(
        partial, key=lambda s: s[1])
