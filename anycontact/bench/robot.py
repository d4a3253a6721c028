"""``anycontact bench robot``: the robot service's compute per cycle, both of its hot paths.

- ``publish``: an FRI 1.x measurement datagram (916 bytes, recorded from the emulator) is decoded
  by the FRI backend's codec into the :class:`Measurement`, the joint velocity filtered, the
  :class:`RobotState` built and encoded — what happens between the datagram's arrival and the
  state's ``put`` (the robot's ``robot.publish`` hop without the socket wake-up), the payload by
  the service's compiled writer; ``publish_struct`` the same with the message Struct and msgspec
  (the path the writer replaced, for comparison: not a target);
- ``send``: a controller's :class:`TorqueCommand` payload is decoded, validated by the command
  guard (``CommandSlot.offer``), filled into the command arrays, clamped into every limit and handed
  to the real FRI backend, which encodes the 376-byte datagram and sends it over a real loopback UDP
  socket — the ``robot.send`` hop without the Zenoh callback's wake-up.

Both run the service's own objects (``anycontact.services.robot``), SCHED_FIFO when permitted,
with the garbage collector frozen as the service freezes it. The report carries the host's speed
and the Pinocchio dynamics floor. Targets (issue 12, on the project's 2-core host): p50 ≤ 50 µs,
p99 ≤ 100 µs for each. Writes ``.bench/robot.json`` (or ``--out``).
"""

from __future__ import annotations

import gc
import socket
import time

import numpy as np

from anycontact.bench import add_period, add_rt_priority, bench_parser, write_report
from anycontact.bench._host import IDLE_HELP, describe, line
from anycontact.common import messages as m
from anycontact.common.control.command_guard import CommandGuard
from anycontact.common.estimation.velocity import VelocityFilter
from anycontact.common.robot_params import load_robot_params
from anycontact.common.timing import exact_stats_us
from anycontact.hal.fri.codec import MsrCodec
from anycontact.hal.fri.remote import FriRemoteBackend
from anycontact.hal.interface import FriState, Measurement, Strategy
from anycontact.services.robot.command_slot import CommandSlot
from anycontact.services.robot.messages import robot_state_message
from anycontact.services.robot.mode_control import active_strategy, in_torque_mode
from anycontact.services.robot.outgoing import OutgoingCommand
from anycontact.services.robot.state_wire import StateWriter


def _datagrams(cycles: int, period_s: float) -> list[bytes]:
    """MSR datagrams of the emulator in command mode (strategy 30), as the KRC sends them."""
    from anycontact.hal.interface import TORQUE_MODE_FLAGS, Command
    from anycontact.hal.krl_channel import MODE_COMMAND, KrlRequester
    from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator

    emu = LwrEmulator(EmulatorConfig(period_s=period_s, seed=1), load_robot_params())
    codec, cmd, req = MsrCodec(), Command(), KrlRequester()
    req.request(MODE_COMMAND, int(Strategy.JOINT_IMPEDANCE))
    cmd.flags = TORQUE_MODE_FLAGS
    out = []
    for _ in range(cycles + 1000):
        meas = emu.measurement
        cmd.jnt_pos[:] = meas.msr_jnt_pos
        req.stamp(cmd.krl.int)
        cmd.send_seq = (cmd.send_seq + 1) & 0xFFFF
        meas = emu.step(cmd, 2e-4)
        if meas.state == FriState.CMD:
            out.append(bytes(codec.encode(meas)))
            if len(out) == cycles:
                break
    return out


def time_publish(datagrams: list[bytes], period_s: float, idle_s: float = 0.0, struct: bool = False) -> np.ndarray:
    """Decode, velocity, the state's payload: the service's compiled writer, or (``struct``) the
    message Struct and msgspec, the path it replaced (same bytes: tests/test_robot_state_wire.py)."""
    params = load_robot_params()
    codec, meas = MsrCodec(), Measurement()
    vel = VelocityFilter(period_s, 40.0, n=params.n)
    mirror = np.zeros(params.n)
    writer = StateWriter("bench", params.n)
    times = np.empty(len(datagrams), dtype=np.int64)
    for i, dg in enumerate(datagrams):
        codec.buffer[: len(dg)] = dg  # what recvfrom_into leaves in the codec's buffer
        if idle_s:
            time.sleep(idle_s)
        t0 = time.perf_counter_ns()
        codec.decode_from_buffer(len(dg), meas)
        qd = vel.update(meas.msr_jnt_pos, 1)
        commanding = in_torque_mode(meas)
        if struct:
            st = robot_state_message(meas, "bench", i + 1, qd, vel.cutoff_hz, period_s, commanding,
                                     active_strategy(meas), mirror)
            st.epoch = 1
            st.stamps.meas_recv = t0
            st.stamps.state_pub = time.monotonic_ns()
            m.encode(st)
        else:
            writer.encode(meas, i + 1, 1, t0, time.monotonic_ns(), qd, vel.cutoff_hz, period_s, commanding,
                          active_strategy(meas), mirror)
        times[i] = time.perf_counter_ns() - t0
    return times


