"""Recorder and replay over real Zenoh sessions between real processes, at the real rates.

Publishers are ``anycontact.recording.loadgen`` processes (real anycontact.common.messages, the fabric's QoS):
robot (state, timing, ground truth 200 Hz), control (estimate, command 200 Hz) and camera
(640x480 depth + contacts 30 Hz) in three processes, like the sim profile's services.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from datetime import datetime
from pathlib import Path
from typing import Any

import pytest
from repo import REPO_ROOT

from anycontact.common.recording.mcap_log import LogContents, read_log
from anycontact.common.recording.streams import decode_record

pytestmark = pytest.mark.integration


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    def __init__(self) -> None:
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str) -> subprocess.Popen:
        env = dict(os.environ)
        p = subprocess.Popen([sys.executable, "-m", *args], cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        self.procs.append(p)
        return p

    def kill_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
            with contextlib.suppress(Exception):
                p.communicate(timeout=10)


@pytest.fixture()
def procs():
    pr = Procs()
    try:
        yield pr
    finally:
        pr.kill_all()


def wait_listening(port: int, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on {port}")


def start_recorder(procs: Procs, robot: str, out: Path, port: int, *extra: str) -> subprocess.Popen:
    p = procs.start("anycontact.services.recorder", "--robot", robot, "--listen", f"tcp/127.0.0.1:{port}",
                    "--out", str(out),
                    "--report-json", str(out.with_suffix(".report.json")), *extra)
    wait_listening(port)
    return p


def start_hub(procs: Procs, port: int) -> subprocess.Popen:
    """A Zenoh router on ``port``, like the launcher's hub: services connect to it, not to each other."""
    code = ("from anycontact.common.zenoh_session import ZenohSession, ZenohSettings\n"
            f"with ZenohSession(ZenohSettings(mode='router', listen=['tcp/127.0.0.1:{port}'])) as zs:\n"
            "    zs.stop.wait(600)\n")
    env = dict(os.environ)
    p = subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    procs.procs.append(p)
    wait_listening(port)
    return p


def run_loadgen(procs: Procs, robot: str, port: int, duration: float,
                groups=("robot", "control", "camera"), qos: str = "block") -> dict[str, int]:
    """Run one loadgen process per group; what each sent. ``qos="block"`` (default): publishers
    never drop, so a missing message can only be the recorder's fault; ``"fabric"``: the real QoS."""
    gens = [procs.start("anycontact.recording.loadgen", "--robot", robot, "--connect", f"tcp/127.0.0.1:{port}",
                        "--duration", str(duration), "--groups", g, "--qos", qos) for g in groups]
    sent: dict[str, int] = {}
    for g in gens:
        out, err = g.communicate(timeout=duration + 60)
        assert g.returncode == 0, err
        sent.update(json.loads(out.strip().splitlines()[-1])["sent"])
    return sent


def stop(p: subprocess.Popen) -> tuple[int, str]:
    """SIGINT the recorder; its exit code (0 = lossless) and its report text (shown on failure)."""
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    return p.returncode, out + err


def new_robot() -> str:
    """A robot name no other test run uses, so that parallel runs never hear each other."""
    return f"rec-{uuid.uuid4().hex[:8]}"


def record_loadgen(procs: Procs, out: Path, duration: float, settle_s: float = 0.5,
                   **loadgen: Any) -> tuple[str, dict[str, int], int, str]:
    """Record ``duration`` [s] of :func:`run_loadgen` (``loadgen``: its options) into ``out`` under a
    new robot name on a port of its own, give the last messages ``settle_s`` [s], stop the recorder.
    Returns the robot name, what was sent per key, and the recorder's exit code and report text."""
    robot, port = new_robot(), free_port()
    rec = start_recorder(procs, robot, out, port)
    sent = run_loadgen(procs, robot, port, duration=duration, **loadgen)
    time.sleep(settle_s)
    rc, text = stop(rec)
    return robot, sent, rc, text


def by_topic(path: Path) -> tuple[dict[str, list], LogContents]:
    contents = LogContents()
    topics: dict[str, list] = {}
    for msg in read_log(path, contents):
        topics.setdefault(msg.topic, []).append(msg)
    return topics, contents


def check_lossless(path: Path, sent: dict[str, int]) -> None:
    report = json.loads(path.with_suffix(".report.json").read_text())
    assert report["missing"] == 0 and report["dropped_overflow"] == 0 and report["malformed"] == 0, report
    topics, contents = by_topic(path)
    assert contents.complete
    for key, n in sent.items():
        seqs = [m.sequence for m in topics[key]]
        assert seqs == list(range(n)), f"{key}: {len(seqs)} of {n}, first gaps at " + str(
            [s for a, s in itertools.pairwise(seqs) if s != a + 1][:5])


