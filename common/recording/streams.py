"""Which anycontact stream is which message, and how each is written to and read back from MCAP.

The stream segment of a key ``anycontact/<robot>/<service>/<stream>`` (:mod:`anycontact.common.topics`) names
the message type (:mod:`anycontact.common.messages`). On the wire messages are msgpack; in the file they are
JSON with the message's own field names (msgspec's JSON: floats in shortest round-trip form, so a
replayed message is bit-identical in every float; the fabric forbids NaN/inf on the wire).

Depth frames are the exception: protobuf ``foxglove.RawImage`` (``16UC1``, little-endian mm) with
the frame's other fields in numbered extension fields (:mod:`.protobuf`), so Foxglove's Image and
3D panels show them natively and :func:`decode_record` rebuilds the exact :class:`DepthFrame`.
Cost per 640x480 frame on this project's 2-core host: 0.07 ms to encode (base64 JSON, the format
before: 1.3-2.6 ms) and 614 kB before chunk compression (820 kB as base64 JSON). Recordings made with the
JSON depth channel still read back (:func:`decode_record` tells them apart by the channel's
message encoding).

Clocks: MCAP log and publish times are wall-clock ns (the recorder adds ``wall_offset_ns``, its
``time.time_ns() - time.monotonic_ns()`` at start, to monotonic stamps); the messages keep the
robot's and services' monotonic stamps untouched. The depth frame's Foxglove ``timestamp`` is the
wall-clock view of its capture stamp, so it lines up with the frame transforms of the same instant.
"""

from __future__ import annotations

import base64
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import msgspec
import numpy as np

from anycontact.common import messages as m
from anycontact.common import topics as tp
from anycontact.common.recording import check_depth_encoding, depth_codec
from anycontact.common.recording.jsonschema import schema_json
from anycontact.common.recording.protobuf import (
    RAW_IMAGE_DESCRIPTOR,
    RAW_IMAGE_SCHEMA_NAME,
    RawImage,
    decode_raw_image,
    encode_raw_image,
    iter_fields,
    raw_image_head_tail,
)


@dataclass(frozen=True)
class StreamSpec:
    """How one stream is recorded.

    name: short stream name used in reports and ``--only`` filters (e.g. ``state``).
    schema_name / schema_data: the MCAP schema (JSON Schema text for JSON channels, a protobuf
        FileDescriptorSet for protobuf ones) and its ``schema_encoding``.
    decode: wire payload → message; raises on a malformed payload (counted and dropped).
    to_record: message → (record in ``message_encoding``: bytes, or a tuple of buffers that
        together are the record (written one after the other, never joined here), sequence number or None when the
        stream has none, MCAP publish time ns or 0 = the log time).
    """

    name: str
    schema_name: str
    schema_data: bytes
    decode: Callable[[bytes], Any]
    to_record: Callable[[Any], tuple[bytes | tuple[bytes | memoryview, ...], int | None, int]]
    schema_encoding: str = "jsonschema"
    message_encoding: str = "json"
    bulk: bool = False  # large binary records (depth images): chunks of their own (McapLogWriter.channel)


class StreamTable:
    """Maps a Zenoh key expression (concrete key) to its :class:`StreamSpec`."""

    def __init__(self, specs_by_key: dict[str, StreamSpec], fallback: StreamSpec | None = None) -> None:
        self._by_key = dict(specs_by_key)
        self._fallback = fallback

    def lookup(self, key: str) -> StreamSpec | None:
        spec = self._by_key.get(key)
        return self._fallback if spec is None else spec

    def excluded(self, key: str) -> bool:
        """Whether ``key`` (for which :meth:`lookup` gave None) is a known stream left out of the
        recording on purpose, rather than one this table does not know."""
        return False

    def keys(self) -> list[str]:
        return list(self._by_key)


class Derived(NamedTuple):
    """A record of a channel the recorder derives for viewing (scene, transforms, calibration ...).
    ``before``: write it before the message it was derived from (a transform an image needs)."""

    topic: str
    schema_name: str
    schema_data: bytes
    schema_encoding: str
    message_encoding: str
    data: bytes
    sequence: int
    publish_ns: int = 0
    before: bool = False

