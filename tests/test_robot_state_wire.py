"""The robot's compiled state writer against msgspec's encoding of the message Struct.

What must hold: for any measurement the HAL can produce, the payload is byte for byte
``messages.encode(robot_state_message(...))`` with the epoch and the two stamps set, ``mirror``
gets the same q_cmd, and what the writer cannot encode (an integer beyond int64, arrays that are
not views of the measurement's buffer) comes back as None for the Struct path, never as other bytes."""

from __future__ import annotations

import numpy as np
import pytest

from anycontact.common import messages as m
from anycontact.hal.interface import FriQuality, FriState, Measurement, RobotControl
from anycontact.services.robot.messages import robot_state_message
from anycontact.services.robot.state_wire import StateWriter


def _random_measurement(rng: np.random.Generator) -> Measurement:
    meas = Measurement()
    meas.floats[:] = rng.normal(0.0, 3.0, meas.floats.size) * 10.0 ** rng.integers(-8, 8, meas.floats.size)
    meas.send_seq = int(rng.integers(0, 65536))
    meas.timestamp = float(rng.uniform(0, 1e5))
    meas.desired_msr_sample_time = float(rng.choice([0.0, 0.001, 0.005]))
    meas.state = FriState(int(rng.choice([s.value for s in FriState])))
    meas.quality = FriQuality(int(rng.choice([q.value for q in FriQuality])))
    meas.control = RobotControl(int(rng.choice([c.value for c in RobotControl])))
    meas.power = int(rng.integers(0, 128))
    meas.error = int(rng.integers(-2**31, 2**31))
    meas.warning = int(rng.integers(-300, 300))
    s = meas.stats
    s.answer_rate, s.latency, s.jitter, s.miss_rate = (float(x) for x in rng.uniform(0, 1, 4))
    s.miss_counter = int(rng.integers(0, 2**40))
    return meas


def _reference(meas: Measurement, robot: str, seq: int, epoch: int, stamps: tuple[int, int], qd: np.ndarray,
               cutoff: float, period: float, commanding: bool, strategy: int) -> tuple[bytes, np.ndarray]:
    mirror = np.zeros(7)
    st = robot_state_message(meas, robot, seq, qd, cutoff, period, commanding, strategy, mirror)
    st.epoch = epoch
    st.stamps.meas_recv, st.stamps.state_pub = stamps
    return m.encode(st), mirror


@pytest.mark.parametrize("robot", ["lwr", "x" * 31, "robot-with-a-name-of-forty-two-characters!", "é" * 20])
def test_the_payload_is_msgspecs_bytes_for_random_measurements(robot: str) -> None:
    rng = np.random.default_rng(len(robot))
    writer = StateWriter(robot, 7)
    for k in range(300):
        meas = _random_measurement(rng)
        if k % 7 == 0:
            meas.msr_jnt_pos[int(rng.integers(0, 7))] = float(rng.choice([np.nan, np.inf, -np.inf, -0.0]))
        qd = rng.normal(0, 1, 7)
        args = (int(rng.integers(0, 2**62)), int(rng.integers(0, 2**62)),
                (int(rng.integers(0, 2**62)), int(rng.integers(0, 2**62))), qd, float(rng.uniform(0, 100)),
                0.005, bool(rng.integers(0, 2)), int(rng.integers(-5, 40)))
        want, want_mirror = _reference(meas, robot, *args)
        mirror = np.full(7, 9.0)
        seq, epoch, (t_meas, t_pub), qd, cutoff, period, commanding, strategy = args
        got = writer.encode(meas, seq, epoch, t_meas, t_pub, qd, cutoff, period, commanding, strategy, mirror)
        assert got == want, f"case {k}"
        np.testing.assert_array_equal(mirror, want_mirror)
        back = m.Decoder(m.RobotState).decode(got) if np.isfinite(meas.floats).all() else None
        assert back is None or (back.robot == robot and back.seq == seq and back.stamps.state_pub == t_pub)


def test_what_it_cannot_write_goes_back_to_the_struct_path() -> None:
    writer = StateWriter("lwr", 7)
    meas = _random_measurement(np.random.default_rng(1))
    qd = np.zeros(7)
    assert writer.encode(meas, 2**63, 1, 2, 3, qd, 40.0, 0.005, True, 30, np.zeros(7)) is None  # seq beyond int64
    assert writer.encode(meas, 1, 1, 2, 3, qd, 40.0, 0.005, True, 30, np.zeros(7)) is not None
    rebound = _random_measurement(np.random.default_rng(3))
    rebound.mass_matrix = np.zeros((7, 7))  # not a view of its buffer (Measurement says: never rebind)
    assert writer.encode(rebound, 1, 1, 2, 3, qd, 40.0, 0.005, True, 30, np.zeros(7)) is None
    other = _random_measurement(np.random.default_rng(2))  # another measurement object: its own offsets
    want, _ = _reference(other, "lwr", 5, 6, (7, 8), qd, 40.0, 0.005, False, 0)
    assert writer.encode(other, 5, 6, 7, 8, qd, 40.0, 0.005, False, 0, np.zeros(7)) == want