def test_records_every_stream_at_full_rate_with_no_gap(tmp_path, procs):
    out = tmp_path / "run.mcap"
    robot, sent, rc, text = record_loadgen(procs, out, duration=4.0)
    assert rc == 0, text
    assert sent[f"anycontact/{robot}/robot/state"] == 800 and sent[f"anycontact/{robot}/camera/depth"] == 120
    check_lossless(out, sent)
    assert "missing 0" in text


def test_kill_9_leaves_a_standard_file_and_the_restarted_recorder_records_again_at_once(tmp_path, procs):
    """Crash safety: after ``kill -9`` of the recorder under full load, the standard ``mcap``
    reader opens its file as it is (no repair needed), holding every message up to at most the
    last flush interval (0.2 s) before the kill; a recorder started at once on the same directory
    records again within a fraction of a second (a new segment) and ends a segment left cut (here
    simulated: a torn chunk appended to the killed file) in the background."""
    from mcap.reader import make_reader

    from anycontact.common.recording.mcap_log import is_ended
    from anycontact.common.recording.streams import decode_record

    robot, hub = new_robot(), free_port()
    first, second = tmp_path / f"{robot}-1.mcap", tmp_path / f"{robot}-2.mcap"
    start_hub(procs, hub)

    def recorder(out: Path) -> subprocess.Popen:
        return procs.start("anycontact.services.recorder", "--robot", robot, "--connect", f"tcp/127.0.0.1:{hub}",
                           "--out", str(out))

    rec = recorder(first)
    gen = procs.start("anycontact.recording.loadgen", "--robot", robot, "--connect", f"tcp/127.0.0.1:{hub}",
                      "--duration", "40", "--qos", "block", "--wait", "any")
    def n_recorded(path: Path) -> int:
        with contextlib.suppress(Exception), open(path, "rb") as f:
            return sum(1 for _ in make_reader(f).iter_messages(log_time_order=False))
        return 0

    # ~2 s of data: counted every 0.5 s (each count parses the growing file, CPU the writer needs)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and n_recorded(first) < 3000:
        time.sleep(0.5)
    t_kill = time.time_ns()
    rec.send_signal(signal.SIGKILL)
    rec.wait(timeout=10)

    # as it is: the standard reader opens it and reads a contiguous prefix
    assert is_ended(first)
    with open(first, "rb") as f:
        msgs = [(ch.topic, sch, m) for sch, ch, m in make_reader(f).iter_messages(log_time_order=False)]
    topics: dict[str, list] = {}
    for topic, sch, m in msgs:
        topics.setdefault(topic, []).append((sch, m))
    state = [m.sequence for _, m in topics[f"anycontact/{robot}/robot/state"]]
    depth = topics[f"anycontact/{robot}/camera/depth"]
    assert state == list(range(len(state))) and [m.sequence for _, m in depth] == list(range(len(depth)))
    assert len(msgs) >= 3000 and len(state) > 400 and len(depth) > 60, "recorder wrote too little"
    sch, last = depth[-1]
    assert len(decode_record(sch.name, last.data, "protobuf").depth) == 640 * 480 * 2
    lost_s = (t_kill - max(m.log_time for _, _, m in msgs)) / 1e9
    # the 0.2 s flush interval plus what the writer had not yet taken from its queue: ~0.11 s on a
    # quiet host, up to ~0.7 s at load 4-5 on 2 cores; a writer that flushes only on close leaves
    # nothing readable (asserted above), one that flushes per 4 MB chunk loses > 1 s of depth
    assert 0 <= lost_s < 1.0, lost_s

    # a torn chunk write (what a kill inside the write itself leaves): cut, until the restart repairs it
    with open(first, "ab") as f:
        f.write(b"\x06" + (10**6).to_bytes(8, "little") + b"\x00" * 1000)
    assert not is_ended(first)
    t_restart = time.time_ns()
    rec2 = recorder(second)
    deadline = time.monotonic() + 20
    first_new = None
    while time.monotonic() < deadline and first_new is None:
        time.sleep(0.05)
        with contextlib.suppress(Exception), open(second, "rb") as f:
            first_new = next((m for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
                              if ch.topic.endswith("/robot/state")), None)
    assert first_new is not None, "the restarted recorder recorded nothing"
    restart_s = (first_new.log_time - t_restart) / 1e9
    print(f"lost before the kill: {lost_s:.3f} s; restart to the first recorded state: {restart_s:.3f} s")
    # process start to the first recorded state: ~0.15-0.2 s on this host (~1 s when the recorder loaded
    # its encoders before it subscribed), up to ~0.9 s under load; the order is checked below, strictly
    assert 0 < restart_s < 2.0, restart_s
    assert first_new.sequence > state[-1]  # a new segment, after the old one
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not is_ended(first):
        time.sleep(0.05)
    assert is_ended(first)  # repaired by the restarted recorder
    with open(first, "rb") as f:
        assert sum(1 for _ in make_reader(f).iter_messages()) == len(msgs)
    gen.kill()
    stop(rec2)
    # it subscribed before it loaded its encoders: the first state arrived before the file was opened
    # (the run metadata's start is stamped after the encoders are imported), however slow the host
    contents = LogContents()
    for _ in read_log(second, contents):
        pass
    opened_ns = datetime.fromisoformat(contents.metadata["run"]["started_utc"]).timestamp() * 1e9
    assert first_new.log_time < opened_ns, (first_new.log_time - opened_ns) / 1e9


