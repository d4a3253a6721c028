"""``anycontact bench recorder``: what recording costs and whether it keeps up at full rate.

1. ``depth_frame``: one 640x480 depth frame (``--depth-from RUN.mcap``: a recorded one; default a
   Kinect-like synthetic frame, :func:`anycontact.recording.loadgen.kinect_like_frames`): encoding
   as recorded (protobuf foxglove.RawImage), as foxglove-sdk encodes it (if installed), as the
   base64 JSON of recordings before; chunk compression as the writer does it (``zstd_writer``, see
   ``ZSTD_DEPTH_PARAMS``), zstd level 1 / -3 / 3 and lz4 (ms, kB).
2. End to end (default): a recorder process and three load processes (robot 200 Hz state/timing/
   ground truth, control 200 Hz estimate/command, camera 30 Hz depth/contacts) over real Zenoh on
   loopback for ``--seconds``: messages, gaps per stream, the recorder's CPU share of one core
   (process CPU time / wall time, from /proc), bytes, MB per 40 s, the publishers' worst ``put``.
   The floor, measured in the same run: a bare Zenoh subscriber process on the same keys that
   only takes key and payload, received the way the recorder receives (a channel emptied every
   10 ms; ``--floor-mode callback``: a Python callback per sample), what any Python recorder pays
   before doing anything (``--receive-pause 0``: the recorder wakes per sample, for A/B); it also
   counts the control messages it missed (the publishers' own drops, which no recorder can have).
   ``--no-shm``: the load processes without Zenoh's shared memory (depth over TCP), for A/B.
   ``--qos fabric`` (default) uses the live per-stream QoS (control streams DROP: a gap may be the
   publisher's drop under CPU load); ``--qos block`` makes every loss the recorder's.
3. ``--profile sim``: instead of the load processes, the real profile through the launcher
   (``anycontact up <profile> --demo --seconds N``, robot name unique, run dir temporary), with the
   floor subscriber connected to its hub; then the recording its recorder wrote: messages and gaps
   per stream, depth frames per second, file size, MB per 40 s, the recorder's CPU share (its own
   report, stored in the file).

4. ``--crash N``: crash safety. A hub, the load processes and a recorder; ``N`` times: ``kill -9``
   of the recorder under full load, then at once a new recorder (what the launcher does after its
   ``restart_delay_s``) on the same directory. Per kill: does the killed segment open with the
   standard ``mcap`` reader as it is, how much was lost (kill time − last log time in it), how long
   the new recorder took from its start to its first recorded message.

Every run states the host speed (``sum(range(10**7))`` in s, ~0.3 on the project's machine) and the
load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import msgspec

from anycontact.bench import write_report
from anycontact.common.cli_help import parser as cli_parser
from anycontact.common.paths import BENCH_DIR, child_cwd
from anycontact.launcher.supervisor import free_tcp_port


def host_context() -> dict[str, float]:
    t = time.perf_counter()
    sum(range(10**7))
    return {"host_speed_s": round(time.perf_counter() - t, 3), "loadavg_1min": os.getloadavg()[0]}


def _timed(fn, n: int = 20) -> tuple[float, object]:
    t0 = time.process_time()
    for _ in range(n):
        out = fn()
    return (time.process_time() - t0) / n * 1e3, out


def _old_json_depth(frame) -> bytes:
    """The depth record of recordings before the protobuf channel (base64 in JSON), for comparison."""
    import base64

    d = msgspec.structs.asdict(frame)
    d.pop("depth")
    d.update(timestamp={"sec": frame.stamp // 10**9, "nsec": frame.stamp % 10**9}, frame_id="camera",
             encoding="16UC1", step=2 * frame.width, data=base64.b64encode(frame.depth).decode("ascii"))
    return msgspec.json.encode(d)


def _depth_frame(depth_from: str | None):
    from anycontact.common import messages as m
    from anycontact.common.recording.mcap_log import read_log
    from anycontact.common.recording.streams import decode_record
    from anycontact.recording.loadgen import kinect_like_frames

    if depth_from:
        frames = [r for r in read_log(depth_from) if r.topic.endswith("/depth")]
        if not frames:
            raise SystemExit(f"bench recorder: no depth frames in {depth_from}")
        rec = frames[len(frames) // 2]
        return decode_record(rec.schema_name, rec.data, rec.encoding), f"recorded ({depth_from})"
    depth = kinect_like_frames(640, 480, n=1)[0]
    frame = m.DepthFrame(source="bench", seq=1, stamp=time.monotonic_ns(), width=640, height=480, depth=depth,
                         fx=525.0, fy=525.0, cx=319.5, cy=239.5)
    return m.Decoder(m.DepthFrame).decode(m.encode(frame)), "synthetic Kinect-like"


def encoding_costs(depth_from: str | None = None) -> dict[str, object]:
    """Per-frame encoding and compression cost [ms of CPU] and size [bytes] of one depth frame."""
    import lz4.frame
    import zstandard

    from anycontact.common.recording.streams import camera_frame_id, depth_to_raw_image

    frame, what = _depth_frame(depth_from)
    ms_pb, pb = _timed(lambda: depth_to_raw_image(frame, camera_frame_id("camera"), 0))
    ms_json, js = _timed(lambda: _old_json_depth(frame), 10)
    out: dict[str, object] = {"frame": what, "raw_bytes": len(frame.depth), "protobuf_encode_ms": ms_pb,
                              "protobuf_bytes": len(pb), "old_json_base64_encode_ms": ms_json,
                              "old_json_bytes": len(js)}
    from anycontact.common.recording.mcap_log import ChunkCompressor

    for name, fn in (("zstd_writer", ChunkCompressor("zstd", None)),  # what the recorder's chunks use
                     ("zstd1", zstandard.ZstdCompressor(level=1, write_checksum=True).compress),
                     ("zstd-3", zstandard.ZstdCompressor(level=-3, write_checksum=True).compress),
                     ("zstd3", zstandard.ZstdCompressor(level=3, write_checksum=True).compress),
                     ("lz4", lambda d: lz4.frame.compress(d, content_checksum=True))):
        ms, c = _timed(lambda fn=fn: fn(pb), 10)
        out[f"{name}_ms"], out[f"{name}_bytes"] = ms, len(c)
    # the rank-delta depth encoding (--depth-encoding rank-delta8): its own cost, then its chunk's zstd 1
    from anycontact.common.recording.depth_codec import RankDeltaEncoder

    encoder = RankDeltaEncoder()
    encoder.encode(frame.depth, frame.width)  # the first call loads the compiled kernels
    ms, rd = _timed(lambda: encoder.encode(frame.depth, frame.width), 10)
    out["rank_delta8_encode_ms"], out["rank_delta8_raw_bytes"] = ms, len(rd)
    ms, c = _timed(lambda: ChunkCompressor("zstd", 1)(rd), 10)
    out["rank_delta8_zstd1_ms"], out["rank_delta8_zstd1_bytes"] = ms, len(c)
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from foxglove.messages import RawImage, Timestamp
        ms_sdk, _ = _timed(lambda: RawImage(timestamp=Timestamp(sec=1, nsec=2), frame_id="camera", width=frame.width,
                                            height=frame.height, encoding="16UC1", step=2 * frame.width,
                                            data=frame.depth).encode())
        out["foxglove_sdk_encode_ms"] = ms_sdk
    except ImportError:
        pass
    return out


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# --------------------------------------------------------------------------- the floor

def floor_subscriber(robot: str, connect: list[str], listen: list[str], seconds: float, out: str,
                     mode: str = "drain") -> int:
    """A bare subscriber on ``anycontact/<robot>/**`` that only takes key and payload; writes its
    CPU share over ``seconds`` (from the first message) to ``out`` as JSON, and which sequence
    numbers of the robot-cycle streams it received (to tell the publishers' drops, which it misses
    too, from a recorder's own losses). ``mode``: ``drain`` receives as the recorder does (a
    ``FifoChannel`` emptied every ``RECEIVE_PAUSE_S`` by one thread,
    :func:`~anycontact.services.recorder.receive.drain_until_closed`); ``callback``: a Python
    callback per sample (what recordings before the batch receive paid, and any callback subscriber)."""
    from anycontact.common.recording.gaps import GapTracker
    from anycontact.common.zenoh_session import ZenohSession, ZenohSettings
    from anycontact.services.recorder.receive import RECEIVE_PAUSE_S, drain_until_closed

    class Seq(msgspec.Struct):
        seq: int = 0

    n = [0]
    first = threading.Event()
    gaps = GapTracker()
    seen: dict[str, list[int]] = {}
    dec = msgspec.msgpack.Decoder(Seq)
    counted = ("/robot/state", "/estimator/estimate", "/controller/command", "/robot/timing")

    def take(key: str, payload: bytes) -> None:
        n[0] += 1
        if key.endswith(counted):  # the window starts with the first robot-cycle message
            seq = dec.decode(payload).seq
            gaps.observe(key, seq)
            seen.setdefault(key.split("/", 2)[-1], []).append(seq)
            first.set()

    def on_batch(batch: list[tuple[str, bytes]], since_ns: int, until_ns: int) -> None:
        for key, payload in batch:
            take(key, payload)

    settings = ZenohSettings(mode="peer", connect=connect, listen=listen or ["tcp/127.0.0.1:0"])
    with ZenohSession(settings) as zs:
        drainer = None
        if mode == "callback":
            zs.subscriber(f"anycontact/{robot}/**", lambda sample: take(str(sample.key_expr),
                                                                      sample.payload.to_bytes()))
        else:
            import zenoh

            sub = zs.session.declare_subscriber(f"anycontact/{robot}/**", zenoh.handlers.FifoChannel(20000))
            drainer = threading.Thread(target=drain_until_closed, args=(sub.handler, on_batch, RECEIVE_PAUSE_S),
                                       daemon=True)
            drainer.start()
        first.wait(240)
        c0, w0, n0 = time.process_time(), time.monotonic(), n[0]
        zs.stop.wait(seconds)
        cpu, wall = time.process_time() - c0, time.monotonic() - w0
        if drainer is not None:
            sub.undeclare()
            drainer.join(5.0)
        Path(out).write_text(json.dumps({"mode": mode, "messages": n[0] - n0, "wall_s": wall, "cpu_s": cpu,
                                         "cpu_pct_of_core": 100.0 * cpu / max(wall, 1e-9),
                                         "control_missing": {k.split("/", 2)[-1]: v.missing
                                                             for k, v in gaps.streams.items()},
                                         "seen": seen}))
    return 0


def lost_by_recorder(floor_seen: dict[str, list[int]], recorded: dict[str, set[int]]) -> dict[str, int]:
    """Per stream: messages a bare subscriber received (within the span the recorder covered) that
    are not in the recording: what the recorder itself lost, whatever the publishers dropped."""
    out = {}
    for stream, seqs in floor_seen.items():
        rec = recorded.get(stream, set())
        if not rec:
            out[stream] = len(seqs)
            continue
        lo, hi = min(rec), max(rec)
        out[stream] = sum(1 for s in seqs if lo <= s <= hi and s not in rec)
    return out


def _start_floor(robot: str, seconds: float, out: Path, *, connect: str = "", listen: str = "",
                 mode: str = "drain") -> subprocess.Popen:
    args = [sys.executable, "-m", "anycontact.bench.recorder", "--floor-subscriber", robot,
            "--seconds", str(seconds), "--floor-out", str(out), "--floor-mode", mode]
    if connect:
        args += ["--connect", connect]
    if listen:
        args += ["--listen", listen]
    return subprocess.Popen(args, cwd=child_cwd(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _read_floor(proc: subprocess.Popen, out: Path, timeout: float) -> dict[str, object]:
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)
    return json.loads(out.read_text()) if out.exists() else {"error": "floor subscriber wrote nothing"}


def _wait_listening(port: int, timeout: float = 20.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            time.sleep(0.05)


# --------------------------------------------------------------------------- end to end

def end_to_end(seconds: float, qos: str, compression: str, with_floor: bool = True, floor_mode: str = "drain",
               receive_pause_s: float | None = None, depth_encoding: str = "raw",
               shared_memory: bool = True) -> dict[str, object]:
    """``shared_memory=False``: the load processes turn Zenoh's shared memory off, so the depth
    frames reach the recorder and the floor over TCP (a link uses SHM only when both ends have it)."""
    from anycontact.recording.loadgen import TX_QUEUE_EXTRA

    robot, port, floor_port = f"bench-{uuid.uuid4().hex[:6]}", free_tcp_port(), free_tcp_port()
    load_extra = {**TX_QUEUE_EXTRA, **({} if shared_memory else {"transport/shared_memory/enabled": False})}
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        report_path = Path(tmp) / "report.json"
        floor_out = Path(tmp) / "floor.json"
        rec = subprocess.Popen([sys.executable, "-m", "anycontact.services.recorder", "--robot", robot, "--listen",
                                f"tcp/127.0.0.1:{port}", "--out", str(out), "--compression", compression,
                                "--report-json", str(report_path), "--depth-encoding", depth_encoding,
                                *([] if receive_pause_s is None else ["--receive-pause", str(receive_pause_s)])],
                               cwd=child_cwd(), env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        floor = None
        gens: list[subprocess.Popen] = []
        try:
            _wait_listening(port)
            if with_floor:  # in the same run: the publishers serve it like the recorder
                floor = _start_floor(robot, seconds - 1.0, floor_out, connect=f"tcp/127.0.0.1:{port}",
                                     listen=f"tcp/127.0.0.1:{floor_port}", mode=floor_mode)
                _wait_listening(floor_port)
            cpu0 = _cpu_s(rec.pid)
            gens = [subprocess.Popen([sys.executable, "-m", "anycontact.recording.loadgen", "--robot", robot,
                                      "--connect", f"tcp/127.0.0.1:{port}", "--duration", str(seconds),
                                      "--groups", g, "--qos", qos, "--zenoh-extra", json.dumps(load_extra)],
                                     cwd=child_cwd(), env=env, stdout=subprocess.PIPE,
                                     text=True) for g in ("robot", "control", "camera")]
            t0 = time.monotonic()
            results = [json.loads(g.communicate(timeout=seconds + 60)[0].strip().splitlines()[-1]) for g in gens]
            wall = time.monotonic() - t0
            time.sleep(0.5)
            cpu = _cpu_s(rec.pid) - cpu0
            rec.send_signal(signal.SIGINT)
            rec.wait(timeout=60)
            floor_fig = _read_floor(floor, floor_out, 30) if floor is not None else {}
        finally:
            for p in [rec, *gens, *([floor] if floor else [])]:
                if p.poll() is None:
                    p.kill()
                    p.wait(timeout=10)
        report = json.loads(report_path.read_text())
        sent = {k: v for r in results for k, v in r["sent"].items()}
        file_mb = out.stat().st_size / 1e6 if out.exists() else 0.0
        recorded: dict[str, set[int]] = {}
        if "seen" in floor_fig:
            from anycontact.common.recording.mcap_log import read_log

            for msg in read_log(out):
                short = msg.topic.split("/", 2)[-1]
                if short in floor_fig["seen"]:
                    recorded.setdefault(short, set()).add(msg.sequence)
        return {
            "seconds": seconds, "qos": qos, "compression": compression, "depth_encoding": depth_encoding,
            "shared_memory": shared_memory, "sent": sum(sent.values()), "written": report["written"],
            "missing": report["missing"],
            "dropped_overflow": report["dropped_overflow"], "malformed": report["malformed"],
            "gaps_by_stream": {k.split("/", 2)[-1]: v["missing"] for k, v in report["streams"].items()},
            "recorder_cpu_s": cpu, "recorder_cpu_pct_of_core": 100.0 * cpu / wall,
            "recorder_steady_cpu_pct_of_core": report.get("steady_cpu_pct_of_core"),
            "floor_cpu_pct_of_core": floor_fig.get("cpu_pct_of_core"), "floor_mode": floor_fig.get("mode"),
            "receive_batch_high_water": report.get("receive_batch_high_water"),
            "floor_control_missing": floor_fig.get("control_missing"),
            "lost_by_recorder": lost_by_recorder(floor_fig["seen"], recorded) if "seen" in floor_fig else None,
            "recorder_own_cpu_pct_of_core": (100.0 * cpu / wall - floor_fig["cpu_pct_of_core"])
            if "cpu_pct_of_core" in floor_fig else None,
            "bytes_before_compression_MB": report["bytes_written"] / 1e6, "file_MB": file_mb,
            "file_MB_per_40s": file_mb / seconds * 40.0,
            "queue_high_water_MB": report["queue_high_water_bytes"] / 1e6,
            "worst_publisher_put_us": max(r.get("worst_put_us", 0.0) for r in results),
        }


# --------------------------------------------------------------------------- crash safety

def crash_run(kills: int, interval_s: float = 4.0) -> dict[str, object]:
    """kill -9 the recorder ``kills`` times under load; restart it at once; see the module docstring."""
    from mcap.reader import make_reader

    from anycontact.common.recording.mcap_log import is_ended

    robot, hub = f"bench-{uuid.uuid4().hex[:6]}", free_tcp_port()
    env = dict(os.environ)
    code = ("from anycontact.common.zenoh_session import ZenohSession, ZenohSettings\n"
            f"with ZenohSession(ZenohSettings(mode='router', listen=['tcp/127.0.0.1:{hub}'])) as zs:\n"
            "    zs.stop.wait(3600)\n")
    procs: list[subprocess.Popen] = []
    out: list[dict[str, object]] = []
    with tempfile.TemporaryDirectory() as tmp:
        def recorder(k: int) -> subprocess.Popen:
            p = subprocess.Popen([sys.executable, "-m", "anycontact.services.recorder", "--robot", robot, "--connect",
                                  f"tcp/127.0.0.1:{hub}", "--out", str(Path(tmp) / f"{robot}-{k}.mcap")],
                                 cwd=child_cwd(), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            procs.append(p)
            return p

        def states(path: Path) -> int:
            try:
                with open(path, "rb") as f:
                    return sum(1 for _, ch, _ in make_reader(f).iter_messages(log_time_order=False)
                               if ch.topic.endswith("/robot/state"))
            except Exception:  # not there yet
                return 0

        def first_state(path: Path, timeout: float) -> int | None:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                try:
                    with open(path, "rb") as f:
                        for _, ch, msg in make_reader(f).iter_messages(log_time_order=False):
                            if ch.topic.endswith("/robot/state"):
                                return msg.log_time
                except Exception:  # not there yet, or being written
                    pass
                time.sleep(0.02)
            return None

        try:
            procs.append(subprocess.Popen([sys.executable, "-c", code], cwd=child_cwd(), env=env))
            _wait_listening(hub)
            rec = recorder(0)
            load_s = str(interval_s * (kills + 2) + 60)
            procs += [subprocess.Popen([sys.executable, "-m", "anycontact.recording.loadgen", "--robot", robot,
                                        "--connect", f"tcp/127.0.0.1:{hub}", "--duration", load_s, "--groups", g,
                                        "--qos", "block", "--wait", "any"], cwd=child_cwd(), env=env,
                                       stdout=subprocess.DEVNULL) for g in ("robot", "control", "camera")]
            for k in range(kills):
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline and states(Path(tmp) / f"{robot}-{k}.mcap") < 200 * interval_s:
                    time.sleep(0.2)  # kill once the segment holds interval_s of 200 Hz states
                t_kill = time.time_ns()
                rec.kill()
                rec.wait(10)
                t_start = time.time_ns()
                rec = recorder(k + 1)
                killed = Path(tmp) / f"{robot}-{k}.mcap"
                entry: dict[str, object] = {"ends_properly": is_ended(killed)}
                try:
                    with open(killed, "rb") as f:
                        last = max(m.log_time for _, _, m in make_reader(f).iter_messages(log_time_order=False))
                    entry.update(opens_with_make_reader=True, lost_s=(t_kill - last) / 1e9)
                except Exception as exc:
                    entry.update(opens_with_make_reader=False, error=f"{type(exc).__name__}: {exc}"[:200])
                first = first_state(Path(tmp) / f"{robot}-{k + 1}.mcap", 10.0)
                entry["restart_to_first_message_s"] = (first - t_start) / 1e9 if first else None
                entry["kill_to_first_message_s"] = (first - t_kill) / 1e9 if first else None
                out.append(entry)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
    lost = [e["lost_s"] for e in out if "lost_s" in e]
    restart = [e["restart_to_first_message_s"] for e in out if e.get("restart_to_first_message_s") is not None]
    return {"kills": out, "all_open_with_make_reader": all(e["opens_with_make_reader"] for e in out),
            "lost_s_max": max(lost) if lost else None,
            "restart_to_first_message_s_max": max(restart) if restart else None,
            "restart_to_first_message_s_median": sorted(restart)[len(restart) // 2] if restart else None}


# --------------------------------------------------------------------------- the real profile

def profile_run(profile: str, seconds: float, with_floor: bool = True) -> dict[str, object]:
    """Run a deploy profile with the launcher and summarise the recording its recorder wrote."""
    from anycontact.common.recording.gaps import GapTracker
    from anycontact.common.recording.mcap_log import LogContents, read_log

    robot = f"bench-{uuid.uuid4().hex[:6]}"
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with tempfile.TemporaryDirectory() as tmp:
        floor_out = Path(tmp) / "floor.json"
        launcher = subprocess.Popen([sys.executable, "-m", "anycontact.cli", "up", profile, "--demo",
                                     "--seconds", str(seconds), "--run-dir", tmp, "--robot", robot, "--quiet"],
                                    cwd=child_cwd(), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True)
        floor = None
        if with_floor:  # connect to the hub as soon as the launcher has written the resolved profile
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and launcher.poll() is None:
                try:
                    router = json.loads((Path(tmp) / "profile.json").read_text())["zenoh"]["router"]
                    if router and not router.endswith(":0"):
                        floor = _start_floor(robot, seconds * 0.9, floor_out, connect=router)
                        break
                except (OSError, ValueError, KeyError, TypeError):
                    pass
                time.sleep(0.1)
        try:
            stdout, _ = launcher.communicate(timeout=seconds + 240)
        except subprocess.TimeoutExpired:
            launcher.kill()
            stdout, _ = launcher.communicate()
        floor_fig = _read_floor(floor, floor_out, 30) if floor is not None else {}
        files = sorted(Path(tmp, "recordings").glob("*.mcap"))
        if not files:
            return {"error": "no recording written", "launcher_rc": launcher.returncode, "launcher": stdout[-2000:]}
        gaps, counts, contents = GapTracker(), {}, LogContents()
        contacts_counted: bool | None = None  # perception sends its publication counter (pub_seq)
        first_ns = last_ns = 0
        depth_times: list[int] = []
        recorded: dict[str, set[int]] = {}
        for msg in read_log(files[-1], contents):
            short = msg.topic.split("/", 2)[-1]
            counts[short] = counts.get(short, 0) + 1
            first_ns = first_ns or msg.log_time_ns
            last_ns = msg.log_time_ns
            if contacts_counted is None and short == "perception/contacts":
                contacts_counted = json.loads(msg.data).get("pub_seq", -1) >= 0
            if short.endswith("/depth"):
                depth_times.append(msg.log_time_ns)
            if not short.endswith("/status") and not short.startswith("recorder/"):
                gaps.observe(short, msg.sequence)
                recorded.setdefault(short, set()).add(msg.sequence)
        meta = contents.metadata.get("recorder_report", {})
        span = (last_ns - first_ns) / 1e9
        file_mb = files[-1].stat().st_size / 1e6
        rec_cpu = float(meta["cpu_pct_of_core"]) if "cpu_pct_of_core" in meta else None
        steady = float(meta["steady_cpu_pct_of_core"]) if "steady_cpu_pct_of_core" in meta else None
        floor_cpu = floor_fig.get("cpu_pct_of_core")
        return {"profile": profile, "seconds": seconds, "launcher_rc": launcher.returncode, "messages": counts,
                "missing": {k: v["missing"] for k, v in gaps.report().items()},
                "contacts_pub_seq": bool(contacts_counted),
                "launcher_summary": stdout[stdout.find("==== anycontact run summary"):][:3000],
                "recording_span_s": span, "file_MB": file_mb, "file_MB_per_40s": file_mb / max(span, 1e-9) * 40.0,
                "depth_frames_per_s": len(depth_times) / max(span, 1e-9),
                "file_complete": contents.complete,
                "recorder_cpu_pct_of_core": rec_cpu, "recorder_steady_cpu_pct_of_core": steady,
                "recorder_startup_cpu_s": meta.get("startup_cpu_s"), "floor_cpu_pct_of_core": floor_cpu,
                "floor_control_missing": floor_fig.get("control_missing"),
                "lost_by_recorder": lost_by_recorder(floor_fig["seen"], recorded) if "seen" in floor_fig else None,
                "recorder_own_cpu_pct_of_core": rec_cpu - floor_cpu if rec_cpu is not None and floor_cpu else None,
                "recorder_missing": meta.get("missing"), "recorder_dropped": meta.get("dropped_overflow")}


def main(argv: list[str]) -> int:
    p = cli_parser("anycontact bench recorder", __doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="how long to record (default: 10)")
    p.add_argument("--qos", choices=("fabric", "block"), default="fabric",
                   help="the load's QoS: fabric (default, the live per-stream QoS) or block (every loss is ours)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd",
                   help="the recorder's chunk compression (default: zstd)")
    p.add_argument("--depth-encoding", choices=("raw", "rank-delta8"), default="raw",
                   help="the recorder's depth encoding (default: raw 16UC1)")
    p.add_argument("--no-shm", action="store_true",
                   help="the load processes without Zenoh's shared memory: depth over TCP (A/B of SHARED_MEMORY)")
    p.add_argument("--profile", help="run this deploy profile (e.g. sim) instead of the load processes")
    p.add_argument("--no-floor", action="store_true", help="skip the bare-subscriber floor measurement")
    p.add_argument("--crash", type=int, metavar="N", help="kill -9 the recorder N times under load, restart it at once")
    p.add_argument("--depth-from", help="take the depth frame of the encoding figures from this recording")
    p.add_argument("--out", default=str(BENCH_DIR / "recorder.json"), help="JSON output (default: %(default)s)")
    p.add_argument("--floor-subscriber", metavar="ROBOT", help=argparse.SUPPRESS)
    p.add_argument("--floor-out", help=argparse.SUPPRESS)
    p.add_argument("--floor-mode", choices=("drain", "callback"), default="drain",
                   help="how the floor subscriber receives: drain (default, as the recorder: a channel emptied "
                        "every 10 ms) or callback (a Python callback per sample)")
    p.add_argument("--receive-pause", type=float, default=None,
                   help="the recorder's --receive-pause (s between drains; 0 = wake per sample; default its own)")
    p.add_argument("--connect", action="append", default=[], help=argparse.SUPPRESS)
    p.add_argument("--listen", action="append", default=[], help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.no_shm and (a.profile or a.crash):
        p.error("--no-shm applies to the end-to-end run (the load processes), not to --profile or --crash")
    if a.floor_subscriber:
        return floor_subscriber(a.floor_subscriber, a.connect, a.listen, a.seconds, a.floor_out, a.floor_mode)
    figures: dict[str, object] = {"host_before": host_context(), "depth_frame": encoding_costs(a.depth_from)}
    if a.crash:
        figures["crash"] = crash_run(a.crash)
    elif a.profile:
        figures["profile_run"] = profile_run(a.profile, a.seconds, not a.no_floor)
    else:
        figures["end_to_end"] = end_to_end(a.seconds, a.qos, a.compression, not a.no_floor, a.floor_mode,
                                           a.receive_pause, a.depth_encoding, not a.no_shm)
    figures["host_after"] = host_context()
    print(json.dumps(figures, indent=1))
    write_report(a.out, figures)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