#: stream segment -> message type
STREAM_TYPES: dict[str, type[msgspec.Struct]] = {
    tp.STATE: m.RobotState,
    tp.TIMING: m.CycleTiming,
    tp.ESTIMATE: m.ContactEstimate,
    tp.COMMAND: m.TorqueCommand,
    tp.CONTACTS: m.ContactLocation,
    tp.DEPTH: m.DepthFrame,
    tp.GROUND_TRUTH: m.GroundTruth,
    tp.STATUS: m.ServiceStatus,
}
TYPES_BY_NAME: dict[str, type[msgspec.Struct]] = {t.__name__: t for t in m.ALL_TYPES}
DEPTH_SCHEMA_NAME = "foxglove.RawImage"


def _seq_state(msg: Any) -> int:
    return msg.seq


def _seq_contacts(msg: m.ContactLocation) -> int:
    """Perception's publication counter when it sends one; else the depth frame's seq (which has
    gaps wherever perception skipped a frame, so gaps then do not prove a loss)."""
    return msg.pub_seq if msg.pub_seq >= 0 else msg.frame_seq


def _no_seq(msg: Any) -> None:
    return None


#: message type -> (sequence number used for gap accounting or None, publish stamp [ns])
SEQ_AND_STAMP: dict[type, tuple[Callable[[Any], int | None], Callable[[Any], int]]] = {
    m.RobotState: (_seq_state, lambda x: x.stamps.state_pub),
    m.CycleTiming: (_seq_state, lambda x: x.stamps.cmd_sent),
    m.ContactEstimate: (_seq_state, lambda x: x.stamps.est_pub),
    m.TorqueCommand: (_seq_state, lambda x: x.stamps.cmd_pub),
    m.ContactLocation: (_seq_contacts, lambda x: x.pub_stamp),
    m.DepthFrame: (_seq_state, lambda x: x.stamp),
    # ground truth: seq is the robot's when known (0 otherwise), fri_seq the emulator's uint16
    # counter; gap accounting uses seq when known, else the unwrapped fri_seq (see make_spec)
    m.GroundTruth: (_no_seq, lambda x: x.stamp),
    m.ServiceStatus: (_no_seq, lambda x: x.stamp),
}


class Unwrap16:
    """Unwraps a uint16 counter (FRI sendSeqCount) into a monotonically increasing integer."""

    def __init__(self) -> None:
        self._last: int | None = None
        self._base = 0

    def __call__(self, raw: int) -> int:
        if self._last is not None and raw < self._last and self._last - raw > 0x8000:
            self._base += 0x10000
        self._last = raw
        return self._base + raw


# --------------------------------------------------------------------------- depth as RawImage

def camera_frame_id(camera_service: str) -> str:
    """The Foxglove / TF frame of a camera's depth image (optical frame: x right, y down, z forward)."""
    return f"{camera_service}_depth_optical"


#: the depth frame with its image a view into the received payload (re-exported for the recorder)
DepthFrameView = m.DepthFrameView


def _raw_image_of(frame: m.DepthFrame, frame_id: str, wall_offset_ns: int) -> RawImage:
    return RawImage(
        timestamp_ns=frame.stamp + wall_offset_ns if frame.stamp else 0, frame_id=frame_id, width=frame.width,
        height=frame.height, encoding="16UC1", step=2 * frame.width, data=frame.depth, source=frame.source,
        seq=frame.seq, stamp_ns=frame.stamp, fx=frame.fx, fy=frame.fy, cx=frame.cx, cy=frame.cy,
        T_world_camera=list(frame.T_world_camera), v=frame.v)


def depth_to_raw_image(frame: m.DepthFrame, frame_id: str, wall_offset_ns: int = 0) -> bytes:
    """The protobuf foxglove.RawImage of a depth frame, carrying every DepthFrame field."""
    return encode_raw_image(_raw_image_of(frame, frame_id, wall_offset_ns))


def depth_to_raw_image_parts(frame: m.DepthFrame, frame_id: str,
                             wall_offset_ns: int = 0) -> tuple[bytes, bytes | memoryview, bytes]:
    """:func:`depth_to_raw_image` as (head, the frame's own depth buffer, tail): the same bytes
    once written one after the other, with the image not copied."""
    head, tail = raw_image_head_tail(_raw_image_of(frame, frame_id, wall_offset_ns), len(frame.depth))
    return head, frame.depth, tail




