"""In-process, lock-step experiment on the elastic emulator with the real estimator algorithm.

The loop is the deployed chain without the processes and the network, one FRI period per step:
the emulator (KRC + elastic arm + virtual human) --MSR--> :class:`anycontact.common.pipeline.Pipeline`
(velocity filter, estimator on the measured joint torques, the contact rule, the contact law and the
safety layer: the same objects the services run) --CMD (strategy 30, zero stiffness and damping,
τ_FRI, positions mirrored)--> the emulator.

Contact point: the emulator's true contact point (its ground truth) stands in for perception —
the estimator gets it as if localised by the camera, at the control rate. The human is the
experiment's contact list, given to the emulator's virtual human as a scenario; its times are
shifted by the start-up time (the KRL program must reach command mode first, ``WARMUP_S``).

Robot fallbacks on purpose (``fallbacks``: (experiment time [s], cycles) bursts): in those
commanding cycles the controller's torque is replaced by exactly what the robot service sends for a
missed deadline — :meth:`CommandGuard.fallback` with the robot parameter file's ``[fallback]`` table
and the robot service's default hold settings (level 1 damping, level 2 joint-impedance hold from
the ``hold_after``-th miss on), clamped like every command — and the cycles are marked in
``Recording.fallback``, so the checks treat them as on the stack. This reproduces, lock-step and
deterministically, what a burst of deadline misses does to a contact (the stack's real-time runs
get such bursts from host scheduling, at random).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from anycontact.common.control.command_guard import CommandGuard
from anycontact.common.control.gains import NOMINAL_ANSWER_LATENCY_S, ControllerConfig
from anycontact.common.estimation.estimator import ContactPoint
from anycontact.common.pipeline import Pipeline
from anycontact.common.robot_params import RobotParams
from anycontact.experiments.definitions import Experiment
from anycontact.experiments.inprocess import Recording, contact_law
from anycontact.hal import krl_channel as kc
from anycontact.hal.interface import TORQUE_MODE_FLAGS, Command, FriState, Strategy

WARMUP_S = 2.0  # [s] KRC time reserved to reach command mode before the experiment's t = 0
#: [s] when each lock-step command reaches the emulated KRC after its measurement: the latency the
#: contact law compensates (one value for every path)
ANSWER_LATENCY_S = NOMINAL_ANSWER_LATENCY_S


def run_emulated(
    params: RobotParams,
    exp: Experiment,
    config: ControllerConfig,
    on_cycle: Callable[[int, int], None] | None = None,
    emulator_overrides: dict | None = None,
    period_s: float = 0.005,
    fallbacks: Sequence[tuple[float, int]] = (),
) -> Recording:
    from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
    from anycontact.hal.sim.human import Scenario

    scen = exp.scenario_dict()
    for c in scen["contact"]:
        c["t_start"] = float(c["t_start"]) + WARMUP_S
    ecfg = EmulatorConfig.from_dict({"period_s": period_s, "q0": list(np.radians(exp.start_deg(params))),
                                     "robot": params.name,
                                     **(emulator_overrides or {})})
    emu = LwrEmulator(ecfg, params)
    emu.set_scenario(Scenario.from_dict(scen))
    law = contact_law(config, params, period_s)
    pipe = Pipeline(params, law, period_s, safety=exp.safety)
    ctrl, guard = law.ctrl, pipe.control.safety
    req = kc.KrlRequester()
    req.request(kc.MODE_COMMAND, int(Strategy.JOINT_IMPEDANCE))
    cmd = Command()
    cmd.flags = TORQUE_MODE_FLAGS
    n = round(exp.duration_s / period_s)
    rec = Recording.allocate(n, params.n)
    fb_guard = _robot_fallback_guard(params, period_s) if fallbacks else None
    fb_at = _fallback_cycles(fallbacks, n, period_s)
    misses = 0
    meas = emu.reset()
    k = -1
    while True:
        t_krc = float(meas.timestamp)
        q = meas.msr_jnt_pos
        gt = emu.ground_truth()
        now_ns = round(t_krc * 1e9)
        pipe.estimator.set_contact_points([ContactPoint(c.link, c.point_link, now_ns) for c in gt.contacts[:1]])
        in_cmd = meas.state == FriState.CMD
        running = in_cmd and t_krc >= WARMUP_S - 1e-9
        tau = pipe.step(t_krc, now_ns, q, meas.msr_jnt_trq, in_cmd)
        if running:
            k += 1
            if k >= n:
                break
            _record(rec, k, t_krc - WARMUP_S, q, pipe, tau, gt, ctrl, guard, config)
            if on_cycle is not None:
                on_cycle(k, n)
        elif t_krc > WARMUP_S + 1.0:
            raise RuntimeError(f"emulator did not reach command mode (state {meas.state!r}, "
                               f"stop: {emu.last_stop_reason!r})")
        cmd.jnt_pos[:] = q  # mirrored: zero stiffness anyway
        cmd.jnt_stiffness[:] = 0.0
        cmd.jnt_damping[:] = 0.0
        cmd.add_jnt_trq[:] = tau if in_cmd else 0.0
        if fb_guard is not None and in_cmd:
            if running and k in fb_at:  # the robot service's fallback instead of the controller's command
                misses += 1
                fb_guard.fallback(misses, q, pipe.inp.qd, cmd.add_jnt_trq, cmd.jnt_pos, cmd.jnt_stiffness,
                                  cmd.jnt_damping)
                rec.fallback[k] = True
            elif misses:
                misses = 0
                fb_guard.recovered()
            fb_guard.clamp(cmd.add_jnt_trq, cmd.jnt_pos, cmd.jnt_stiffness, cmd.jnt_damping)
        req.stamp(cmd.krl.int)
        cmd.send_seq = meas.send_seq
        meas = emu.step(cmd, ANSWER_LATENCY_S)
        if emu.state != FriState.CMD and running:
            rec.trip_reason = rec.trip_reason or f"emulator left command mode: {emu.last_stop_reason}"
    rec.counters = {**ctrl.counters, **{f"safety_{a}": b for a, b in guard.counters.items()},
                    **{f"emulator_{a}": b for a, b in emu.counters.items()}, "fallback_cycles": int(rec.fallback.sum())}
    if guard.reason:
        rec.trip_reason = guard.reason
    return rec


def _robot_fallback_guard(params: RobotParams, period_s: float) -> CommandGuard:
    """The robot service's command guard with its default configuration (services/robot/config.py)."""
    from anycontact.services.robot.config import RobotConfig

    rc = RobotConfig()
    damping, hold = rc.joint_arrays(params)
    return CommandGuard(params, period_s, rc.producer, damping=damping, hold_stiffness=hold,
                        hold_damping=rc.hold_damping, hold_after=rc.hold_after, hold_ramp_s=rc.hold_ramp_s)


def _fallback_cycles(fallbacks: Sequence[tuple[float, int]], n: int, period_s: float) -> set[int]:
    """Recording indices of the injected fallback cycles: each burst (t [s], cycles) from t on."""
    out: set[int] = set()
    for t, cycles in fallbacks:
        if cycles < 1 or not 0.0 <= t < n * period_s:
            raise ValueError(f"fallback burst ({t} s, {cycles} cycles) outside the experiment (0..{n * period_s} s)")
        k0 = round(t / period_s)
        out.update(range(k0, min(n, k0 + int(cycles))))
    return out


def _record(rec: Recording, k, t, q, pipe: Pipeline, tau, gt, ctrl, guard, config) -> None:
    rec.t[k] = t
    rec.q[k] = q
    rec.qd[k] = pipe.inp.qd
    rec.tau[k] = tau
    rec.residual[k] = pipe.estimate.r
    F = np.zeros(3)
    if gt.contacts:
        c = gt.contacts[0]
        F = c.force_world
        rec.true_link[k] = c.link
        rec.x_true[k] = c.point_world
    rec.F_true[k] = F
    inp = pipe.inp
    rec.F_hat[k] = inp.F_hat
    rec.record_controller(k, ctrl, config.mode, inp.detected, guard.tripped)
