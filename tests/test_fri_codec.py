"""FRI 1.x codec: byte offsets from the reference table, round trips, rejection of bad datagrams.

The offsets below are typed in from KUKA's friComm.h rev. 1.17 (README, "FRI 1.x facts the code relies on"), NOT derived
from the codec's own tables, so a layout error in the codec cannot hide behind itself.
"""

from __future__ import annotations

import itertools
import random
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from anycontact.hal.fri.codec import (
    CMD_DATAGRAM_ID,
    CMD_SIZE,
    MSR_DATAGRAM_ID,
    MSR_SIZE,
    CmdCodec,
    MsrCodec,
    next_seq,
    seq_diff,
)
from anycontact.hal.interface import CmdFlags, Command, FriQuality, FriState, Measurement, RobotControl

# (offset, struct code, count, attribute path) -- from the reference table, by hand
# both datagrams open with the same head counters and KRL block (tFriHeader, tFriKrlData)
HEAD_AND_KRL = [
    (0, "H", 1, "send_seq"),
    (2, "H", 1, "refl_seq"),
    (8, "f", 16, "krl.real"),
    (72, "i", 16, "krl.int"),
    (136, "H", 1, "krl.bool_bits"),
]
MSR_TABLE = [
    *HEAD_AND_KRL,
    (140, "f", 1, "timestamp"),
    (144, "H", 1, "state"),
    (146, "H", 1, "quality"),
    (148, "f", 1, "desired_msr_sample_time"),
    (152, "f", 1, "desired_cmd_sample_time"),
    (156, "f", 1, "safety_limits"),
    (160, "f", 1, "stats.answer_rate"),
    (164, "f", 1, "stats.latency"),
    (168, "f", 1, "stats.jitter"),
    (172, "f", 1, "stats.miss_rate"),
    (176, "I", 1, "stats.miss_counter"),
    (180, "H", 1, "power"),
    (182, "H", 1, "control"),
    (184, "H", 1, "error"),
    (186, "H", 1, "warning"),
    (188, "f", 7, "temperature"),
    (216, "f", 7, "msr_jnt_pos"),
    (244, "f", 12, "msr_cart_pos"),
    (292, "f", 7, "cmd_jnt_pos"),
    (320, "f", 7, "cmd_jnt_pos_fri_offset"),
    (348, "f", 12, "cmd_cart_pos"),
    (396, "f", 12, "cmd_cart_pos_fri_offset"),
    (444, "f", 7, "msr_jnt_trq"),
    (472, "f", 7, "est_ext_jnt_trq"),
    (500, "f", 6, "est_ext_tcp_ft"),
    (524, "f", 42, "jacobian"),
    (692, "f", 49, "mass_matrix"),
    (888, "f", 7, "gravity"),
]
MSR_HEAD = ((4, 916), (6, 0x2006))  # packetSize, datagramId

CMD_TABLE = [
    *HEAD_AND_KRL,
    (140, "I", 1, "flags"),
    (144, "f", 7, "jnt_pos"),
    (172, "f", 12, "cart_pos"),
    (220, "f", 7, "add_jnt_trq"),
    (248, "f", 6, "add_tcp_ft"),
    (272, "f", 7, "jnt_stiffness"),
    (300, "f", 7, "jnt_damping"),
    (328, "f", 6, "cart_stiffness"),
    (352, "f", 6, "cart_damping"),
]
CMD_HEAD = ((4, 376), (6, 0x1005))


def _get(obj, path):
    for part in path.split("."):
        obj = getattr(obj, part)
    return obj


def _set(obj, path, value):
    *parents, last = path.split(".")
    for part in parents:
        obj = getattr(obj, part)
    cur = getattr(obj, last)
    if isinstance(cur, np.ndarray):
        cur.reshape(-1)[:] = value
    elif isinstance(cur, (FriState, FriQuality, RobotControl)):
        setattr(obj, last, type(cur)(int(value[0])))
    elif isinstance(cur, CmdFlags):
        setattr(obj, last, CmdFlags(int(value[0])))
    else:
        setattr(obj, last, type(cur)(value[0]))