def test_replay_reproduces_the_recording_exactly_and_keeps_pace(tmp_path, procs):
    first = tmp_path / "first.mcap"
    robot, sent, rc, text = record_loadgen(procs, first, duration=3.0)
    assert rc == 0, text
    check_lossless(first, sent)

    # fast replay (speed 0, BLOCK) of everything into a second recorder under another robot name
    robot2, port2, second = new_robot(), free_port(), tmp_path / "second.mcap"
    rec2 = start_recorder(procs, robot2, second, port2)
    rp = procs.start("anycontact.recording.replay", str(first), "--robot", robot2, "--connect",
                     f"tcp/127.0.0.1:{port2}", "--speed", "0", "--wait-for", "state")
    out, err = rp.communicate(timeout=120)
    assert rp.returncode == 0, err
    time.sleep(0.5)
    assert stop(rec2)[0] == 0
    a, _ = by_topic(first)
    b, _ = by_topic(second)
    for key, msgs in a.items():
        if "/recorder/" in key:  # the recorder's own status and derived channels
            continue
        key2 = key.replace(f"/{robot}/", f"/{robot2}/")
        if msgs[0].encoding == "json":
            assert [m.data for m in b[key2]] == [m.data for m in msgs], key  # byte-identical JSON
        else:  # depth: the same frames (the RawImage's wall-clock timestamp is each recorder's own)
            assert [decode_record(m.schema_name, m.data, m.encoding) for m in b[key2]] == [
                decode_record(m.schema_name, m.data, m.encoding) for m in msgs], key

    # paced replay of the state stream only: takes the recorded time span
    robot3, port3, third = new_robot(), free_port(), tmp_path / "third.mcap"
    rec3 = start_recorder(procs, robot3, third, port3)
    rp = procs.start("anycontact.recording.replay", str(first), "--robot", robot3, "--connect",
                     f"tcp/127.0.0.1:{port3}", "--speed", "2", "--only", "robot/state", "--wait-for", "state")
    out, err = rp.communicate(timeout=120)
    assert rp.returncode == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    assert list(report["published"]) == [f"anycontact/{robot3}/robot/state"]
    states = a[f"anycontact/{robot}/robot/state"]
    span = (states[-1].log_time_ns - states[0].log_time_ns) / 1e9
    assert span / 2 - 0.05 < report["duration_s"] < span / 2 + 1.0
    time.sleep(0.5)
    assert stop(rec3)[0] == 0
    c, _ = by_topic(third)
    assert [m.data for m in c[f"anycontact/{robot3}/robot/state"]] == [m.data for m in states]


def test_with_the_fabric_qos_every_lost_message_is_reported(tmp_path, procs):
    """Control streams are DROP at the publisher (a starved publisher loses them for everyone);
    whatever is not in the file must be in the recorder's gap report, stream by stream."""
    out = tmp_path / "fabric.mcap"
    _, sent, rc, _ = record_loadgen(procs, out, duration=3.0, groups=("robot", "control"), qos="fabric")
    report = json.loads(out.with_suffix(".report.json").read_text())
    topics, contents = by_topic(out)
    assert contents.complete
    for key, n in sent.items():
        seqs = [m.sequence for m in topics[key]]
        stream = report["streams"][key]
        assert stream["received"] == len(seqs)
        # lost in the middle = reported missing; lost at the very end cannot be seen by seq numbers
        assert stream["missing"] == (seqs[-1] + 1 - seqs[0]) - len(seqs)
        assert n - len(seqs) == stream["missing"] + seqs[0] + (n - 1 - seqs[-1])
    assert (rc == 0) == (report["missing"] == 0)


@pytest.mark.slow
def test_sixty_seconds_at_full_rate_with_no_gap(tmp_path, procs):
    out = tmp_path / "long.mcap"
    robot, sent, rc, text = record_loadgen(procs, out, duration=60.0, settle_s=1.0)
    assert rc == 0, text
    assert sent[f"anycontact/{robot}/robot/state"] == 12000
    check_lossless(out, sent)
