"""The recorder's and the viewer's profile tables are typed: defaults as documented, and every bad
value stops the launch with the file, table and key named (never a silent default)."""

from __future__ import annotations

import pytest

from anycontact.common.config import ConfigError, convert_config
from anycontact.services.recorder.config import STREAMS, RecorderConfig
from anycontact.services.viewer.config import ViewerConfig

WHERE = "deploy/profiles/sim.toml [services.recorder.config]"


def test_defaults_and_a_full_table():
    d = convert_config(RecorderConfig, {}, WHERE)
    assert (d.compression, d.flush_interval_s, d.derived, d.streams, d.points_stride) == ("zstd", 0.2, True, None, 8)
    c = convert_config(RecorderConfig, {"compression": "lz4", "flush_interval_s": 0.1, "streams": ["state", "depth"],
                                        "derived": False, "scene_hz": 0, "points_stride": 4}, WHERE)
    assert c.streams == ["state", "depth"] and c.compression == "lz4" and not c.derived
    from anycontact.common.recording.streams import STREAM_TYPES

    assert set(STREAMS) == set(STREAM_TYPES)  # every recordable stream can be chosen, no other


@pytest.mark.parametrize("raw, key", [
    ({"streams": ["state", "nope"]}, "streams[1]"),
    ({"compression": "gzip"}, "compression"),
    ({"flush_interval_s": 0}, "flush_interval_s"),
    ({"flush_interval_s": 60}, "flush_interval_s"),
    ({"derived": "false"}, "derived"),
    ({"points_stride": 0}, "points_stride"),
    ({"tf_hz": -1}, "tf_hz"),
    ({"scene_hz": "20"}, "scene_hz"),
    ({"flush_intervall_s": 0.2}, "flush_intervall_s"),
])
def test_bad_values_are_refused_naming_the_key(raw, key):
    with pytest.raises(ConfigError) as exc:
        convert_config(RecorderConfig, raw, WHERE)
    assert str(exc.value).startswith(WHERE) and key in str(exc.value)


def test_viewer_table():
    assert convert_config(ViewerConfig, {}, "v").port == 8765
    for raw in ({"port": 70000}, {"image_hz": 0}, {"host": 1}):
        with pytest.raises(ConfigError):
            convert_config(ViewerConfig, raw, "v")


def test_an_existing_file_is_never_overwritten_and_stop_still_reports(tmp_path):
    """Starting on an existing recording fails with the path named; stop() after that failed start
    reports (it used to raise AttributeError and hide the cause); the old file is untouched."""
    from anycontact.services.recorder.service import RecorderService

    path = tmp_path / "recording.mcap"
    path.write_bytes(b"an earlier run")
    svc = RecorderService(None, "rec-exists", path, publish_status=False)
    with pytest.raises(FileExistsError, match="never overwritten"):
        svc.start()
    report = svc.stop(1.0)
    assert report["written"] == 0 and report["file"] == ""
    assert path.read_bytes() == b"an earlier run"
