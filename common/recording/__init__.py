"""The recording format: which stream is which message (:mod:`.streams`), MCAP writing and reading
(:mod:`.mcap_log`), JSON schemas (:mod:`.jsonschema`), sequence-gap accounting (:mod:`.gaps`) and
the derived 3D scene channel (:mod:`.derived`)."""

#: how a recording may hold the depth pixels: ``raw`` = ``16UC1`` (Foxglove shows it), ``rank-delta8``
#: = :mod:`.depth_codec` (lossless, 25 % smaller and cheaper to compress; Foxglove names the
#: encoding as one it cannot show). Here, not in :mod:`.streams`: the recorder checks it before it
#: loads the encoders.
DEPTH_ENCODINGS = ("raw", "rank-delta8")


def check_depth_encoding(depth_encoding: str) -> str:
    """``depth_encoding`` if it is one of :data:`DEPTH_ENCODINGS`, else ValueError."""
    if depth_encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth_encoding must be one of {list(DEPTH_ENCODINGS)}, got {depth_encoding!r}")
    return depth_encoding
