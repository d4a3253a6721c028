"""Messages round trip exactly; every bad payload is counted and dropped, never raised."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from anycontact.common import messages as m
from anycontact.common import topics as tp


def _full_examples() -> list[msgspec.Struct]:
    rng = np.random.default_rng(1)
    st = m.RobotState(
        robot="r1", seq=12, fri_seq=65535, krc_time=1.25, period=0.005,
        q=rng.normal(size=7), qd=rng.normal(size=7), tau_J=rng.normal(size=7),
        mass_matrix=np.eye(7), cart_pos=rng.normal(size=12), fri_state=2, fri_quality=3,
        fri_stats=m.FriStats(answer_rate=1.0, latency=1e-4, miss_counter=3), strategy=30, power=127,
        stamps=m.Stamps(meas_recv=10, state_pub=20), in_torque_mode=True,
    )
    cp = m.ContactPoint(link=5, point_link=[0.0, 0.05, 0.1], point_world=[0.3, 0.1, 0.9], distance=0.01,
                        confidence=0.8, n_points=40)
    img = np.arange(12, dtype="<u2").reshape(3, 4)
    return [
        st,
        m.ContactLocation(robot="r1", frame_seq=3, frame_stamp=5, contacts=[cp]),
        m.ContactLocation(robot="r1", frame_seq=4, contacts=[]),
        m.ContactEstimate(seq=12, state=m.StateEcho(seq=12, krc_time=1.5, q=rng.normal(size=7).tolist(),
                                                     in_torque_mode=True), r=rng.normal(size=7), detected=True, link=5,
                          observable=np.eye(3), rank=3, F_hat=[1.0, 2.0, 3.0]),
        m.TorqueCommand(seq=12, tau=rng.normal(size=7), producer="controller", law="damping"),
        m.CycleTiming(robot="r1", seq=12, latency=400_000, deadline=4_000_000, fallback=True,
                      fallback_reason="late", fallback_level=1, misses=1),
        m.DepthFrame(source="kinect", seq=1, width=4, height=3, depth=img.tobytes(), fx=500.0, fy=500.0,
                     cx=2.0, cy=1.5),
        m.GroundTruth(robot="r1", time=1.0, contacts=[m.GroundTruthContact(
            link=4, point_link=[0.0, 0.0, 0.1], point_world=[0.0, 0.1, 0.8], force_world=[0.0, -10.0, 0.0])]),
        m.ServiceStatus(robot="r1", name="robot", pid=42, state="running", counters={"decode_errors": 0}),
    ]


@pytest.mark.parametrize("msg", _full_examples(), ids=lambda x: type(x).__name__)
def test_round_trip_is_exact(msg: msgspec.Struct) -> None:
    dec = m.Decoder(type(msg))
    out = dec.decode(m.encode(msg))
    assert out is not None, dec.last_error
    # numpy inputs become lists of the same float64 values
    assert msgspec.to_builtins(out) == msgspec.to_builtins(msg, enc_hook=m._enc_hook)
    assert dec.errors == 0 and dec.ok == 1


def test_depth_image_view() -> None:
    frame = next(x for x in _full_examples() if isinstance(x, m.DepthFrame))
    back = m.Decoder(m.DepthFrame).decode(m.encode(frame))
    assert back is not None
    np.testing.assert_array_equal(back.image(), np.arange(12).reshape(3, 4))


@pytest.mark.parametrize(
    "payload",
    [
        b"",
        b"\xc1",  # msgpack 'never used' byte
        b"not msgpack at all",
        msgspec.msgpack.encode([1, 2, 3]),
        msgspec.msgpack.encode({"v": 1, "seq": -1}),
        msgspec.msgpack.encode({"v": 1, "seq": 1, "tau": [0.0] * 6}),  # wrong length
        msgspec.msgpack.encode({"v": 1, "seq": 1, "tau": [0.0] * 6 + [math.nan]}),  # NaN
        msgspec.msgpack.encode({"v": 1, "seq": 1, "tau": [0.0] * 6 + [math.inf]}),  # inf
        msgspec.msgpack.encode({"v": 1, "seq": 1, "tau": ["a"] * 7}),
        msgspec.msgpack.encode({"v": 99, "seq": 1}),  # other schema version
        msgspec.msgpack.encode({"v": 1, "seq": 1, "stamps": {"meas_recv": "x"}}),
    ],
)
def test_bad_payload_is_counted_and_dropped(payload: bytes) -> None:
    dec = m.Decoder(m.TorqueCommand)
    assert dec.decode(payload) is None
    assert dec.errors == 1 and dec.ok == 0 and dec.last_error


def test_decoder_survives_random_bytes() -> None:
    rng = np.random.default_rng(7)
    decs = [m.Decoder(t) for t in m.ALL_TYPES]
    n = 300
    for _ in range(n):
        blob = rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8).tobytes()
        for d in decs:
            d.decode(blob)  # must not raise
    for d in decs:
        assert d.errors + d.ok == n
        assert d.errors >= n - 5  # random bytes are (almost) never a valid message


def test_every_type_has_schema_version() -> None:
    for t in m.ALL_TYPES:
        assert t().v == m.SCHEMA_VERSION
        assert m.SCHEMA_VERSION in m.READABLE_VERSIONS and 99 not in m.READABLE_VERSIONS
        wrong = m.encode(t()).replace(b"\xa1v" + bytes([m.SCHEMA_VERSION]), b"\xa1v\x63", 1)  # v = 99
        dec = m.Decoder(t)
        assert dec.decode(wrong) is None and "schema version" in dec.last_error


def test_topics_layout() -> None:
    t = tp.Topics("lwr-test_1")
    assert t.state == "anycontact/lwr-test_1/robot/state"
    assert t.command() == "anycontact/lwr-test_1/controller/command"
    assert t.alive("estimator") == "anycontact/lwr-test_1/estimator/alive"
    assert tp.service_of(t.timing) == "robot" and tp.stream_of(t.timing) == "timing"
    assert t.config() == "anycontact/lwr-test_1/controller/config" == t.key("controller", "config")
    for bad in ("a/b", "*", "", "x y", "a$"):
        with pytest.raises(ValueError):
            tp.Topics(bad)


@pytest.mark.parametrize(("view", "full"),
                         [(m.RobotStateView, m.RobotState), (m.RobotStateClock, m.RobotState),
                          (m.ContactEstimateView, m.ContactEstimate)])
def test_a_view_decodes_the_same_fields_as_its_full_type(view, full) -> None:
    """A view (a consumer's subset of a stream's fields, same wire format) reads every field it has
    exactly as the full type does, and rejects what the full type rejects in those fields."""
    rng = np.random.default_rng(3)

    def vec(n: int) -> list[float]:
        return rng.normal(size=n).tolist()

    st = m.StateEcho(seq=7, fri_seq=9, epoch=11, krc_time=1.25, period=0.005, q=vec(7), qd=vec(7),
                     in_torque_mode=True)
    msg = (m.RobotState(seq=7, epoch=11, krc_time=1.25, q=vec(7), qd=vec(7), tau_J=vec(7), gravity=vec(7),
                        mass_matrix=vec(49), in_torque_mode=True, stamps=m.Stamps(meas_recv=5, state_pub=6))
           if full is m.RobotState else
           m.ContactEstimate(seq=7, state=st, r=vec(7), detected=True, link=5, point_link=vec(3), F_hat=vec(3),
                             observable=vec(9), rank=2, force_valid=True, threshold=vec(7), sigma=vec(3),
                             stamps=m.Stamps(meas_recv=5, est_pub=8)))
    raw = m.encode(msg)
    got, want = m.Decoder(view).decode(raw), m.Decoder(full).decode(raw)
    assert got is not None and want is not None
    for name in view.__struct_fields__:
        assert msgspec.to_builtins(getattr(got, name)) == msgspec.to_builtins(getattr(want, name)), name
    bad = msgspec.structs.replace(msg, seq=-1)
    assert m.Decoder(view).decode(m.encode(bad)) is None
    assert m.max_payload_bytes(view) == m.max_payload_bytes(full)  # sized by the stream's own type
