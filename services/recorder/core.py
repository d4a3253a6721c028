"""The recorder's engine: Zenoh → queue → writer thread → MCAP, with loss accounting.

What receives (the service's receive thread, or any caller of :meth:`Recorder.on_sample`) only
stamps the arrival time and appends ``(key, payload, t_ns)`` to a queue (a few µs, never blocks: a
blocked receiver would back-pressure the publishers, and with congestion control BLOCK that would
reach the control loop). One writer thread decodes, checks
sequence numbers, translates to the file's encoding and writes MCAP. The queue is unbounded up to
``max_queue_bytes``; beyond that the recorder drops and counts (``dropped_overflow``), so a slow disk
can cost recording completeness but never the robot's timing.

Times: arrival stamps are ``time.monotonic_ns()``, taken under the queue lock, so they never
decrease in queue (= file) order; the MCAP log time is that stamp plus ``wall_offset_ns``
(``time.time_ns() - time.monotonic_ns()`` when the recorder started): wall-clock nanoseconds that
still never step backwards with NTP.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import TYPE_CHECKING, Any

from anycontact.common.recording.gaps import GapTracker

if TYPE_CHECKING:  # kept out of the import: a restarted recorder subscribes before it loads numpy & co.
    from anycontact.common.recording.mcap_log import McapLogWriter
    from anycontact.common.recording.streams import Derived, StreamTable


log = logging.getLogger(__name__)


_STOP = object()


class Recorder:
    """Owns the queue, the writer thread and the MCAP file. Feed it from Zenoh with :meth:`on_sample`.

    ``writer`` and ``table`` may come later (:meth:`attach`): :meth:`on_sample` queues from the
    moment the object exists, so a (re)started recorder receives before its file machinery is
    loaded; :meth:`start` starts the writer thread.

    derivers: objects with ``streams`` (the stream segments they want) and
    ``feed(key, message, log_ns) -> list[Derived]`` adding channels for
    viewing (the 3D scene, frame transforms ...), see :mod:`anycontact.common.recording.derived`;
    they run on the writer thread with the decoded message, and a failing deriver is counted,
    never allowed to cost the recording.
    """

    def __init__(
        self,
        writer: McapLogWriter | None = None,
        table: StreamTable | None = None,
        *,
        max_queue_bytes: int = 1 << 30,
        gap_restart_window: int = 1000,
        derivers: list[Any] | None = None,
        wall_offset_ns: int = 0,
        batch_interval_s: float = 0.01,
    ) -> None:
        self.writer = writer
        self.table = table
        self.max_queue_bytes = max_queue_bytes
        self.wall_offset_ns = wall_offset_ns
        self.batch_interval_s = batch_interval_s  # [s] the writer's pause between batches (see _run)
        self.gaps = GapTracker(restart_window=gap_restart_window)
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._enqueued_bytes = 0  # written under _lock by the Zenoh threads
        self._dequeued_bytes = 0  # written only by the writer thread
        self._lock = threading.Lock()
        self._last_ns = 0
        self.queue_high_water_bytes = 0
        self.batch_high_water = 0  # most samples taken from Zenoh's channel in one go (on_samples)
        self.received = 0
        self.written = 0
        self.malformed = 0
        self.unknown_streams = 0  # messages on keys that are no stream the recorder knows
        self.excluded_streams = 0  # messages of known streams left out by the configured ``streams``
        self.dropped_overflow = 0
        self.write_errors = 0
        self.derive_errors = 0
        self.last_error = ""
        self.first_log_ns = 0  # MCAP log time of the first message written (0: none yet)
        self._counts: dict[str, int] = {}  # messages per key (writer thread only)
        self.derivers = list(derivers or [])
        self._incoming: list[Any] = []  # derivers handed over by another thread (adopted by the writer)
        self.derived_written = 0
        self.extra_report: dict[str, Any] = {}  # added to the final report (e.g. the service's CPU share)
        self._abort = False  # stop(): give up draining, close the file
        self.dropped_at_stop = 0
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._started = False
        self._stopped = threading.Event()

    # --- Zenoh side (any thread) ---------------------------------------------------------------
    def on_sample(self, key: str, payload: bytes, recv_ns: int | None = None) -> None:
        """Enqueue one message; safe to call from the Zenoh callback thread; never blocks."""
        size = len(payload)
        with self._lock:  # Zenoh may call back from several threads; uncontended this is ~0.1 µs
            t_ns = time.monotonic_ns() if recv_ns is None else recv_ns
            if t_ns < self._last_ns:  # only a caller-given stamp can go back: keep file order = time order
                t_ns = self._last_ns
            self._last_ns = t_ns
            self.received += 1
            queued = self._enqueued_bytes - self._dequeued_bytes + size
            if queued > self.max_queue_bytes:
                self.dropped_overflow += 1
                return
            self._enqueued_bytes += size
            if queued > self.queue_high_water_bytes:
                self.queue_high_water_bytes = queued
            self._queue.put((key, payload, t_ns))

    def on_samples(self, batch: list[tuple[str, bytes]], since_ns: int | None = None,
                   until_ns: int | None = None) -> None:
        """Enqueue a batch of ``(key, payload)`` taken from Zenoh's channel in one go, in arrival
        order, under one lock. Each arrived after ``since_ns`` and by ``until_ns`` (default: now):
        their stamps are spread evenly over that window, the last at ``until_ns`` (without
        ``since_ns``: all at ``until_ns``), so a stamp errs by at most the window and never goes back."""
        n = len(batch)
        with self._lock:
            t_end = time.monotonic_ns() if until_ns is None else until_ns
            t0 = self._last_ns if since_ns is None or since_ns < self._last_ns else since_ns
            if t_end < t0:
                t_end = t0
            step = (t_end - t0) / n if since_ns is not None and n else 0.0
            self._last_ns = t_end
            self.received += len(batch)
            if len(batch) > self.batch_high_water:
                self.batch_high_water = len(batch)
            put, limit = self._queue.put, self.max_queue_bytes
            queued = self._enqueued_bytes - self._dequeued_bytes
            for i, (key, payload) in enumerate(batch, 1):
                size = len(payload)
                if queued + size > limit:
                    self.dropped_overflow += 1
                    continue
                queued += size
                self._enqueued_bytes += size
                put((key, payload, t_end - int((n - i) * step)))
            if queued > self.queue_high_water_bytes:
                self.queue_high_water_bytes = queued

    # --- lifecycle ---------------------------------------------------------------------------
    def attach(self, writer: McapLogWriter, table: StreamTable, derivers: list[Any] | None = None) -> None:
        """Give the recorder its file and stream table (before :meth:`start`)."""
        self.writer, self.table = writer, table
        self.derivers += list(derivers or [])

    def add_deriver(self, deriver: Any) -> None:
        """Hand a deriver over from any thread (e.g. one built in the background while recording
        already runs); the writer thread adopts it before its next message, writing the deriver's
        ``attachments()`` (name, media type, bytes) into the file."""
        self._incoming.append(deriver)

    def _adopt_derivers(self) -> None:
        while self._incoming:
            d = self._incoming.pop(0)
            for name, media_type, data in getattr(d, "attachments", list)():
                self.writer.add_attachment(name, media_type, data, time.time_ns())
            self.derivers.append(d)

    def start(self) -> None:
        if self.writer is None or self.table is None:
            raise RuntimeError("Recorder.start before attach(writer, table)")
        self._started = True
        self._thread.start()

    def stop(self, timeout_s: float = 3.0) -> dict[str, Any]:
        """Drain the queue for at most ``timeout_s``, write the final report as metadata, close the
        file; returns the report. What is still queued after ``timeout_s`` (a writer far behind on a
        starved machine) is dropped and counted (``dropped_at_stop``): a file closed with its summary
        is worth more than the last seconds, and the launcher kills a service that takes too long."""
        if self._started and not self._stopped.is_set():
            self._queue.put(_STOP)
            self._thread.join(timeout_s)
            if not self._stopped.is_set():
                self._abort = True
                self._thread.join(5.0)
        report = self.status()
        if self.writer is not None and not self.writer.closed and (not self._started or self._stopped.is_set()):
            self.writer.add_metadata("recorder_report", {k: _compact(v) for k, v in report.items()})
            self.writer.close()
        return report

    def status(self) -> dict[str, Any]:
        """Counters and per-stream gaps: what a status message or the exit report states."""
        w = self.writer
        return {
            "file": str(w.path) if w is not None else "",
            "received": self.received,
            "written": self.written,
            "derived_written": self.derived_written,
            "derive_errors": self.derive_errors,
            "missing": self.gaps.total_missing,
            "malformed": self.malformed,
            "unknown_streams": self.unknown_streams,
            "excluded_streams": self.excluded_streams,
            "dropped_overflow": self.dropped_overflow,
            "dropped_at_stop": self.dropped_at_stop,
            "write_errors": self.write_errors,
            "queue_bytes": self._enqueued_bytes - self._dequeued_bytes,
            "queue_high_water_bytes": self.queue_high_water_bytes,
            "receive_batch_high_water": self.batch_high_water,
            "bytes_written": w.bytes_written if w is not None else 0,
            "chunks_written": w.chunks_written if w is not None else 0,
            "streams": self.gaps.report(),
            "counts": dict(self._counts),
            "last_error": self.last_error,
            **self.extra_report,
        }

    @property
    def lossless(self) -> bool:
        return (self.gaps.total_missing == 0 and self.dropped_overflow == 0 and self.write_errors == 0
                and self.dropped_at_stop == 0)

    # --- writer thread -----------------------------------------------------------------------
    def _run(self) -> None:
        """Take the queue in batches: after a batch, sleep ``batch_interval_s`` so that the next wake-up
        finds a batch again. Waking for every message (~1 100/s in the sim profile) cost the writer
        thread as much CPU as all its encoding (a context switch and a GIL hand-over each); the
        arrival stamps are taken on the receiving side, so batching changes none of them."""
        get, get_nowait, pause = self._queue.get, self._queue.get_nowait, self.batch_interval_s
        try:
            stopping = False
            while not stopping:
                try:
                    item = get(timeout=0.05)
                except queue.Empty:
                    self._tick()
                    continue
                while True:
                    if item is _STOP:
                        stopping = True
                        break
                    if self._abort:
                        self.dropped_at_stop += 1
                    else:
                        self._write_one(*item)
                    try:
                        item = get_nowait()
                    except queue.Empty:
                        break
                if not stopping and pause > 0:
                    time.sleep(pause)
            while True:  # whatever a callback still in flight enqueued after the stop request
                try:
                    item = get_nowait()
                except queue.Empty:
                    break
                if item is _STOP:
                    continue
                if self._abort:
                    self.dropped_at_stop += 1
                else:
                    self._write_one(*item)
        finally:
            self._stopped.set()

    def _tick(self) -> None:
        try:
            self.writer.tick()
        except Exception as exc:
            self.write_errors += 1
            self.last_error = f"flush: {type(exc).__name__}: {exc}"
            log.exception("recorder: flush failed")

    def _write_one(self, key: str, payload: bytes, recv_ns: int) -> None:
        self._dequeued_bytes += len(payload)
        if self._incoming:
            self._adopt_derivers()
        spec = self.table.lookup(key)
        if spec is None:
            if self.table.excluded(key):
                self.excluded_streams += 1
            else:
                self.unknown_streams += 1
            return
        try:
            msg = spec.decode(payload)
            data, seq, publish_ns = spec.to_record(msg)
        except Exception as exc:  # malformed message: count, drop, keep recording
            self.malformed += 1
            self.last_error = f"{key}: {type(exc).__name__}: {exc}"[:300]
            return
        count = self._counts.get(key, 0)
        self._counts[key] = count + 1
        if seq is None:  # a stream without a sequence number (status): MCAP gets the arrival count
            seq = count
        else:
            self.gaps.observe(key, seq)
        log_ns = recv_ns + self.wall_offset_ns
        derived = [d for deriver in self.derivers if spec.name in deriver.streams
                   for d in self._derive(deriver, key, msg, log_ns)]
        try:
            for d in derived:
                if d.before:  # e.g. a camera transform that must exist before the image that needs it
                    self._write_derived(d, log_ns)
            channel = self.writer.channel(key, spec.schema_name, spec.schema_data,
                                          schema_encoding=spec.schema_encoding,
                                          message_encoding=spec.message_encoding, bulk=spec.bulk)
            self.writer.write(channel, data, log_ns, publish_ns or log_ns, seq)
            if not self.first_log_ns:
                self.first_log_ns = log_ns
            self.written += 1
            for d in derived:
                if not d.before:
                    self._write_derived(d, log_ns)
        except Exception as exc:  # disk full, closed file: count and report, never crash the service
            self.write_errors += 1
            self.last_error = f"write {key}: {type(exc).__name__}: {exc}"[:300]
            log.exception("recorder: write failed")

    def _write_derived(self, d: Derived, log_ns: int) -> None:
        channel = self.writer.channel(d.topic, d.schema_name, d.schema_data, schema_encoding=d.schema_encoding,
                                      message_encoding=d.message_encoding)
        self.writer.write(channel, d.data, log_ns, d.publish_ns or log_ns, d.sequence)
        self.derived_written += 1

    def _derive(self, deriver: Any, key: str, msg: Any, log_ns: int) -> list[Derived]:
        try:
            return deriver.feed(key, msg, log_ns)
        except Exception as exc:  # a derived view must never cost the recording
            self.derive_errors += 1
            self.last_error = f"derive {key}: {type(exc).__name__}: {exc}"[:300]
            return []


def _compact(value: Any) -> str:
    import json

    return value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))
