"""The recorder service: every stream of one robot instance into one MCAP file (a segment).

Inputs: ``anycontact/<robot>/**`` (every stream, see :mod:`anycontact.common.recording.streams`).
Outputs: the MCAP file ``<robot>-<utc>.mcap`` (log times wall-clock ns; the derived viewing
channels of :mod:`anycontact.common.recording.derived`; the URDF as an attachment; metadata
``run``); ``anycontact/<robot>/recorder/status`` (:class:`ServiceStatus`, 1 Hz) whose counters say
how many messages were received, written, found missing by sequence number, malformed or dropped;
and at exit the same report, on stdout and as the file's ``recorder_report`` metadata record.

Never slows the robot: Zenoh delivers into a channel of its own (no Python, no GIL in Zenoh's threads),
a receive thread only stamps and enqueues (see :mod:`anycontact.services.recorder.core`); decoding,
encoding, compression and disk writes run on the recorder's own writer thread.

Crash safety: the file is a valid MCAP after every chunk (at most ``flush_interval_s`` = 0.2 s of
data in the open chunk is lost to a ``kill -9``); a restarted recorder opens a new segment (a new
file: it never appends to a file another process was writing) and, in the background, ends any
earlier segment of its directory that a kill left cut (:func:`~anycontact.common.recording.mcap_log.repair_log`).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import threading
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from anycontact.common import topics as tp
from anycontact.common.paths import run_path
from anycontact.common.recording import DEPTH_ENCODINGS, check_depth_encoding
from anycontact.common.recording.mcap_log import COMPRESSIONS, McapLogWriter, is_ended, repair_log
from anycontact.common.zenoh_session import ZenohSession, ZenohSettings
from anycontact.services.recorder.config import STREAMS
from anycontact.services.recorder.core import Recorder
from anycontact.services.recorder.receive import RECEIVE_PAUSE_S

# The module imports only what receiving needs (no numpy, Pinocchio, encoders): a restarted recorder
# subscribes first and loads the encoders while the first messages already queue up.

STATUS_PERIOD_S = 1.0
#: Python's GIL switch interval in the recorder process [s]. Python's default 5 ms lets the writer
#: thread keep the GIL long enough for the Zenoh receive thread to stall, TCP to back-pressure the
#: publishers and their DROP queues to drop control messages. 0.5 ms bounds that stall well below
#: one 5 ms cycle. (Measured A/B against 5 ms with the protobuf depth channel: no CPU difference
#: beyond the noise of a shared host, so the safer value stays.)
GIL_SWITCH_INTERVAL_S = 0.0005


#: glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: [bytes] allocations below this come from the heap, whose freed memory is reused (glibc's
#: maximum); above it each gets its own mapping
MMAP_THRESHOLD_BYTES = 32 << 20
#: [bytes] free memory at the heap's top kept rather than returned to the kernel
TRIM_THRESHOLD_BYTES = 256 << 20


def keep_freed_memory() -> str:
    """Make glibc reuse freed memory for the recorder's large buffers (received depth frames of
    614 kB, chunks of a few MB): by default each is a fresh mapping, and the kernel zeroes every page
    of it on first touch (page faults were ~1/6 of the recorder's CPU). Costs resident memory: the
    process keeps its high-water mark (a few tens of MB). Returns what was done, for the log."""
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return "malloc: left as it is (no glibc mallopt)"
    ok = mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    return ("malloc: freed memory reused up to allocations of "
            f"{MMAP_THRESHOLD_BYTES >> 20} MB" if ok else "malloc: mallopt refused, left as it is")


def process_age_s() -> float | None:
    """Seconds since this process started (Linux /proc), None elsewhere."""
    try:
        start_ticks = int(Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()[19])
        uptime = float(Path("/proc/uptime").read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return None
    return uptime - start_ticks / os.sysconf("SC_CLK_TCK")


def recording_dir(run_dir: str | os.PathLike[str], config: dict[str, Any] | None = None) -> Path:
    """Where the recorder of a profile writes: ``config["directory"]`` (relative to the work
    root, like ``run_dir``: :mod:`anycontact.common.paths`) or ``<run_dir>/recordings``."""
    directory = (config or {}).get("directory")
    if not directory:
        return Path(run_dir) / "recordings"
    return run_path(directory)


def latest_recording(directory: str | os.PathLike[str], since: float = 0.0) -> Path | None:
    """The newest ``*.mcap`` in ``directory`` modified at or after ``since`` (epoch s), or None."""
    files = [f for f in Path(directory).glob("*.mcap") if f.stat().st_mtime >= since]
    return max(files, key=lambda f: f.stat().st_mtime) if files else None


def default_path(robot: str, directory: str | os.PathLike[str] = ".run/recordings") -> Path:
    """``<directory>/<robot>-<utc>.mcap`` (a relative directory: under the work root,
    :func:`~anycontact.common.paths.run_path`); ``-2``, ``-3`` ... when a segment of that second exists."""
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    directory = run_path(directory)
    path = directory / f"{robot}-{stamp}.mcap"
    n = 2
    while path.exists():
        path = directory / f"{robot}-{stamp}-{n}.mcap"
        n += 1
    return path


def repair_segments(directory: str | os.PathLike[str], robot: str, current: Path) -> list[str]:
    """End every cut ``<robot>-*.mcap`` of ``directory`` except ``current``; lines saying what was done."""
    done = []
    for f in sorted(Path(directory).glob(f"{robot}-*.mcap")):
        if f.resolve() == current.resolve() or is_ended(f):
            continue
        try:
            r = repair_log(f)
            done.append(f"repaired {f.name}: kept {r.kept_bytes} bytes, dropped {r.dropped_bytes} ({r.reason})")
        except (OSError, ValueError) as exc:
            done.append(f"could not repair {f.name}: {exc}")
    return done


class RecorderService:
    """Wires a :class:`Recorder` to an open Zenoh session for one robot instance."""

    def __init__(
        self,
        zs: ZenohSession,
        robot: str,
        path: str | os.PathLike[str],
        *,
        compression: str = "zstd",
        flush_interval_s: float = 0.2,
        streams: list[str] | None = None,
        run_info: dict[str, str] | None = None,
        publish_status: bool = True,
        derived: bool = True,
        scene_hz: float = 20.0,
        tf_hz: float = 25.0,
        points_hz: float = 2.0,
        points_stride: int = 8,
        robot_params: str = "lwr4",
        receive_queue: int = 20000,
        receive_pause_s: float = RECEIVE_PAUSE_S,
        depth_encoding: str = "raw",
    ) -> None:
        self.zs = zs
        self.robot = robot
        self.topics = tp.Topics(robot)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._mono0 = time.monotonic_ns()
        self.wall_offset_ns = time.time_ns() - self._mono0
        # CPU / wall marks of start() and of the open file; set here too, so that stop() after a
        # failed start (an existing file, a full disk) reports instead of masking the cause
        self._cpu0 = self._cpu_open = time.process_time()
        self._wall0 = self._wall_open = time.monotonic()
        self._options = dict(compression=compression, flush_interval_s=flush_interval_s, streams=streams,
                             run_info=run_info or {}, derived=derived, scene_hz=scene_hz, tf_hz=tf_hz,
                             points_hz=points_hz, points_stride=points_stride, robot_params=robot_params,
                             depth_encoding=depth_encoding)
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {list(COMPRESSIONS)}, got {compression!r}")
        check_depth_encoding(depth_encoding)
        self.recorder = Recorder(wall_offset_ns=self.wall_offset_ns)
        self._started_ns = self._mono0
        self._sub: Any = None
        self._status_pub: Any = None
        self._publish_status = publish_status
        self.repairs: list[str] = []
        self.malloc_note = ""  # what start() did to the allocator (keep_freed_memory)
        self.receiving_after_s: float | None = None  # process start -> subscriber declared
        self._deriver_thread: threading.Thread | None = None
        self._receiver: threading.Thread | None = None
        self.receive_queue = receive_queue
        self.receive_pause_s = receive_pause_s  # [s] between two drains of Zenoh's channel; 0: per sample

    def open(self) -> None:
        """Create the file (metadata, URDF attachment) and the encoders; idempotent."""
        if self.recorder.writer is not None:
            return
        from anycontact.common import messages as msgs
        from anycontact.common.recording.streams import AnycontactStreams

        o = self._options
        if self.path.exists():  # the writer opens with O_EXCL: a recording is never overwritten
            raise FileExistsError(f"recorder: {self.path} exists; a recording is never overwritten "
                                  "(choose another path, or move that file away)")
        # rank-delta coded depth: zstd level 1 finds what the double-fast search would (depth_codec)
        writer = McapLogWriter(self.path, compression=o["compression"], flush_interval_s=o["flush_interval_s"],
                               bulk_zstd_level=1 if o["depth_encoding"] != "raw" else None)
        writer.add_metadata(
            "run",
            {
                "robot": self.robot,
                "started_utc": datetime.now(timezone.utc).isoformat(),
                "started_monotonic_ns": str(self._mono0),
                "log_time": "wall",
                "wall_minus_monotonic_ns": str(self.wall_offset_ns),
                "host": socket.gethostname(),
                "schema_version": str(msgs.SCHEMA_VERSION),
                "robot_params": o["robot_params"],
                **o["run_info"],
            },
        )
        self.recorder.attach(writer, AnycontactStreams(o["streams"], self.wall_offset_ns, o["depth_encoding"]))
        if o["derived"]:  # the viewing channels need the robot model (~1 s of CPU): built aside, adopted later
            self._deriver_thread = threading.Thread(target=self._build_deriver, name="recorder-derive-init",
                                                    daemon=True)
            self._deriver_thread.start()

    def _build_deriver(self) -> None:
        from anycontact.common.recording.derived import ViewDeriver
        from anycontact.common.robot_params import load_robot_params

        o = self._options
        try:
            view = ViewDeriver(load_robot_params(o["robot_params"]), tf_hz=o["tf_hz"], scene_hz=o["scene_hz"],
                               points_hz=o["points_hz"], points_stride=o["points_stride"],
                               wall_offset_ns=self.wall_offset_ns)
        except Exception as exc:  # the recording goes on without the viewing channels
            self.recorder.last_error = f"derived channels: {type(exc).__name__}: {exc}"[:300]
            return
        self.recorder.add_deriver(view)

    def repair_earlier_segments(self) -> threading.Thread:
        """End cut segments of this robot in the recording directory, in a background thread."""

        def work() -> None:
            self.repairs = repair_segments(self.path.parent, self.robot, self.path)

        t = threading.Thread(target=work, name="recorder-repair", daemon=True)
        t.start()
        return t

    def prioritise_receiving(self, priority: int) -> str:
        """SCHED_FIFO ``priority`` for the process's threads other than the caller's (Zenoh's, which
        read the sockets); call before :meth:`start`, so the writer thread stays SCHED_OTHER."""
        if priority <= 0:
            return "scheduler: receive threads left SCHED_OTHER"
        from anycontact.common import rt

        return rt.set_fifo_other_threads(priority).replace("router threads", "receive threads")

    def start(self) -> None:
        """Subscribe (receiving starts here), then open the file and start the writer thread.

        Zenoh delivers into a channel of its own (``FifoChannel``, Rust side, ``receive_queue``
        samples): its receive threads never wait for Python's GIL, so a busy or starved writer thread
        can never stall them and make the publishers drop the recorder's copy of DROP streams (with a
        Python callback it could: the callback needs the GIL). A receive thread moves the samples into
        the recorder's queue in batches, stamping their arrival there (:mod:`.receive`)."""
        self._cpu0, self._wall0 = time.process_time(), time.monotonic()
        self.malloc_note = keep_freed_memory()
        sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
        if self.zs is not None:
            import zenoh

            assert self.zs.session is not None
            self._sub = self.zs.session.declare_subscriber(self.topics.everything,
                                                           zenoh.handlers.FifoChannel(self.receive_queue))
            self.receiving_after_s = process_age_s()
            self._receiver = threading.Thread(target=self._receive, args=(self._sub,), name="recorder-receive",
                                              daemon=True)
            self._receiver.start()
            self.zs.on_close(self._undeclare)
        self.open()
        self._cpu_open, self._wall_open = time.process_time(), time.monotonic()
        self.recorder.start()
        if self.zs is not None and self._publish_status:  # standalone; under the launcher the Service base does it
            self._status_pub = self.zs.publisher(self.topics.status(tp.RECORDER))
        self.repair_earlier_segments()

    def _receive(self, sub: Any) -> None:
        """Zenoh channel -> recorder queue in batches every ``receive_pause_s``
        (:func:`~anycontact.services.recorder.receive.drain_until_closed`), until the subscriber is
        undeclared and what the channel still held is taken."""
        from anycontact.services.recorder.receive import drain_until_closed

        recorder = self.recorder

        def on_batch(batch: list[tuple[str, bytes]], since_ns: int, until_ns: int) -> None:
            try:
                recorder.on_samples(batch, since_ns, until_ns)
            except Exception:
                recorder.malformed += len(batch)

        if self.receive_pause_s > 0:
            drain_until_closed(sub.handler, on_batch, self.receive_pause_s)
            return
        for sample in sub:  # one wake-up per sample (receive_pause_s = 0)
            try:
                recorder.on_sample(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:
                recorder.malformed += 1

    def _undeclare(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None
        if self._receiver is not None:  # it ends with the subscriber, after what the channel still held
            self._receiver.join(5.0)
            self._receiver = None

    def counters(self) -> dict[str, int]:
        st = self.recorder.status()
        return {k: int(st[k]) for k in ("received", "written", "missing", "malformed", "dropped_overflow",
                                        "write_errors", "queue_bytes", "bytes_written")}

    def lossy_streams(self) -> list[str]:
        """Short names (``service/stream``) of the streams with sequence gaps so far."""
        return [key.split("/", 2)[-1] for key, s in list(self.recorder.gaps.streams.items()) if s.missing]

    def publish_status(self, state: str = "running") -> None:
        from anycontact.common import messages as msgs

        st = self.recorder.status()
        counters = self.counters()
        lossy = self.lossy_streams()
        msg = msgs.ServiceStatus(
            robot=self.topics.robot,
            name=tp.RECORDER,
            pid=os.getpid(),
            state="degraded" if (lossy or st["dropped_overflow"] or st["write_errors"]) and state == "running"
            else state,
            stamp=time.monotonic_ns(),
            uptime=(time.monotonic_ns() - self._started_ns) / 1e9,
            counters=counters,
            message=(f"gaps in {', '.join(lossy)}" if lossy else str(self.path))[:200],
        )
        if self._status_pub is not None:
            self._status_pub.put(msgs.encode(msg))

    def wait_derived(self, timeout_s: float = 60.0) -> None:
        """Wait until the viewing channels are built (tests, tools that feed the recorder directly)."""
        if self._deriver_thread is not None:
            self._deriver_thread.join(timeout_s)

    def stop(self, drain_s: float = 30.0) -> dict[str, Any]:
        """Stop receiving, drain (at most ``drain_s``), close the file; the final report (also in the file)."""
        self._undeclare()
        self.publish_status("stopping")
        now_cpu, now_wall = time.process_time(), time.monotonic()
        cpu, wall = now_cpu - self._cpu0, now_wall - self._wall0
        steady_cpu, steady_wall = now_cpu - self._cpu_open, now_wall - self._wall_open
        self.recorder.extra_report = {
            "cpu_s": round(cpu, 3), "wall_s": round(wall, 3),
            "cpu_pct_of_core": round(100.0 * cpu / max(wall, 1e-9), 2),
            # after the file and encoders are ready (loading the robot model costs ~1 s of CPU once)
            "steady_cpu_pct_of_core": round(100.0 * steady_cpu / max(steady_wall, 1e-9), 2),
            "startup_cpu_s": round(self._cpu_open - self._cpu0, 3),
            "receiving_after_start_s": self.receiving_after_s}
        return self.recorder.stop(drain_s)

    def run_until(self, stop: threading.Event, duration_s: float | None = None) -> dict[str, Any]:
        self.start()
        t_end = None if duration_s is None else time.monotonic() + duration_s
        try:
            while not stop.is_set() and (t_end is None or time.monotonic() < t_end):
                left = STATUS_PERIOD_S if t_end is None else max(0.0, t_end - time.monotonic())
                stop.wait(min(STATUS_PERIOD_S, left))
                self.publish_status()
        finally:
            report = self.stop()
        return report


def format_report(report: dict[str, Any]) -> str:
    lines = [
        f"recorder: {report['written']} messages written to {report['file']} "
        f"({report['bytes_written'] / 1e6:.1f} MB before compression); received {report['received']}, "
        f"missing {report['missing']}, malformed {report['malformed']}, dropped {report['dropped_overflow']} "
        f"(+{report.get('dropped_at_stop', 0)} still queued at the stop), "
        f"write errors {report['write_errors']}, queue high water {report['queue_high_water_bytes'] / 1e6:.1f} MB"
        + (f"; CPU {report['cpu_pct_of_core']:.1f} % of a core over {report['wall_s']:.1f} s "
           f"({report['steady_cpu_pct_of_core']:.1f} % after a start-up of {report['startup_cpu_s']:.2f} s CPU)"
           if "cpu_pct_of_core" in report else "")
    ]
    for key, s in report["streams"].items():
        gap = f" MISSING {s['missing']} in {s['gaps']} gaps, e.g. {s['examples'][:3]}" if s["missing"] else ""
        lines.append(f"  {key}: {s['received']} msgs, seq {s['first_seq']}..{s['last_seq']}{gap}")
    return "\n".join(lines)


def config_type() -> type:
    from anycontact.services.recorder.config import RecorderConfig

    return RecorderConfig


def run(ctx: Any) -> int:
    """Launcher entry point (``[services.recorder]`` of a profile), configured by
    :class:`~anycontact.services.recorder.config.RecorderConfig`."""
    from anycontact.services.runtime import Service, log

    class RecorderProcess(Service):
        svc: RecorderService

        def setup(self) -> None:
            setup_after = process_age_s() or -1.0  # the service runtime's imports and session come first
            cfg = self.ctx.typed_config()
            path = cfg.path or default_path(self.ctx.robot, recording_dir(self.ctx.profile.run_dir,
                                                                           {"directory": cfg.directory}))
            self.svc = RecorderService(
                self.zs, self.ctx.robot, path, compression=cfg.compression, flush_interval_s=cfg.flush_interval_s,
                streams=cfg.streams, publish_status=False, run_info={"profile": self.ctx.profile.name},
                derived=cfg.derived, scene_hz=cfg.scene_hz, tf_hz=cfg.tf_hz, points_hz=cfg.points_hz,
                points_stride=cfg.points_stride, robot_params=self.ctx.profile.robot_params,
                receive_queue=cfg.receive_queue, receive_pause_s=cfg.receive_pause_s,
                depth_encoding=cfg.depth_encoding,
            )
            log.info(self.svc.prioritise_receiving(cfg.receive_rt_priority))
            self.svc.start()
            log.info(self.svc.malloc_note)
            log.info("recording to %s (process start -> setup %.2f s -> receiving %.2f s)", self.svc.path,
                     setup_after, self.svc.receiving_after_s or -1.0)

        def extra_counters(self) -> dict[str, int]:
            return self.svc.counters()

        def loop(self) -> None:
            reported = 0
            while not self.stop.wait(1.0):
                for line in self.svc.repairs[reported:]:
                    log.info("recorder: %s", line)
                reported = len(self.svc.repairs)
                lossy = self.svc.lossy_streams()
                if lossy and self.state == "running":
                    self.set_state("degraded", f"gaps in {', '.join(lossy)}"[:200])

        def teardown(self) -> None:
            # the launcher kills a service that takes longer than its stop timeout: close in time
            drain = max(1.0, float(self.ctx.spec.stop_timeout_s) - 2.0)
            print(format_report(self.svc.stop(drain)), flush=True)

    return RecorderProcess(ctx).run()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m anycontact.services.recorder", description=__doc__.split("\n")[0])
    p.add_argument("--robot", required=True, help="robot instance name (topics anycontact/<robot>/...)")
    p.add_argument("--out", help="MCAP file (default .run/recordings/<robot>-<utc>.mcap)")
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file (TLS, several hosts)")
    p.add_argument("--compression", choices=list(COMPRESSIONS), default="zstd",
                   help="MCAP chunk compression (default: zstd, level 1)")
    p.add_argument("--flush-interval", type=float, default=0.2,
                   help="seconds a chunk stays open; bounds what a kill -9 loses (default: 0.2)")
    p.add_argument("--streams", help=f"comma-separated subset of {','.join(STREAMS)} (default all)")
    p.add_argument("--scene-hz", type=float, default=20.0,
                   help="rate of the derived contact scene channel for Foxglove (default: 20; 0 = none)")
    p.add_argument("--no-derived", action="store_true",
                   help="record only the streams, none of the viewing channels (transforms, scene, calibration ...)")
    p.add_argument("--receive-rt-priority", type=int, default=10,
                   help="SCHED_FIFO priority of the Zenoh receive threads when permitted (default 10; 0 = none)")
    p.add_argument("--receive-pause", type=float, default=RECEIVE_PAUSE_S,
                   help="seconds between two drains of Zenoh's channel (default: %(default)s; 0 = wake per sample)")
    p.add_argument("--depth-encoding", choices=DEPTH_ENCODINGS, default="raw",
                   help="depth pixels as 16UC1 (raw, Foxglove shows them) or rank-delta8 (lossless, smaller, cheaper)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--report-json", help="also write the final report as JSON here")
    a = p.parse_args(argv)
    settings = ZenohSettings(
        mode="peer", connect=a.connect, listen=a.listen or ["tcp/127.0.0.1:0"], config_file=a.zenoh_config
    )
    path = Path(a.out) if a.out else default_path(a.robot)
    with ZenohSession(settings, token_key=tp.Topics(a.robot).alive(tp.RECORDER)) as zs:
        svc = RecorderService(
            zs, a.robot, path, compression=a.compression, flush_interval_s=a.flush_interval,
            streams=a.streams.split(",") if a.streams else None, scene_hz=a.scene_hz, derived=not a.no_derived,
            receive_pause_s=a.receive_pause, depth_encoding=a.depth_encoding,
        )
        print(svc.prioritise_receiving(a.receive_rt_priority), file=sys.stderr, flush=True)
        report = svc.run_until(zs.stop, a.duration)
    print(format_report(report), flush=True)
    if a.report_json:
        Path(a.report_json).write_text(json.dumps(report, indent=1))
    return 0 if svc.recorder.lossless else 3


if __name__ == "__main__":
    sys.exit(main())