def _distinct_values(code: str, count: int, base: int) -> list:
    """Values unique per field and exactly representable in the wire type."""
    if code == "f":
        return [float(np.float32(base + 0.25 * i + 0.125)) for i in range(count)]
    if code == "i":
        return [-(base * 100 + i) for i in range(count)]
    if code == "H":
        return [(base * 7 + 1) & 0xFFFF]
    return [base * 1000 + 3]


def _enum_safe(path: str, values: list) -> list:
    # enums must carry a valid member to survive the round trip through the dataclass
    return {"state": [2], "quality": [3], "control": [3]}.get(path, values)


@pytest.mark.parametrize(
    ("table", "head", "size", "make", "codec_cls"),
    [(MSR_TABLE, MSR_HEAD, 916, Measurement, MsrCodec), (CMD_TABLE, CMD_HEAD, 376, Command, CmdCodec)],
    ids=["msr", "cmd"],
)
def test_every_field_at_its_documented_offset(table, head, size, make, codec_cls):
    # the table covers the datagram without overlap (fill at 138 is the only gap in the MSR/CMD krl block)
    covered = sorted((off, off + struct.calcsize("<" + code) * n) for off, code, n, _ in table)
    assert covered[-1][1] == size
    for (_, end), (nxt, _) in itertools.pairwise(covered):
        assert end <= nxt

    src = make()
    expected = {}
    for k, (off, code, n, path) in enumerate(table):
        values = _enum_safe(path, _distinct_values(code, n, k + 1))
        _set(src, path, values)
        expected[path] = (off, code, n, values)

    wire = bytes(codec_cls().encode(src))
    assert len(wire) == size
    for path, (off, code, n, values) in expected.items():
        got = list(struct.unpack_from(f"<{n}{code}", wire, off))
        assert got == pytest.approx(values), path
    for off, value in head:
        assert struct.unpack_from("<H", wire, off)[0] == value

    # decode: build the datagram by hand at the documented offsets, read every field back
    raw = bytearray(size)
    for off, value in head:
        struct.pack_into("<H", raw, off, value)
    for off, code, n, values in expected.values():
        struct.pack_into(f"<{n}{code}", raw, off, *values)
    dst = make()
    assert codec_cls().decode(bytes(raw), dst)
    for path, (_, _, _, values) in expected.items():
        got = _get(dst, path)
        got = list(got.reshape(-1)) if isinstance(got, np.ndarray) else [got if isinstance(got, float) else int(got)]
        assert got == pytest.approx(values), path


def test_matrices_are_row_major():
    m = Measurement()
    m.jacobian[:] = np.arange(42.0).reshape(6, 7)
    m.mass_matrix[:] = np.arange(49.0).reshape(7, 7)
    m.msr_cart_pos[:] = np.arange(12.0)
    wire = bytes(MsrCodec().encode(m))
    # row 1 (Y), column 0 of the jacobian is the 8th float at 524
    assert struct.unpack_from("<f", wire, 524 + 4 * 7)[0] == 7.0
    assert struct.unpack_from("<f", wire, 692 + 4 * (7 * 2 + 3))[0] == 17.0  # M[2, 3]
    assert struct.unpack_from("<f", wire, 244 + 4 * 3)[0] == 3.0  # translation x of the frame
    out = Measurement()
    MsrCodec().decode(wire, out)
    assert out.jacobian[1, 0] == 7.0 and out.mass_matrix[2, 3] == 17.0


def test_bool_bits_map_to_krl_indices():
    m = Measurement()
    m.krl.bool_bits = 0b1000_0000_0000_0101  # KRL $FRI_TO_BOOL[1], [3], [16]
    wire = bytes(MsrCodec().encode(m))
    assert struct.unpack_from("<H", wire, 136)[0] == 0x8005
    assert struct.unpack_from("<H", wire, 138)[0] == 0  # fill


def test_sequence_counters_wrap_at_65535():
    assert next_seq(65535) == 0
    assert next_seq(65534) == 65535
    assert seq_diff(0, 65535) == 1
    assert seq_diff(3, 65533) == 6
    assert seq_diff(65535, 0) == -1
    c = Command(send_seq=65536 + 5, refl_seq=65535)
    wire = bytes(CmdCodec().encode(c))
    assert struct.unpack_from("<2H", wire, 0) == (5, 65535)
    m = Measurement()
    codec = MsrCodec()
    seq = 65534
    for expected in (65534, 65535, 0, 1):
        wire = bytes(codec.encode(m, send_seq=seq, refl_seq=seq))
        out = Measurement()
        assert MsrCodec().decode(wire, out)
        assert out.send_seq == expected
        seq = next_seq(seq)


