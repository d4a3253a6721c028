"""MCAP files for anycontact: a lean chunked writer whose file is valid after every chunk, a reader
that survives truncation, and a repair for files cut anyway.

Format (https://mcap.dev/spec): every stream is one channel (the Zenoh key expression is the
topic). Channels carry JSON with a JSON Schema, except the depth stream (protobuf
``foxglove.RawImage``, :mod:`.protobuf`); both are encodings Foxglove opens without plugins.
Log times are what the recorder gives (wall-clock ns since the Unix epoch; files written before
that change hold the host's monotonic clock: :func:`log_clock` tells which).

Why our own writer rather than ``mcap.writer.Writer``: the recorder's budget (≤ 10 % of a core
with 640x480 depth at 30 Hz) leaves no room for what that writer costs on top of the
compression: ~12 µs of Python per message, a CRC-32 of every chunk (0.3 ms per depth frame), and a
fixed zstd level 3 (3.1 ms per depth frame against 1.7 ms at level 1). Here a message is one
``struct.pack`` and two list appends (~2 µs); chunk integrity is the compressor's own frame
checksum (zstd: XXH64, lz4: xxHash32), ~20x cheaper than a CRC-32; the level is chosen.

Crash safety (``kill -9``): an open file is always a valid MCAP. Its layout is
``[magic, header, records][padding record][hole][DataEnd, Footer, magic]``: the padding is a private
record (opcode ``0xAC``; readers skip records they do not know) reaching a provisional end without
a summary, which the standard readers accept (``mcap.reader.make_reader`` then reads sequentially).
New records are written inside the padding first, followed by a new padding header, and only then
does one 9-byte write turn the old padding header into the first new record; when the room runs
out, a new provisional end is written further on before one 9-byte header makes the padding span
the old end (the room is a sparse hole: it takes no disk space, and ``close()`` truncates it). A
``kill -9`` therefore leaves a file that opens as it is and holds everything but the open chunk,
at most ``flush_interval_s`` of data; only a kill inside one of those 9- or 50-byte writes can cut it,
and :func:`repair_log` (run by a restarted recorder on its directory) ends such a file after its last
whole record. ``close()`` writes the full summary (schemas, channels, statistics, chunk / metadata /
attachment indexes), truncates and fsyncs.

:func:`read_log` reads any of these files (and files cut anywhere) record by record, checking
each chunk by decompressing it, and stops cleanly at the first incomplete record.
"""

from __future__ import annotations

import os
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

#: MCAP profile string; empty = no ROS-specific requirements (what Foxglove expects for JSON data).
PROFILE = ""
LIBRARY = "anycontact-recorder"
MAGIC = b"\x89MCAP0\r\n"
COMPRESSIONS = ("zstd", "lz4", "none")
#: zstd level when one is asked for (``zstd_level``); by default the writer uses :data:`ZSTD_DEPTH_PARAMS`
ZSTD_LEVEL = 1
#: zstd level of the chunks of the small (JSON) channels when none is asked for. Measured on a
#: 38.4 s demo recording (13.7 MB of compressed JSON, 0.2 s chunks): level 1 12.9 MB in 0.17 s of
#: CPU, :data:`ZSTD_DEPTH_PARAMS` 13.7 MB in 0.29 s, level 3 13.7 MB, level 6 13.2 MB in 1.0 s,
#: level 9 13.1 MB in 1.3 s.
ZSTD_SMALL_LEVEL = 1
#: zstd parameters of the default chunk compression, chosen by measurement on recorded kinect-sim
#: 640x480 depth frames (16-bit mm at the Kinect's disparity quantisation, 37 % zero pixels) in
#: chunks of 6 frames, on this project's 2-core host: level 1 (fast strategy, window 2^19) 80.3 kB
#: per frame in 2.2 ms; level 3 77.5 kB in 2.8 ms; these (double-fast strategy, window 2^19, hash
#: 2^15, chain 2^16, matches >= 5 bytes) 76.2 kB in 2.6 ms; a larger window (2^21-2^22, to reach
#: the previous frame) or long-distance matching 77-92 kB; negative levels -1/-3/-5 85-117 kB in
#: 1.6-2.2 ms; lz4 160 kB in 0.8-1.0 ms. Pre-passes on the mm values lose (row delta 87 kB,
#: previous-frame delta 105 kB, byte planes 86 kB); a pre-pass on the values' ranks wins (57.6 kB,
#: :mod:`.depth_codec`, the recorder's optional ``depth_encoding = "rank-delta8"``; not 16UC1).
#: At 30 frames/s the 5 % over level 1 is what keeps a 40 s demo below 100 MB (~91 MB of depth +
#: ~6 MB of the other streams).
#: Re-measured on 36 recorded frames each of the lwr4 and the iiwa7 sim (5 alternating runs, medians,
#: chunks of 6 frames): matches >= 4 bytes instead of 5 give 76.9 / 76.3 kB per frame instead of
#: 77.3 / 76.6 kB at the same CPU (2.28 / 1.97 ms against 2.46 / 2.01 ms, within the noise). The
#: stronger strategies that would bring a 40 s demo below 100 MB (<= ~72 kB per frame) cost more
#: than a core can spare at 30 frames/s: greedy 74.4 kB in 4.2 ms, lazy 74.4 kB in 5.3 ms, level 5
#: 73.7 kB in 5.5 ms, btopt 68.2 kB in 36 ms, level 19 57.0 kB in 150 ms per frame.
ZSTD_DEPTH_PARAMS = {"window_log": 19, "hash_log": 15, "chain_log": 16, "search_log": 1, "min_match": 4,
                     "target_length": 0}