def depth_to_rank_delta_parts(frame: m.DepthFrame, frame_id: str, encoder: depth_codec.RankDeltaEncoder,
                              wall_offset_ns: int = 0) -> tuple[bytes, bytes, bytes]:
    """The RawImage of a depth frame with its pixels in :data:`~.depth_codec.ENCODING`, as (head, data, tail)."""
    img = _raw_image_of(frame, frame_id, wall_offset_ns)
    img.encoding = depth_codec.ENCODING
    data = encoder.encode(frame.depth, frame.width)
    head, tail = raw_image_head_tail(img, len(data))
    return head, data, tail


def depth_from_raw_image(data: bytes | memoryview) -> m.DepthFrame:
    """Rebuild the DepthFrame recorded by :func:`depth_to_raw_image` or :func:`depth_to_rank_delta_parts`
    (raises ValueError when malformed)."""
    img = decode_raw_image(data)
    if img.encoding == depth_codec.ENCODING:
        img.data = depth_codec.decode(img.data, img.width, img.height)
    elif img.encoding not in ("16UC1", "mono16"):
        raise ValueError(f"depth image encoding {img.encoding!r}, expected 16UC1 or {depth_codec.ENCODING}")
    if len(img.data) != 2 * img.width * img.height:
        raise ValueError(f"depth image of {len(img.data)} bytes for {img.width}x{img.height}")
    fields: dict[str, Any] = {"source": img.source, "seq": img.seq, "stamp": img.stamp_ns, "width": img.width,
                              "height": img.height, "depth": img.data, "fx": img.fx, "fy": img.fy, "cx": img.cx,
                              "cy": img.cy}
    if img.v:
        fields["v"] = img.v
    if img.T_world_camera:
        fields["T_world_camera"] = img.T_world_camera
    try:
        return msgspec.convert(fields, m.DepthFrame)
    except msgspec.ValidationError as exc:
        raise ValueError(f"recorded depth frame: {exc}") from exc


def depth_header(data: bytes, encoding: str) -> tuple[int, int]:
    """(seq, capture stamp [ns]) of a recorded depth frame without decoding the image."""
    if encoding == "protobuf":
        seq = stamp = 0
        for number, _, value in iter_fields(data):
            if number == 101:
                seq = value
            elif number == 102:
                stamp = value
        return seq, stamp
    d = msgspec.json.decode(data)
    return int(d["seq"]), int(d["stamp"])


def _depth_from_json(d: dict[str, Any]) -> m.DepthFrame:
    """Depth frames of recordings made before the protobuf channel (JSON RawImage, base64 data)."""
    fields = {f: d[f] for f in m.DepthFrame.__struct_fields__ if f in d and f != "depth"}
    return msgspec.convert({**fields, "depth": base64.b64decode(d["data"])}, m.DepthFrame)


# --------------------------------------------------------------------------- table

def _json_hook(obj: Any) -> Any:
    """Numpy values in locally built messages (decoded wire messages hold plain Python values)."""
    if isinstance(obj, np.ndarray):
        return obj.ravel().tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


_JSON = msgspec.json.Encoder(enc_hook=_json_hook)


def _wall(stamp_ns: int, offset_ns: int) -> int:
    return stamp_ns + offset_ns if stamp_ns else 0