def time_send(datagrams: list[bytes], period_s: float, idle_s: float = 0.0) -> np.ndarray:
    """The real FRI backend answering real MSRs over loopback UDP; only the command's path is timed."""
    params = load_robot_params()
    krc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    krc.bind(("127.0.0.1", 0))
    be = FriRemoteBackend("127.0.0.1", 0, period_s=period_s, krc_address=krc.getsockname())
    be.open()
    guard = CommandGuard(params, period_s, "controller", damping=list(params.fallback_damping),
                         hold_stiffness=list(params.hold_stiffness))
    out = OutgoingCommand(guard, params.n)
    sent: list[int] = []

    def send(cmd: m.TorqueCommand) -> int:
        out.from_controller(cmd.tau, be.measurement.msr_jnt_pos)
        return out.clamp_and_send(be)

    slot = CommandSlot(guard, send=send)
    dec = m.Decoder(m.TorqueCommand)
    rng = np.random.default_rng(2)
    times = np.empty(len(datagrams), dtype=np.int64)
    try:
        for i, dg in enumerate(datagrams):
            krc.sendto(dg, be.address)
            meas = be.receive(1.0)
            assert meas is not None, "the backend did not receive the MSR"
            seq = i + 1
            tau = (guard.last_tau + rng.uniform(-0.5, 0.5, params.n)).tolist()
            payload = m.encode(m.TorqueCommand(seq=seq, tau=tau, producer="controller", law="contact"))
            slot.arm(seq, expected=True, deadline_ns=time.monotonic_ns() + 10**9, direct=True)
            if idle_s:
                time.sleep(idle_s)
            t0 = time.perf_counter_ns()
            slot.offer(dec.decode(payload))  # decode, validate, clamp, encode, sendto
            times[i] = time.perf_counter_ns() - t0
            _, _, t_sent = slot.take(0)
            sent.append(int(t_sent > 0))
            krc.recv(1024)
    finally:
        be.close()
        krc.close()
    if sum(sent) != len(datagrams):
        raise RuntimeError(f"only {sum(sent)} of {len(datagrams)} commands were sent")
    return times


def main(argv: list[str]) -> int:
    ap = bench_parser("robot", __doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=3000, help="cycles per path (default 3000)")
    add_period(ap)
    add_rt_priority(ap, 80)
    ap.add_argument("--idle-ms", type=float, default=0.0, help=IDLE_HELP)
    args = ap.parse_args(argv)
    from anycontact.common import rt

    host = describe()
    print(line(host))
    sched = rt.set_fifo(args.rt_priority) if args.rt_priority else "scheduler: unchanged"
    print(sched)
    datagrams = _datagrams(args.cycles, args.period)
    gc.collect()
    gc.freeze()
    results = {}
    paths = (("publish", time_publish), ("send", time_send),
             ("publish_struct", lambda d, p, i: time_publish(d, p, i, struct=True)))
    for name, fn in paths:
        times = fn(datagrams, args.period, args.idle_ms / 1e3)[20:]
        us = exact_stats_us(times)
        results[name] = us
        print(f"robot {name:<8} p50 {us['p50']:7.1f} µs  p99 {us['p99']:7.1f}  p99.9 {us['p99.9']:7.1f}  "
              f"max {us['max']:7.1f}  ({us['n']} cycles)", flush=True)
    met = all(r["p50"] <= 50.0 and r["p99"] <= 100.0 for k, r in results.items() if k != "publish_struct")
    print(f"both paths vs target p50 <= 50 / p99 <= 100 us: {'met' if met else 'NOT met'}")
    report = {"benchmark": "robot", "unit": "microseconds per robot cycle", "period_s": args.period,
              "idle_ms": args.idle_ms, "scheduler": sched, "host": host, "results": results,
              "target": {"target_p50_us": 50.0, "target_p99_us": 100.0, "met": met}}
    write_report(args.out, report)
    print(f"bench robot: wrote {args.out}")
    return 0
