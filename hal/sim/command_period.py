"""The emulated KRC's usual command-mode period in one compiled call.

Why: in real-time pacing every Python-level call of a period costs several times its warm cost
(cold caches after the sleep, :mod:`anycontact.bench.emulator`), and a period of a remote that
answers in time, in a joint strategy, with nothing to switch, made five of them one after the other
(the command copy, its check, the period targets, the physics, the measurement). Here they are one:
:func:`command_period_at` runs, in the order of :meth:`anycontact.hal.sim.emulator.LwrEmulator.step`,

0. the answer's latency into the FRI statistics and quality (:func:`~anycontact.hal.sim.fri_timing.record_packet`);
1. the answer into the emulator's own command (float block, KRL ints and reals; the scalar
   fields stay Python's);
2. quality unacceptable? and the KRC's check of the command
   (:func:`~anycontact.hal.sim.command_check.joint_command_in_range_at`);
3. the KRL program's only per-period question: is the request counter new;
4. the period targets (:func:`~anycontact.hal.sim.setpoints.joint_command_targets_at`);
5. the virtual hand placed on the contact it stays on (:func:`~anycontact.hal.sim.human.place_touching_at`,
   deferred by :meth:`~anycontact.hal.sim.human.VirtualHuman.update`), then the physics, torque loop and
   human forces (:func:`~anycontact.hal.sim.period_kernel.run_period_at`);
6. the limit check and the measurement MSR_k+1 (:func:`~anycontact.hal.sim.krc_measurement.period_end_at`)
   with the KRL program's outputs (:meth:`~anycontact.hal.sim.krl_program.KrlProgram.write_outputs`' four ints),

with the same kernels, the same arrays and the same arithmetic as the step-by-step path, so the
results are bit-identical. It stops early, returning where, whenever the emulator's Python has to
decide something: a missed answer, quality unacceptable (the fall back), a refused command (the
controlled stop), a new KRL request (the program), a limit violation (the brake stop), or the noise
bank used up (a refill from the generator, before anything is done). The
stages before the stop have been done (a refused command has been copied, the checks change
nothing), so the emulator continues its step-by-step path from there.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.common.array_table import AddressTable
from anycontact.hal.interface import Command, Measurement
from anycontact.hal.krl_channel import (
    ACT_COUNTER,
    ACT_ERROR,
    ACT_PHASE,
    ACT_STRATEGY,
    REQ_COUNTER,
    REQ_MODE,
    REQ_STRATEGY,
)
from anycontact.hal.sim.command_check import joint_command_in_range_at
from anycontact.hal.sim.fri_timing import I_QUALITY, record_packet, statistics_view
from anycontact.hal.sim.human import PLACED_NOTHING, place_touching_at
from anycontact.hal.sim.krc_measurement import NOISE_BANK_PERIODS, period_end_at
from anycontact.hal.sim.period_kernel import LAW_JOINT, run_period_at
from anycontact.hal.sim.setpoints import joint_command_targets_at

#: what :func:`command_period_at` returns: the whole period done, or the stage it stopped before
DONE, REFUSED, NEW_REQUEST, LIMIT, NEED_NOISE, MISSED, FALLBACK = 0, 1, 2, 3, 4, 5, 6
#: the emulator's arrays that never change, in the order of :func:`command_period_at`'s ``main`` table:
#: the three kernels' own address tables, the emulator's last command (float block, KRL ints, reals),
#: the identity frame (cmdCartPosFriOffset outside strategy 20), the noise bank's next row and the FRI
#: statistics' state and level bounds (:class:`~anycontact.hal.sim.fri_timing.FriLinkStatistics`), the
#: emulator's constants: ints (CI_*) and the period [s]
MAIN_ARRAYS = ("check_table", "targets_table", "end_table", "cmd_floats", "cmd_krl_int", "cmd_krl_real", "identity",
               "bank_row", "fri_state_f", "fri_state_i", "fri_bounds", "consts_i", "consts_f")  # fmt: skip
MAIN_LAYOUT = "iiifjffififif"
#: the int constants: torque-loop ticks per period, FRI statistics window, the program's phase in
#: command mode (KrlPhase.COMMAND), the hand's and forearm's mocap indices
CI_TICKS, CI_WINDOW, CI_PHASE, CI_HAND, CI_FOREARM = range(5)
CI_SIZE = 5
#: a command's or a measurement's arrays in a ``src`` / ``dst`` table: float block, KRL ints, KRL reals
MESSAGE_LAYOUT = "fjf"


@nb.njit(cache=True)
def copy_message_at(src, d_float, d_int, d_real):
    """A command's arrays (``src``: a table of :data:`MESSAGE_LAYOUT`: float block, KRL ints, KRL
    reals) into the three arrays given, element by element (same lengths)."""
    s = at.f64_1d(src, 0)
    for i in range(d_float.shape[0]):
        d_float[i] = s[i]
    s_int = at.i32_1d(src, 1)
    for i in range(d_int.shape[0]):
        d_int[i] = s_int[i]
    s_real = at.f64_1d(src, 2)
    for i in range(d_real.shape[0]):
        d_real[i] = s_real[i]


@nb.njit(cache=True)
def command_period_at(main, period, src, dst, position, flags, ack_counter, act_strategy, act_error, t0, t_next,
                      braked, clamped, contact, place, vis, point, body, latency):  # fmt: skip
    """One command-mode period (module docstring). ``main``: the table of :data:`MAIN_ARRAYS`; ``period``:
    run_period_at's table for the active contacts; ``src``: the answer's arrays, ``dst``: the arrays of
    the measurement to write (:data:`MESSAGE_LAYOUT`). ``position``: strategy 10 (else 30); ``flags``: the
    command's cmdFlags (latched, checked equal by the caller); ``ack_counter``: the last KRL request the
    program acted on, ``act_*`` its strategy and error; ``t0`` / ``t_next``: the KRC times of the period's
    start and of MSR_k+1 [s]; ``braked`` (then no limit check), ``clamped``, ``contact``: run_period's
    switches; with ``place``, the hand placed by place_touching_at(``vis``, ``point``, ``body``, mocap
    ids); the answer's ``latency`` [s] (NaN: none). Returns (:data:`DONE` or the stage it stopped before:
    NEED_NOISE, MISSED, FALLBACK, REFUSED, NEW_REQUEST, LIMIT; what the hand's placement returned,
    PLACED_NOTHING when none; the FRI statistics' :func:`~anycontact.hal.sim.fri_timing.statistics_view`)."""
    ci, period_s = at.i64_1d(main, 11), at.f64_1d(main, 12)[0]
    n_ticks, window = ci[CI_TICKS], ci[CI_WINDOW]
    fri_f, fri_i = at.f64_1d(main, 8), at.i64_1d(main, 9)
    bank_row = at.i64_1d(main, 7)
    row = bank_row[0]
    if row >= NOISE_BANK_PERIODS:
        return NEED_NOISE, PLACED_NOTHING, statistics_view(fri_f, fri_i, window)
    # 0. the FRI statistics
    if not record_packet(fri_f, fri_i, at.f64_1d(main, 10), window, period_s, latency):
        return MISSED, PLACED_NOTHING, statistics_view(fri_f, fri_i, window)
    # 1. the answer becomes the emulator's command
    cmd_int = at.i32_1d(main, 4)
    copy_message_at(src, at.f64_1d(main, 3), cmd_int, at.f64_1d(main, 5))
    # 2. quality and the KRC's check, 3. the KRL program has nothing new to act on
    if fri_i[2 * window + I_QUALITY] == 0:  # UNACCEPTABLE
        return FALLBACK, PLACED_NOTHING, statistics_view(fri_f, fri_i, window)
    if not joint_command_in_range_at(at.i64_2d(main, 0), position, flags):
        return REFUSED, PLACED_NOTHING, statistics_view(fri_f, fri_i, window)
    if cmd_int[REQ_COUNTER] != ack_counter:
        return NEW_REQUEST, PLACED_NOTHING, statistics_view(fri_f, fri_i, window)
    # 4. targets, 5. physics
    joint_command_targets_at(at.i64_2d(main, 1), flags, position, period_s)
    moved = place_touching_at(vis, point, body, ci[CI_HAND], ci[CI_FOREARM]) if place else PLACED_NOTHING
    run_period_at(period, t0, n_ticks, LAW_JOINT, braked, clamped, contact)
    # 6. limits and MSR_k+1
    if not period_end_at(at.i64_2d(main, 2), not braked, row, t_next, at.f64_1d(main, 6), at.i32_1d(dst, 1),
                         at.f64_1d(dst, 2), at.f64_1d(dst, 0)):  # fmt: skip
        return LIMIT, moved, statistics_view(fri_f, fri_i, window)
    bank_row[0] = row + 1
    out = at.i32_1d(dst, 1)
    out[ACT_STRATEGY], out[ACT_PHASE], out[ACT_ERROR] = act_strategy, ci[CI_PHASE], act_error
    out[ACT_COUNTER] = ack_counter
    return DONE, moved, statistics_view(fri_f, fri_i, window)