# opcodes
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log time, publish time
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4


def _str(s: str) -> bytes:
    b = s.encode()
    return struct.pack("<I", len(b)) + b


def _map_str(d: dict[str, str]) -> bytes:
    body = b"".join(_str(k) + _str(v) for k, v in d.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _footer(summary_start: int = 0, summary_offset_start: int = 0, crc: int = 0) -> bytes:
    return _record(OP_FOOTER, struct.pack("<QQI", summary_start, summary_offset_start, crc))


#: the end of a file still being written (or repaired): a valid end without a summary
PROVISIONAL_END = _record(OP_DATA_END, struct.pack("<I", 0)) + _footer() + MAGIC
#: a private record (MCAP reserves opcodes 0x80-0xFF for applications; readers skip records they do
#: not know) that spans the space between the data and the provisional end of an open file
OP_PAD = 0xAC
#: room kept between the data and the provisional end of an open file (a sparse hole: no disk space)
RESERVE_BYTES = 16 << 20


class _OpenChunk:
    """The chunk one group of channels is filling: its records (message headers and payload
    buffers, joined only when the chunk is written), their length, log-time range, the
    per-channel message index (channel -> flat [log time, offset in the chunk, ...]) and the
    group's compressor."""

    __slots__ = ("compress", "end", "index", "length", "parts", "start")

    def __init__(self, compress: ChunkCompressor) -> None:
        self.parts: list[bytes | memoryview] = []
        self.length = 0
        self.start = self.end = 0
        self.index: dict[int, list[int]] = {}
        self.compress = compress


class ChunkCompressor:
    """``compression`` (``zstd``, ``lz4``, ``none``) as a bytes -> bytes call; zstd with
    :data:`ZSTD_DEPTH_PARAMS` when ``level`` is None; every frame carries its content checksum."""

    def __init__(self, compression: str, level: int | None) -> None:
        self.name = "" if compression == "none" else compression
        if compression == "zstd":
            import zstandard

            if level is None:
                params = zstandard.ZstdCompressionParameters(strategy=zstandard.STRATEGY_DFAST, write_checksum=1,
                                                             write_content_size=1, **ZSTD_DEPTH_PARAMS)
                self._fn = zstandard.ZstdCompressor(compression_params=params).compress
            else:
                self._fn = zstandard.ZstdCompressor(level=level, write_checksum=True,
                                                    write_content_size=True).compress
        elif compression == "lz4":
            import lz4.frame

            def lz4_compress(data: bytes) -> bytes:
                return lz4.frame.compress(data, content_checksum=True, store_size=True)

            self._fn = lz4_compress
        else:
            self._fn = bytes

    def __call__(self, data: bytes) -> bytes:
        return self._fn(data)


@dataclass
class _Stats:
    messages: int = 0
    start: int = 0
    end: int = 0
    per_channel: dict[int, int] = field(default_factory=dict)


class McapLogWriter:
    """Chunked MCAP writer, valid after every chunk (see the module docstring). Not thread-safe:
    one writer thread owns it (the recorder's). ``path`` is created; an existing file is refused
    (a recording is never overwritten).

    Two chunk streams: the channels registered ``bulk`` (large binary images: the depth frames)
    fill chunks of their own, every other channel shares the other one. Mixed into one chunk, each
    614 kB depth frame pushed the JSON messages before it out of the compressor's 512 kB window
    (and the JSON lowered the depth's compression): kept apart, a 38.4 s demo recording shrinks by
    ~2.4 MB of its ~104 MB. Both chunks are written together (the small one first), so they cover
    the same span of log time and the next pair starts after both: :func:`read_log` merges each
    such pair by log time; indexed readers (Foxglove, ``mcap``'s ``log_time_order``) sort anyway.

    chunk_size: bytes of uncompressed records after which a group's chunk is closed (with the other's).
    flush_interval_s: non-empty chunks older than this are closed and written on the next
        ``write`` or ``tick``; bounds what a ``kill -9`` can lose.
    compression: ``zstd`` (default: the bulk chunks with :data:`ZSTD_DEPTH_PARAMS`, the others at
        level :data:`ZSTD_SMALL_LEVEL`; ``zstd_level``: both at that level), ``lz4`` or ``none``.
    bulk_zstd_level: the bulk chunks' zstd level instead (e.g. 1 for depth already rank-delta coded,
        :mod:`.depth_codec`, where the double-fast search buys nothing).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        compression: str = "zstd",
        chunk_size: int = 4 << 20,
        flush_interval_s: float = 0.2,
        zstd_level: int | None = None,
        reserve_bytes: int = RESERVE_BYTES,
        bulk_zstd_level: int | None = None,
    ) -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression must be one of {list(COMPRESSIONS)}, got {compression!r}")
        self.path = Path(path)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._compress = ChunkCompressor(compression, zstd_level if bulk_zstd_level is None else bulk_zstd_level)
        self._small = _OpenChunk(ChunkCompressor(compression, ZSTD_SMALL_LEVEL if zstd_level is None else zstd_level))
        self._bulk = _OpenChunk(self._compress)
        self._group_of: dict[int, _OpenChunk] = {}  # channel id -> the chunk it fills
        self.chunk_size = chunk_size
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._pos = 0  # file offset where the next records go (the padding record starts here)
        self._cap = 0  # the open file's size: the provisional end occupies its last bytes
        self.reserve_bytes = max(int(reserve_bytes), 4096)
        self._out: list[bytes] = []  # data-section records waiting for the next write (schemas, metadata ...)
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._schema_records: list[bytes] = []
        self._channels: dict[str, int] = {}
        self._channel_records: list[bytes] = []
        self._pending_since_ns: int | None = None  # monotonic ns of the first message of the open chunks
        self._chunk_indexes: list[bytes] = []
        self._metadata_indexes: list[bytes] = []
        self._attachment_indexes: list[bytes] = []
        self._stats = _Stats()
        self._metadata_count = 0
        self._attachment_count = 0
        self.messages_written = 0
        self.bytes_written = 0  # message payload bytes (uncompressed)
        self.chunks_written = 0
        self.closed = False
        head = MAGIC + _record(OP_HEADER, _str(PROFILE) + _str(LIBRARY))
        self._cap = len(head) + 9 + self.reserve_bytes + len(PROVISIONAL_END)
        self._pwrite(head + self._pad_header(len(head)), 0)  # a kill right here: repair_log ends it
        self._pwrite(PROVISIONAL_END, self._cap - len(PROVISIONAL_END))
        self._pos = len(head)

    # -- records ---------------------------------------------------------------------------------
    def channel(self, topic: str, schema_name: str, schema_data: bytes, *, schema_encoding: str = "jsonschema",
                message_encoding: str = "json", metadata: dict[str, str] | None = None, bulk: bool = False) -> int:
        """The channel id for ``topic``, registered on first use with its schema; ``bulk``: its
        messages fill the chunks of the large binary channels (see the class docstring)."""
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        skey = (schema_name, schema_encoding, schema_data)
        schema_id = self._schemas.get(skey)
        if schema_id is None:
            schema_id = self._schemas[skey] = len(self._schemas) + 1
            rec = _record(OP_SCHEMA, struct.pack("<H", schema_id) + _str(schema_name) + _str(schema_encoding)
                          + struct.pack("<I", len(schema_data)) + schema_data)
            self._schema_records.append(rec)
            self._out.append(rec)
        channel_id = self._channels[topic] = len(self._channels) + 1
        self._group_of[channel_id] = self._bulk if bulk else self._small
        rec = _record(OP_CHANNEL, struct.pack("<HH", channel_id, schema_id) + _str(topic) + _str(message_encoding)
                      + _map_str(metadata or {}))
        self._channel_records.append(rec)
        self._out.append(rec)
        return channel_id

    @property
    def open_messages(self) -> int:
        """Messages in the chunks not yet written (what a ``kill -9`` now would lose)."""
        return sum(len(flat) for g in (self._small, self._bulk) for flat in g.index.values()) // 2

    def has_channel(self, topic: str) -> bool:
        return topic in self._channels

    def write(self, channel_id: int, data: bytes | memoryview | tuple[bytes | memoryview, ...], log_time_ns: int,
              publish_time_ns: int, sequence: int) -> None:
        """Append one message (``sequence`` modulo 2**32, MCAP's field width). ``data``: the message
        bytes, or a tuple of buffers that are the message one after the other (held, not copied,
        until the chunk is written: e.g. a depth image's header, its pixels as received, its tail)."""
        g = self._group_of[channel_id]
        offset = g.length
        if type(data) is tuple:
            n = sum(map(len, data))
            g.parts.append(_MESSAGE_HEAD.pack(OP_MESSAGE, 22 + n, channel_id, sequence & 0xFFFFFFFF,
                                              log_time_ns, publish_time_ns))
            g.parts += data
        else:
            n = len(data)
            g.parts.append(_MESSAGE_HEAD.pack(OP_MESSAGE, 22 + n, channel_id, sequence & 0xFFFFFFFF,
                                              log_time_ns, publish_time_ns))
            g.parts.append(data)
        g.length = offset + 31 + n
        idx = g.index.get(channel_id)
        if idx is None:
            idx = g.index[channel_id] = []
        idx.append(log_time_ns)
        idx.append(offset)
        if offset == 0:
            g.start = g.end = log_time_ns
            if self._pending_since_ns is None:
                self._pending_since_ns = time.monotonic_ns()
        elif log_time_ns > g.end:
            g.end = log_time_ns
        elif log_time_ns < g.start:
            g.start = log_time_ns
        self.messages_written += 1
        self.bytes_written += n
        if g.length >= self.chunk_size or time.monotonic_ns() - self._pending_since_ns >= self._flush_interval_ns:
            self.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (string map), e.g. the run description or the recorder's final report."""
        rec = _record(OP_METADATA, _str(name) + _map_str({k: str(v) for k, v in data.items()}))
        offset = self._pos + sum(len(b) for b in self._out)
        self._metadata_indexes.append(_record(OP_METADATA_INDEX, struct.pack("<QQ", offset, len(rec)) + _str(name)))
        self._metadata_count += 1
        self._out.append(rec)

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int = 0) -> None:
        """An attachment (a file carried inside the recording, e.g. the robot's URDF)."""
        create = time.time_ns()
        body = (struct.pack("<QQ", log_time_ns, create) + _str(name) + _str(media_type)
                + struct.pack("<Q", len(data)) + data)
        body += struct.pack("<I", zlib.crc32(body))
        rec = _record(OP_ATTACHMENT, body)
        offset = self._pos + sum(len(b) for b in self._out)
        self._attachment_indexes.append(_record(OP_ATTACHMENT_INDEX, struct.pack(
            "<QQQQQ", offset, len(rec), log_time_ns, create, len(data)) + _str(name) + _str(media_type)))
        self._attachment_count += 1
        self._out.append(rec)

    # -- chunks and the file ---------------------------------------------------------------------
    def tick(self, now_ns: int | None = None) -> None:
        """Write the open chunk if it has been open longer than the flush interval."""
        if self._pending_since_ns is None:
            return
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        if now_ns - self._pending_since_ns >= self._flush_interval_ns:
            self.flush()

    def flush(self) -> None:
        """Write the open chunks and any waiting records; the file is a valid MCAP afterwards."""
        self._close_chunks()
        if self._out:
            self._append()

    def _close_chunks(self) -> None:
        """Both groups' chunks into the waiting records, the small channels' first (see the class docstring)."""
        for g in (self._small, self._bulk):
            if g.parts:
                self._close_chunk(g)
        self._pending_since_ns = None

    def _close_chunk(self, g: _OpenChunk) -> None:
        raw = b"".join(g.parts)
        data = g.compress(raw)
        name = g.compress.name
        body = struct.pack("<QQQI", g.start, g.end, len(raw), 0) + _str(name) + struct.pack("<Q", len(data))
        chunk_offset = self._pos + sum(len(b) for b in self._out)
        chunk_head = struct.pack("<BQ", OP_CHUNK, len(body) + len(data)) + body
        chunk_len = len(chunk_head) + len(data)
        index_offsets = []
        index_records = []
        at = chunk_offset + chunk_len
        for channel_id, flat in g.index.items():
            rec = _record(OP_MESSAGE_INDEX, struct.pack(f"<HI{len(flat)}Q", channel_id, 8 * len(flat), *flat))
            index_offsets.append(struct.pack("<HQ", channel_id, at))
            index_records.append(rec)
            at += len(rec)
        offsets = b"".join(index_offsets)
        self._chunk_indexes.append(_record(OP_CHUNK_INDEX, struct.pack(
            "<QQQQI", g.start, g.end, chunk_offset, chunk_len, len(offsets)) + offsets
            + struct.pack("<Q", at - chunk_offset - chunk_len) + _str(name)
            + struct.pack("<QQ", len(data), len(raw))))
        self._out += [chunk_head, data, *index_records]
        st = self._stats
        if st.messages == 0 or g.start < st.start:
            st.start = g.start
        st.end = max(st.end, g.end)
        for channel_id, flat in g.index.items():
            st.per_channel[channel_id] = st.per_channel.get(channel_id, 0) + len(flat) // 2
            st.messages += len(flat) // 2
        g.parts = []
        g.length = 0
        g.index = {}
        self.chunks_written += 1

    # -- the file: valid whenever a kill can strike ------------------------------------------------
    #
    # An open file is [magic, header, records ...][padding record][hole][DataEnd, Footer, magic]:
    # readers read the records and skip the padding up to the provisional end. Appending writes the
    # new records *inside* the padding first (a kill there changes nothing a reader sees), with a new
    # padding header after them, and only then turns the old padding header into the first new
    # record with one 9-byte write. Growing writes a new provisional end further on first (the file
    # still reads up to the old end), then one 9-byte padding header spanning both. A kill can only
    # cut the file inside those 9- or 50-byte writes (repair_log mends that).

    def _pwrite(self, data: bytes | memoryview, at: int) -> None:
        view = memoryview(data)
        while view:  # pwrite may write less than asked (signals, quotas): go on from there
            n = os.pwrite(self._fd, view, at)
            view, at = view[n:], at + n

    def _pad_header(self, at: int) -> bytes:
        """A padding record header at ``at`` whose body reaches the provisional end."""
        return struct.pack("<BQ", OP_PAD, self._cap - len(PROVISIONAL_END) - at - 9)

    def _ensure_room(self, n: int) -> None:
        """Make the padding at ``_pos`` long enough for ``n`` bytes of records plus a padding header."""
        if self._pos + n + 9 + len(PROVISIONAL_END) <= self._cap:
            return
        self._cap = self._pos + n + 9 + len(PROVISIONAL_END) + self.reserve_bytes
        self._pwrite(PROVISIONAL_END, self._cap - len(PROVISIONAL_END))  # the file grows; old end still read
        self._pwrite(self._pad_header(self._pos), self._pos)  # the padding now spans the old end too

    def _append(self) -> None:
        """Write the waiting records (see above); the file stays a valid MCAP at every instant."""
        data = b"".join(self._out)
        self._out = []
        self._ensure_room(len(data))
        end = self._pos + len(data)
        body = memoryview(data)[9:]
        pad = self._pad_header(end)
        n = os.pwritev(self._fd, [body, pad], self._pos + 9)  # inside the padding: invisible to readers
        if n < len(body) + len(pad):
            self._pwrite(memoryview(bytes(body) + pad)[n:], self._pos + 9 + n)
        self._pwrite(memoryview(data)[:9], self._pos)  # the padding header becomes the first new record
        self._pos = end

    def _summary(self, summary_start: int) -> tuple[bytes, int]:
        groups: list[tuple[int, list[bytes]]] = [
            (OP_SCHEMA, self._schema_records),
            (OP_CHANNEL, self._channel_records),
        ]
        st = self._stats
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in st.per_channel.items())
        stats = _record(OP_STATISTICS, struct.pack(
            "<QHIIIIQQI", st.messages, len(self._schemas), len(self._channels), self._attachment_count,
            self._metadata_count, self.chunks_written, st.start, st.end, len(counts)) + counts)
        groups += [(OP_STATISTICS, [stats]), (OP_CHUNK_INDEX, self._chunk_indexes),
                   (OP_ATTACHMENT_INDEX, self._attachment_indexes), (OP_METADATA_INDEX, self._metadata_indexes)]
        parts: list[bytes] = []
        offsets: list[bytes] = []
        at = summary_start
        for opcode, records in groups:
            if not records:
                continue
            blob = b"".join(records)
            offsets.append(_record(OP_SUMMARY_OFFSET, struct.pack("<BQQ", opcode, at, len(blob))))
            parts.append(blob)
            at += len(blob)
        summary_offset_start = at
        return b"".join(parts + offsets), summary_offset_start

    def close(self, fsync: bool = True) -> None:
        """Write the last chunk, the summary and the footer (one write over the provisional end);
        optionally fsync (survives a power loss)."""
        if self.closed:
            return
        self.closed = True
        self._close_chunks()
        self._out.append(_record(OP_DATA_END, struct.pack("<I", 0)))
        summary_start = self._pos + sum(len(b) for b in self._out)
        summary, summary_offset_start = self._summary(summary_start)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", OP_FOOTER, _FOOTER_LEN - 9, summary_start, summary_offset_start), crc)
        self._out.append(summary + _footer(summary_start, summary_offset_start, crc) + MAGIC)
        self._append()  # until the truncate, readers stop at the real footer, the old end behind it unread
        os.ftruncate(self._fd, self._pos)
        if fsync:
            os.fsync(self._fd)
        os.close(self._fd)


# --------------------------------------------------------------------------- reading

def log_clock(metadata: dict[str, dict[str, str]]) -> str:
    """``"wall"`` when a recording's log times are Unix-epoch ns (recorder metadata
    ``run.log_time = wall``), else ``"monotonic"`` (recordings made before that change)."""
    return "wall" if metadata.get("run", {}).get("log_time") == "wall" else "monotonic"


@dataclass(frozen=True, slots=True)
class LoggedMessage:
    """One recorded message; times in ns (see the module docstring). ``encoding`` is the channel's
    message encoding (``json`` or ``protobuf``)."""

    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    encoding: str = "json"


@dataclass
class LogContents:
    """What :func:`read_log` found besides the messages."""

    complete: bool = False  # the summary-bearing footer was reached (the writer closed the file)
    ended: bool = False  # the file ends with a valid footer (closed, provisional end or repaired)
    truncated_reason: str = ""  # why reading stopped early, "" when the file ended properly
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    channels: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> (topic, schema, encoding)
    schemas: dict[str, bytes] = field(default_factory=dict)  # schema name -> schema data
    attachments: dict[str, bytes] = field(default_factory=dict)  # name -> data
    chunks: int = 0


def _log_time(m: LoggedMessage) -> int:
    return m.log_time_ns


def read_log(path: str | os.PathLike[str], contents: LogContents | None = None) -> Iterator[LoggedMessage]:
    """Yield every message of an MCAP file in log-time order, tolerating a file cut anywhere.

    Reads sequentially (no summary needed); each chunk is decompressed (which checks its frame
    checksum, or its CRC when it has one). Chunks whose log-time ranges overlap (the writer's small
    and bulk chunks of the same span, :class:`McapLogWriter`) are merged by log time, messages of
    equal time in file order; otherwise messages come in file order. Reading stops at the first
    incomplete or corrupt record (what was read before it is still yielded) and says why in
    ``contents.truncated_reason``. Pass a :class:`LogContents` to receive the metadata, channels and
    attachments and whether the file was complete.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    contents = LogContents() if contents is None else contents
    schema_names: dict[int, str] = {}
    pending: list[LoggedMessage] = []  # messages of chunks that may still overlap the next one
    pending_end = 0  # the latest message end time of those chunks
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=False)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, struct.error, EOFError, ValueError, OSError, UnicodeDecodeError) as exc:
                contents.truncated_reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                break
            into = pending
            if isinstance(record, Chunk):
                if pending and record.message_start_time >= pending_end:  # no overlap: the earlier ones are done
                    pending.sort(key=_log_time)
                    yield from pending
                    pending.clear()
                try:
                    inner = breakup_chunk(record, validate_crc=record.uncompressed_crc != 0)
                except Exception as exc:  # any decompression/checksum/parse failure means a cut chunk
                    contents.truncated_reason = f"corrupt or incomplete chunk: {type(exc).__name__}: {exc}"
                    break
                contents.chunks += 1
                pending_end = max(pending_end, record.message_end_time) if pending else record.message_end_time
            else:
                inner = [record]
                if isinstance(record, Message):  # outside any chunk: after what the chunks before held
                    pending.sort(key=_log_time)
                    yield from pending
                    pending.clear()
                    into = []
            for rec in inner:
                if isinstance(rec, Message):
                    topic, schema_name, encoding = contents.channels.get(rec.channel_id, ("?", "", ""))
                    into.append(LoggedMessage(topic, schema_name, rec.log_time, rec.publish_time, rec.sequence,
                                              rec.data, encoding))
                elif isinstance(rec, Schema):
                    schema_names[rec.id] = rec.name
                    contents.schemas[rec.name] = rec.data
                elif isinstance(rec, Channel):
                    contents.channels[rec.id] = (rec.topic, schema_names.get(rec.schema_id, ""), rec.message_encoding)
                elif isinstance(rec, Metadata):
                    contents.metadata[rec.name] = dict(rec.metadata)
                elif type(rec).__name__ == "Attachment":
                    contents.attachments[rec.name] = rec.data
                elif isinstance(rec, Footer):
                    contents.ended = True
                    contents.complete = contents.complete or rec.summary_start != 0
                elif isinstance(rec, DataEnd):
                    pass
            if into is not pending:
                yield from into
    pending.sort(key=_log_time)
    yield from pending


# --------------------------------------------------------------------------- closing check and repair

def is_ended(path: str | os.PathLike[str]) -> bool:
    """Does the file end with a footer and the magic, preceded by its summary or (no summary) by
    the ``DataEnd`` record? True for closed files, provisional ends and repaired files."""
    end_len = 13 + _FOOTER_LEN + len(MAGIC)
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            size = f.tell()
            if size < len(MAGIC) + end_len:
                return False
            f.seek(size - end_len)
            tail = f.read()
    except OSError:
        return False
    footer = tail[13:13 + _FOOTER_LEN]
    if tail[-len(MAGIC):] != MAGIC or footer[0] != OP_FOOTER or struct.unpack("<Q", footer[1:9])[0] != 20:
        return False
    summary_start = struct.unpack("<Q", footer[9:17])[0]
    return summary_start != 0 or (tail[0] == OP_DATA_END and struct.unpack("<Q", tail[1:9])[0] == 4)


@dataclass
class RepairResult:
    path: Path
    repaired: bool  # False: the file already ended properly (nothing done)
    kept_bytes: int = 0
    dropped_bytes: int = 0
    reason: str = ""


def _chunk_ok(f: BinaryIO, offset: int, length: int) -> bool:
    from mcap.stream_reader import StreamReader, breakup_chunk

    f.seek(offset)
    raw = f.read(9 + length)
    try:
        reader = StreamReader(_Bytes(MAGIC + raw), emit_chunks=True, validate_crcs=False)
        chunk = next(reader.records)
        breakup_chunk(chunk, validate_crc=chunk.uncompressed_crc != 0)
    except Exception:
        return False
    return True


class _Bytes:
    """A minimal readable stream over bytes (StreamReader wants ``read``)."""

    def __init__(self, data: bytes) -> None:
        self._data, self._pos = data, 0

    def read(self, n: int = -1) -> bytes:
        end = len(self._data) if n < 0 else self._pos + n
        out = self._data[self._pos:end]
        self._pos = min(end, len(self._data))
        return out


def repair_log(path: str | os.PathLike[str]) -> RepairResult:
    """End a cut MCAP file properly: keep every whole record up to the first cut one (the last
    chunk is checked by decompressing it), truncate there, append ``DataEnd`` + footer + magic.

    The result opens with the standard readers (without a summary: they read it sequentially).
    Files that already end properly are left untouched."""
    path = Path(path)
    if is_ended(path):
        return RepairResult(path, False, kept_bytes=path.stat().st_size)
    size = path.stat().st_size
    good = 0
    last_chunk: tuple[int, int] | None = None
    reason = ""
    with open(path, "r+b") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{path}: not an MCAP file (bad magic)")
        pos = good = len(MAGIC)
        while True:
            head = f.read(9)
            if len(head) < 9:
                reason = "cut in a record header" if head else "end of file"
                break
            opcode, length = struct.unpack("<BQ", head)
            if opcode == 0 or (OP_DATA_END < opcode != OP_PAD) or pos + 9 + length > size:
                reason = f"record at {pos} (opcode {opcode:#x}, {length} bytes) runs past the end or is garbage"
                break
            if opcode == OP_PAD:  # the data of an open file ends here
                reason = f"padding of an open file at {pos}"
                break
            if opcode in (OP_DATA_END, OP_FOOTER):  # an old provisional end left in the middle: stop here
                reason = f"old end record at {pos}"
                break
            if opcode == OP_CHUNK:
                last_chunk = (pos, length)
            pos += 9 + length
            f.seek(pos)
            good = pos
        if last_chunk is not None and last_chunk[0] + 9 + last_chunk[1] == good and not _chunk_ok(f, *last_chunk):
            good = last_chunk[0]
            reason += "; last chunk does not decompress"
        f.truncate(good)
        f.seek(good)
        f.write(PROVISIONAL_END)
        f.flush()
        os.fsync(f.fileno())
    return RepairResult(path, True, kept_bytes=good, dropped_bytes=size - good, reason=reason)


def main(argv: list[str] | None = None) -> int:
    """``python -m anycontact.common.recording.mcap_log --repair FILE...``: end cut recordings."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m anycontact.common.recording.mcap_log", description=main.__doc__)
    p.add_argument("--repair", nargs="+", required=True, metavar="FILE", help="MCAP files to end properly")
    a = p.parse_args(argv)
    for f in a.repair:
        r = repair_log(f)
        print(f"{f}: " + (f"repaired, kept {r.kept_bytes} bytes, dropped {r.dropped_bytes} ({r.reason})"
                          if r.repaired else "already ends properly"))
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
