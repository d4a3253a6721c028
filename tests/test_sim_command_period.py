"""The compiled command period (hal/sim/command_period.py) against the emulator's step-by-step path.

In command mode with a joint strategy the emulator runs the period's FRI statistics, command copy,
check, targets, hand placement, physics and measurement in one compiled call and falls back to its
Python path for whatever needs a decision (a missed answer, quality unacceptable, a refused command, a
new KRL request, a limit violation, a noise-bank refill). Both paths must give the same run bit for
bit: every measurement (floats, KRL ints, interface fields), the true state and the counters, over
pushes, a refused command, strategy switches through the KRL program, a repeated request, missed,
late and jittery answers (a quality fall back) and a brake stop.
"""

from __future__ import annotations

import numpy as np
import pytest

from anycontact.hal.interface import TORQUE_MODE_FLAGS, Command, FriState, Strategy
from anycontact.hal.krl_channel import MODE_COMMAND, KrlRequester
from anycontact.hal.sim import command_period as cp
from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
from anycontact.hal.sim.lockstep import stamped


def _run(compiled: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[list, dict, list[int]]:
    """A 10 s scenario (pushes from 2 s); the measurements, counters and the compiled call's return codes."""
    codes: list[int] = []
    if compiled:
        real = cp.command_period_at

        def counted(*args):
            out = real(*args)
            codes.append(out[0])  # (return code, what the hand's placement returned)
            return out

        monkeypatch.setattr(cp, "command_period_at", counted)
    emu = LwrEmulator(EmulatorConfig(scenario="paper_impedance_pushes", seed=7, encoder_noise_std=1e-5))
    emu._compiled_period = compiled
    if compiled:
        emu.double_buffer_measurements()  # the measurement written alternates between two objects
    req = KrlRequester()
    req.request(MODE_COMMAND, int(Strategy.JOINT_IMPEDANCE))
    cmd = Command()
    cmd.flags = TORQUE_MODE_FLAGS
    cmd.jnt_stiffness[:] = 200.0
    cmd.jnt_damping[:] = 0.7
    m = emu.measurement
    out = []
    for k in range(2000):
        m.mirrored_jnt_pos(cmd.jnt_pos)
        if k == 300:
            cmd.jnt_pos[3] += 0.5  # a step beyond the velocity limit: refused, controlled stop
        if k == 320:
            req.request(MODE_COMMAND, int(Strategy.JOINT_POSITION))
            cmd.flags = 0x0001
        if k == 900:  # back to 30; the new flags reach the KRC first: refused (flags changed in command mode)
            req.request(MODE_COMMAND, int(Strategy.JOINT_IMPEDANCE))
            cmd.flags = TORQUE_MODE_FLAGS
        if k == 1100:  # the same strategy requested again in command mode: the program acts, nothing switches
            req.request(MODE_COMMAND, int(Strategy.JOINT_IMPEDANCE))
        if k == 1300:  # after the jittery answers below: command mode again
            req.request(MODE_COMMAND, int(Strategy.JOINT_IMPEDANCE))
        if k >= 1700:  # torque mode, and a torque that drives A1 into its velocity limit: brake stop
            cmd.jnt_stiffness[:] = 0.0
            cmd.add_jnt_trq[0] = 60.0
        latency = None if k in (150, 151) else 6e-3 if k == 200 else 2e-4  # two misses, one late answer
        if 1150 <= k < 1250 and k % 2:  # answers in time but jittery: quality unacceptable, fall back
            latency = 4.8e-3
        m = emu.step(stamped(cmd, req), latency)
        gt = emu.ground_truth()
        out.append((m.floats.copy(), m.krl.int.copy(), int(m.state), int(m.quality), m.error, m.power, int(m.control),
                    m.timestamp, m.send_seq, m.refl_seq, m.stats.latency, m.stats.jitter, m.stats.miss_counter,
                    gt.q.copy(), gt.tau_J.copy(), gt.tau_ext.copy(), gt.hand_pos.copy()))  # fmt: skip
    return out, dict(emu.counters), codes


def test_compiled_command_period_equals_the_step_by_step_path(monkeypatch):
    fast, fast_counters, codes = _run(True, monkeypatch)
    slow, slow_counters, _ = _run(False, monkeypatch)
    # every early stop of the compiled call happened, and most periods ran it whole
    assert {cp.MISSED, cp.FALLBACK, cp.REFUSED, cp.NEW_REQUEST, cp.LIMIT, cp.NEED_NOISE} <= set(codes)
    assert codes.count(cp.DONE) > 900
    assert fast_counters == slow_counters
    assert slow_counters["bad_commands"] == 2 and slow_counters["limit_stops"] == 1 and slow_counters["misses"] == 3
    assert slow_counters["quality_fallbacks"] == 1
    assert sum(s[2] == int(FriState.CMD) for s in slow) > 900
    assert max(np.abs(s[13] - slow[0][13]).max() for s in slow[:1300]) > 5e-4  # the pushes moved the arm
    for k, (a, b) in enumerate(zip(fast, slow, strict=True)):
        for x, y in zip(a, b, strict=True):
            assert np.array_equal(x, y), f"period {k} differs"