@nb.njit(cache=True)
def copy_stamped_at(src, dst, strategy, mode, counter):
    """A command's arrays into another's (``src`` → ``dst``, tables of :data:`MESSAGE_LAYOUT`: float block,
    KRL ints, KRL reals), then the KRL request (``strategy``, ``mode``, ``counter``:
    :meth:`~anycontact.hal.krl_channel.KrlRequester.stamp`) into the copy's KRL ints. What
    ``Command.copy_from`` and ``stamp`` do to the arrays, in one call instead of six numpy operations
    (the scalar fields stay Python's): the in-process backend's answer, every period."""
    d_int = at.i32_1d(dst, 1)
    copy_message_at(src, at.f64_1d(dst, 0), d_int, at.f64_1d(dst, 2))
    d_int[REQ_STRATEGY], d_int[REQ_MODE], d_int[REQ_COUNTER] = strategy, mode, counter


def main_table(arrays: tuple[np.ndarray, ...]) -> AddressTable:
    """The ``main`` table of :data:`MAIN_ARRAYS` (arrays in that order)."""
    if len(arrays) != len(MAIN_ARRAYS):
        raise ValueError(f"command_period main table: {len(arrays)} arrays, expected {len(MAIN_ARRAYS)}")
    return AddressTable(arrays, MAIN_LAYOUT)


def message_table(msg: Command | Measurement) -> AddressTable:
    """A command's or measurement's ``src`` / ``dst`` table (:data:`MESSAGE_LAYOUT`); ValueError when its
    arrays are not of the interface's types."""
    return AddressTable((msg.floats, msg.krl.int, msg.krl.real), MESSAGE_LAYOUT)