def make_spec(stream: str, wall_offset_ns: int = 0, camera_service: str = tp.CAMERA,
              depth_encoding: str = "raw") -> StreamSpec:
    """The recording rule of one stream segment (``state``, ``depth`` ...); ``wall_offset_ns`` turns
    the messages' monotonic publish stamps into the wall-clock MCAP publish time; ``depth_encoding``
    one of :data:`~anycontact.common.recording.DEPTH_ENCODINGS`."""
    check_depth_encoding(depth_encoding)
    msg_type = STREAM_TYPES[stream]
    encoder = depth_codec.RankDeltaEncoder() if msg_type is m.DepthFrame and depth_encoding != "raw" else None
    decoder = m.Decoder(DepthFrameView, m.max_payload_bytes(m.DepthFrame)) if msg_type is m.DepthFrame \
        else m.Decoder(msg_type)
    seq_of, stamp_of = SEQ_AND_STAMP[msg_type]
    unwrap = Unwrap16() if msg_type is m.GroundTruth else None
    frame_id = camera_frame_id(camera_service)

    def decode(payload: bytes) -> msgspec.Struct:
        msg = decoder.decode(payload)
        if msg is None:
            raise ValueError(decoder.last_error)
        return msg

    def to_record(msg: Any) -> tuple[bytes, int | None, int]:
        if unwrap is not None:  # ground truth: the robot's seq when it publishes it (in-process sim),
            # else the emulator's FRI counter; one message per ``every`` periods, so the counter over
            # ``every`` advances by one per message (without it every decimated period counted as lost)
            seq = (msg.seq if msg.seq > 0 else unwrap(msg.fri_seq)) // msg.every
        else:
            seq = seq_of(msg)
        if msg_type is m.DepthFrame:
            parts = depth_to_raw_image_parts(msg, frame_id, wall_offset_ns) if encoder is None else \
                depth_to_rank_delta_parts(msg, frame_id, encoder, wall_offset_ns)
            return parts, seq, _wall(msg.stamp, wall_offset_ns)
        return _JSON.encode(msg), seq, _wall(stamp_of(msg), wall_offset_ns)

    if msg_type is m.DepthFrame:
        return StreamSpec(name=stream, schema_name=RAW_IMAGE_SCHEMA_NAME, schema_data=RAW_IMAGE_DESCRIPTOR,
                          decode=decode, to_record=to_record, schema_encoding="protobuf",
                          message_encoding="protobuf", bulk=True)
    return StreamSpec(name=stream, schema_name=msg_type.__name__, schema_data=schema_json(msg_type), decode=decode,
                      to_record=to_record)


class AnycontactStreams(StreamTable):
    """Lookup by the stream segment of the key; one spec (decoder, unwrapper) per concrete key."""

    def __init__(self, streams: list[str] | None = None, wall_offset_ns: int = 0, depth_encoding: str = "raw") -> None:
        super().__init__({})
        self.allowed = set(STREAM_TYPES) if streams is None else set(streams)
        self.wall_offset_ns = wall_offset_ns
        self.depth_encoding = check_depth_encoding(depth_encoding)
        self._cache: dict[str, StreamSpec | None] = {}

    def lookup(self, key: str) -> StreamSpec | None:
        try:
            return self._cache[key]
        except KeyError:
            pass
        stream = tp.stream_of(key)
        spec = (make_spec(stream, self.wall_offset_ns, tp.service_of(key), self.depth_encoding)
                if stream in STREAM_TYPES and stream in self.allowed else None)
        self._cache[key] = spec
        return spec

    def excluded(self, key: str) -> bool:
        return tp.stream_of(key) in STREAM_TYPES


# --------------------------------------------------------------------------- reading back

_decoders: dict[str, msgspec.json.Decoder] = {}


def decode_record(schema_name: str, data: bytes, encoding: str = "json") -> msgspec.Struct:
    """Rebuild the wire message from a recorded record (exact: same fields, same floats).

    ``encoding`` is the channel's message encoding (:attr:`LoggedMessage.encoding`): depth frames
    are ``protobuf`` since the binary depth channel, ``json`` in older recordings. Raises
    ``KeyError`` for a schema that is not an anycontact message, ``ValueError`` (or msgspec's
    errors) for a malformed record."""
    if schema_name == RAW_IMAGE_SCHEMA_NAME:
        if encoding == "protobuf":
            return depth_from_raw_image(data)
        if encoding == "json":
            return _depth_from_json(msgspec.json.decode(data))
        raise ValueError(f"depth channel with message encoding {encoding!r} (expected protobuf or json)")
    if encoding != "json":
        raise ValueError(f"{schema_name}: message encoding {encoding!r}, expected json")
    dec = _decoders.get(schema_name)
    if dec is None:
        if schema_name not in TYPES_BY_NAME:
            raise KeyError(f"unknown schema {schema_name!r} (not a anycontact.common.messages type)")
        dec = _decoders[schema_name] = msgspec.json.Decoder(TYPES_BY_NAME[schema_name])
    return dec.decode(data)
