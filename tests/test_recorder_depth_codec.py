"""The rank-delta depth encoding (``rank-delta8``) is lossless on every image, rejects malformed data
with a clear error, and a recording made with it reads back to the exact depth frames (replay and
plot read through ``decode_record``), while a raw (16UC1) recording still reads as before."""

from __future__ import annotations

import numpy as np
import pytest

from anycontact.common import messages as m
from anycontact.common import topics as tp
from anycontact.common.recording import depth_codec
from anycontact.common.recording.mcap_log import McapLogWriter, read_log
from anycontact.common.recording.protobuf import decode_raw_image
from anycontact.common.recording.streams import AnycontactStreams, decode_record, make_spec
from anycontact.recording.loadgen import kinect_like_frames
from anycontact.services.recorder.core import Recorder


def _roundtrip(img: np.ndarray) -> bytes:
    raw = img.astype("<u2").tobytes()
    data = bytes(depth_codec.RankDeltaEncoder().encode(raw, img.shape[1]))
    assert depth_codec.decode(data, img.shape[1], img.shape[0]) == raw
    return data


def test_lossless_on_kinect_like_frames_and_smaller_than_raw() -> None:
    import zstandard

    w, h = 160, 120
    for raw in kinect_like_frames(w, h, n=3, seed=4):
        img = np.frombuffer(raw, "<u2").reshape(h, w)
        data = _roundtrip(img)
        z = zstandard.ZstdCompressor(level=1)
        # what the encoding is for: much less after zstd than the raw pixels (measured 57 vs 76 kB at 640x480)
        assert len(z.compress(data)) < 0.9 * len(z.compress(raw))


@pytest.mark.parametrize("case", ["random16", "zeros", "one_row", "one_column", "edges", "max"])
def test_lossless_on_adversarial_images(case: str) -> None:
    rng = np.random.default_rng(7)
    img = {
        "random16": lambda: rng.integers(0, 65536, (37, 53)),  # every pixel an escape, a large palette
        "zeros": lambda: np.zeros((9, 11)),
        "one_row": lambda: rng.integers(800, 4000, (1, 300)),
        "one_column": lambda: rng.integers(0, 3, (300, 1)) * 1000,
        "edges": lambda: np.where(rng.random((40, 40)) < 0.5, 0, rng.integers(800, 4000, (40, 40))),
        "max": lambda: np.full((5, 7), 65535),
    }[case]()
    data = _roundtrip(img)
    if case == "random16":  # the escapes really are used (~87 % of random ranks differ by more than 127)
        _, n, e = depth_codec._HEAD.unpack_from(data)
        assert e > 0.7 * img.size and n > 1000


def test_malformed_data_is_a_clear_error() -> None:
    img = np.array([[0, 800, 801, 4000], [4000, 0, 0, 802]])
    data = _roundtrip(img)
    with pytest.raises(ValueError, match="magic"):
        depth_codec.decode(b"XXXX" + data[4:], 4, 2)
    with pytest.raises(ValueError, match="do not hold"):
        depth_codec.decode(data[:-1], 4, 2)
    with pytest.raises(ValueError, match="do not hold"):
        depth_codec.decode(data, 5, 2)
    bad = bytearray(data)
    bad[-1] = 100  # the last difference points past the palette
    with pytest.raises(ValueError, match="do not match"):
        depth_codec.decode(bytes(bad), 4, 2)
    with pytest.raises(ValueError, match="whole number of rows"):
        depth_codec.RankDeltaEncoder().encode(img.astype("<u2").tobytes()[:-2], 4)


def _frames(n: int, w: int = 64, h: int = 48) -> list[m.DepthFrame]:
    return [m.DepthFrame(source="kinect-sim", seq=i, stamp=10**9 + i * 33_333_333, width=w, height=h, depth=raw,
                         fx=60.0, fy=60.0, cx=32.0, cy=24.0)
            for i, raw in enumerate(kinect_like_frames(w, h, n=n, seed=1))]


@pytest.mark.parametrize("encoding", ["raw", "rank-delta8"])
def test_recording_reads_back_the_exact_frames(tmp_path, encoding: str) -> None:
    topics = tp.Topics("codec-test")
    path = tmp_path / "rec.mcap"
    rec = Recorder(McapLogWriter(path, bulk_zstd_level=1 if encoding != "raw" else None),
                   AnycontactStreams(depth_encoding=encoding))
    rec.start()
    frames = _frames(5)
    for i, f in enumerate(frames):
        rec.on_sample(topics.depth(), m.encode(f), recv_ns=10**9 + i)
    report = rec.stop()
    assert report["written"] == 5 and report["malformed"] == 0
    got = [x for x in read_log(path) if x.topic == topics.depth()]
    assert len(got) == 5
    for f, x in zip(frames, got, strict=True):
        img = decode_raw_image(x.data)
        assert img.encoding == ("16UC1" if encoding == "raw" else depth_codec.ENCODING)
        back = decode_record(x.schema_name, x.data, x.encoding)
        assert back.depth == f.depth and back.seq == f.seq and back.stamp == f.stamp and back.fx == f.fx


def test_unknown_depth_encoding_is_refused() -> None:
    with pytest.raises(ValueError, match="depth_encoding"):
        AnycontactStreams(depth_encoding="png")
    with pytest.raises(ValueError, match="depth_encoding"):
        make_spec("depth", depth_encoding="lz")


def test_compile_builds_the_codec_cache() -> None:
    """``anycontact compile`` warms the codec, so ``anycontact up`` never finds its cache missing."""
    from anycontact.compile import missing_caches

    depth_codec.warm_up()
    assert not [f for f in missing_caches() if f.endswith("depth_codec_kernels.py")]