f32 = st.floats(width=32, allow_nan=False, allow_infinity=True)


def _arr(n):
    return hnp.arrays(np.float32, n, elements=f32).map(lambda a: [float(x) for x in a])


@settings(max_examples=150, deadline=None)
@given(
    seq=st.integers(0, 65535),
    refl=st.integers(0, 65535),
    reals=_arr(16),
    ints=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=16, max_size=16),
    bools=st.integers(0, 0xFFFF),
    state=st.sampled_from(list(FriState)),
    quality=st.sampled_from(list(FriQuality)),
    control=st.sampled_from(list(RobotControl)),
    scalars=_arr(9),
    counters=st.tuples(st.integers(0, 2**32 - 1), *[st.integers(0, 0xFFFF)] * 3),
    floats=_arr(182),
)
def test_msr_round_trip(seq, refl, reals, ints, bools, state, quality, control, scalars, counters, floats):
    m = Measurement(send_seq=seq, refl_seq=refl, state=state, quality=quality, control=control)
    m.krl.real[:], m.krl.int[:], m.krl.bool_bits = reals, ints, bools
    (m.timestamp, m.desired_msr_sample_time, m.desired_cmd_sample_time, m.safety_limits, m.stats.answer_rate,
     m.stats.latency, m.stats.jitter, m.stats.miss_rate, _) = scalars  # fmt: skip
    m.stats.miss_counter, m.power, m.error, m.warning = counters
    it = iter(floats)
    arrays = [m.temperature, m.msr_jnt_pos, m.msr_cart_pos, m.cmd_jnt_pos, m.cmd_jnt_pos_fri_offset, m.cmd_cart_pos,
              m.cmd_cart_pos_fri_offset, m.msr_jnt_trq, m.est_ext_jnt_trq, m.est_ext_tcp_ft, m.jacobian,
              m.mass_matrix, m.gravity]  # fmt: skip
    assert sum(a.size for a in arrays) == 182
    for a in arrays:
        a.reshape(-1)[:] = [next(it) for _ in range(a.size)]
    wire = bytes(MsrCodec().encode(m))
    out = Measurement()
    codec = MsrCodec()
    assert codec.decode(wire, out)
    assert codec.unknown_enum == 0
    for name, value in vars(m).items():
        if name == "recv_ns":
            continue
        got = getattr(out, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(got, value, err_msg=name)
        elif name in ("krl", "stats"):
            for k, v in vars(value).items():
                np.testing.assert_array_equal(getattr(got, k), v, err_msg=f"{name}.{k}")
        else:
            assert got == value, name
    # encoding the decoded measurement gives the same bytes
    assert bytes(MsrCodec().encode(out)) == wire


@settings(max_examples=150, deadline=None)
@given(
    seq=st.integers(0, 65535),
    refl=st.integers(0, 65535),
    ints=st.lists(st.integers(-(2**31), 2**31 - 1), min_size=16, max_size=16),
    flags=st.integers(0, 2**32 - 1),
    floats=_arr(16 + 58),
)
def test_cmd_round_trip(seq, refl, ints, flags, floats):
    c = Command(send_seq=seq, refl_seq=refl, flags=CmdFlags(flags))
    c.krl.int[:] = ints
    c.krl.real[:] = floats[:16]
    it = iter(floats[16:])
    arrays = [c.jnt_pos, c.cart_pos, c.add_jnt_trq, c.add_tcp_ft, c.jnt_stiffness, c.jnt_damping, c.cart_stiffness,
              c.cart_damping]  # fmt: skip
    assert sum(a.size for a in arrays) == 58
    for a in arrays:
        a[:] = [next(it) for _ in range(a.size)]
    wire = bytes(CmdCodec().encode(c))
    out = Command()
    assert CmdCodec().decode(wire, out)
    assert (out.send_seq, out.refl_seq, int(out.flags)) == (seq, refl, flags)
    np.testing.assert_array_equal(out.krl.int, c.krl.int)
    np.testing.assert_array_equal(out.krl.real, c.krl.real)
    for a, b in zip(arrays, [out.jnt_pos, out.cart_pos, out.add_jnt_trq, out.add_tcp_ft, out.jnt_stiffness,
                             out.jnt_damping, out.cart_stiffness, out.cart_damping], strict=True):  # fmt: skip
        np.testing.assert_array_equal(b, a)


def test_float64_values_are_rounded_to_float32_on_the_wire():
    c = Command()
    c.add_jnt_trq[:] = 0.1
    out = Command()
    CmdCodec().decode(bytes(CmdCodec().encode(c)), out)
    assert out.add_jnt_trq[0] == float(np.float32(0.1)) != 0.1


def test_unknown_enum_values_map_to_safe_members_and_are_counted():
    raw = bytearray(MsrCodec().encode(Measurement(state=FriState.CMD, quality=FriQuality.PERFECT)))
    struct.pack_into("<HH", raw, 144, 0xFFFF, 0xFFFF)  # INVALID = -1 as some KRC versions send it
    codec, out = MsrCodec(), Measurement()
    assert codec.decode(bytes(raw), out)
    assert out.state == FriState.OFF and out.quality == FriQuality.UNACCEPTABLE
    assert codec.unknown_enum == 1


def _expected_reason(data: bytes, size: int, datagram_id: int) -> str | None:
    """Independent classification of a datagram, in the documented order of checks."""
    if len(data) != size:
        return "wrong_size"
    if struct.unpack_from("<H", data, 6)[0] != datagram_id:
        return "wrong_datagram_id"
    if struct.unpack_from("<H", data, 4)[0] != size:
        return "wrong_packet_size"
    return None


@pytest.mark.parametrize(
    ("codec_cls", "make", "size", "datagram_id", "other_id"),
    [
        (MsrCodec, Measurement, MSR_SIZE, MSR_DATAGRAM_ID, CMD_DATAGRAM_ID),
        (CmdCodec, Command, CMD_SIZE, CMD_DATAGRAM_ID, MSR_DATAGRAM_ID),
    ],
    ids=["msr", "cmd"],
)
def test_random_and_mutated_datagrams_never_raise_and_are_counted(codec_cls, make, size, datagram_id, other_id):
    rng = random.Random(1234)
    valid = bytes(codec_cls().encode(make(send_seq=7)))
    other_size = MSR_SIZE + CMD_SIZE - size
    codec, out = codec_cls(), make()
    expected = {"wrong_size": 0, "wrong_datagram_id": 0, "wrong_packet_size": 0}
    accepted = 0
    for _ in range(100_000):
        kind = rng.randrange(8)
        if kind == 0:  # random bytes of random length (including 0 and the right size)
            data = rng.randbytes(rng.choice((0, 1, 7, 8, size - 1, size, size + 1, other_size, 1500)))
        elif kind == 1:  # truncated / extended valid datagram
            cut = rng.randrange(0, size + 40)
            data = valid[:cut] + rng.randbytes(max(0, cut - size))
        elif kind == 2:  # right size, random packetSize
            d = bytearray(valid)
            struct.pack_into("<H", d, 4, rng.randrange(65536))
            data = bytes(d)
        elif kind == 3:  # right size, random or swapped datagram id
            d = bytearray(valid)
            struct.pack_into("<H", d, 6, rng.choice((other_id, rng.randrange(65536))))
            data = bytes(d)
        elif kind == 4:  # random bit flips anywhere
            d = bytearray(valid)
            for _ in range(rng.randrange(1, 6)):
                d[rng.randrange(size)] ^= 1 << rng.randrange(8)
            data = bytes(d)
        elif kind == 5:  # the other datagram type
            data = bytes(CmdCodec().encode(Command())) if size == MSR_SIZE else bytes(MsrCodec().encode(Measurement()))
        else:  # valid head, random body (NaN, inf, bad enums...)
            data = valid[:8] + rng.randbytes(size - 8)
        reason = _expected_reason(data, size, datagram_id)
        ok = codec.decode(data, out)  # must not raise
        assert ok == (reason is None)
        if reason is None:
            accepted += 1
        else:
            expected[reason] += 1
    assert codec.rejected.as_dict() == expected
    assert codec.rejected.total + accepted == 100_000
    assert min(expected.values()) > 1000 and accepted > 1000
