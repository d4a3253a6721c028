"""``anycontact bench sunrise_codec``: Sunrise FRI codec cost per cycle (µs), against a 50 µs budget.

Per cycle a Sunrise FRI client decodes one ``FRIMonitoringMessage`` and encodes one ``FRICommandMessage``;
the controller side (the emulator) does the opposite. Timed on a full 1.x monitoring message of
COMMANDING_ACTIVE (all five joint arrays, ipo data, timestamp: 468 bytes, what KUKA's SDK would send in torque
mode) and a torque command (143 bytes), decoded the way a backend does (``recv_into`` the codec's buffer,
then ``decode_from_buffer``). Reported: the compiled decoder (the default) and the Python reference decoder
(``compiled=False``, what any datagram with rare fields takes), and the FRI 1.x codec's client cycle in the
same run as the floor of a cycle's codec work. Medians over batches; host speed and load with every run.
Writes ``.bench/sunrise_codec.json`` (or ``--out``).
"""

from __future__ import annotations

import os

import numpy as np

from anycontact.bench import bench_parser, write_report
from anycontact.bench._host import describe, line, per_call_us
from anycontact.hal.sunrise import messages as mm
from anycontact.hal.sunrise.codec import CommandCodec, MonitoringCodec
from anycontact.hal.sunrise.kernel import warm_up
from anycontact.hal.sunrise.messages import CommandMessage, MonitoringMessage

BUDGET_US = 50.0  # issue 19: encode + decode per cycle


def _monitoring(rng: np.random.Generator) -> MonitoringMessage:
    m = MonitoringMessage()
    m.present = (mm.M_ROBOT_INFO | mm.M_NUMBER_OF_JOINTS | mm.M_SAFETY_STATE | mm.M_DRIVE_STATE | mm.M_OPERATION_MODE
                 | mm.M_CONTROL_MODE | mm.M_MEASURED_JOINT_POSITION | mm.M_MEASURED_TORQUE
                 | mm.M_COMMANDED_JOINT_POSITION | mm.M_COMMANDED_TORQUE | mm.M_EXTERNAL_TORQUE | mm.M_TIMESTAMP
                 | mm.M_CONNECTION_INFO | mm.M_SEND_PERIOD | mm.M_RECEIVE_MULTIPLIER | mm.M_IPO_JOINT_POSITION
                 | mm.M_CLIENT_COMMAND_MODE | mm.M_OVERLAY_TYPE | mm.M_TRACKING_PERFORMANCE)
    m.sequence_counter, m.reflected_sequence_counter = 123_456, 123_455
    m.number_of_joints, m.drive_state, m.operation_mode, m.control_mode = 7, bytes([2] * 7), 2, 2
    m.f[:42] = rng.normal(size=42)
    m.timestamp_sec, m.timestamp_nanosec = 1_766_000_000, 987_654_321
    m.session_state, m.quality, m.send_period_ms, m.receive_multiplier = 4, 3, 1, 1
    m.client_command_mode, m.overlay_type, m.tracking_performance = 3, 1, 0.998
    return m


def _command(rng: np.random.Generator) -> CommandMessage:
    c = CommandMessage()
    c.present = mm.C_COMMAND_DATA | mm.C_JOINT_POSITION | mm.C_JOINT_TORQUE
    c.sequence_counter, c.reflected_sequence_counter = 98_765, 123_456
    c.joint_position[:] = rng.normal(size=7)
    c.joint_torque[:] = rng.normal(size=7) * 20
    return c


def main(argv: list[str]) -> int:
    p = bench_parser("sunrise_codec", __doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=30_000, help="calls per measured operation")
    args = p.parse_args(argv)

    warm_up()
    rng = np.random.default_rng(0)
    mon_src, cmd_src = _monitoring(rng), _command(rng)
    mon_wire = bytes(MonitoringCodec().encode(mon_src))
    cmd_wire = bytes(CommandCodec().encode(cmd_src))
    client_mon, reference_mon, client_cmd = MonitoringCodec(), MonitoringCodec(compiled=False), CommandCodec()
    robot_mon, robot_cmd = MonitoringCodec(), CommandCodec()
    n_mon, n_cmd = len(mon_wire), len(cmd_wire)

    def decode_with(codec: MonitoringCodec):
        def run() -> None:
            codec.recv_buffer[:n_mon] = mon_wire  # what recv_into does
            if codec.decode_from_buffer(n_mon) is None:
                raise RuntimeError("the benchmark's monitoring message was rejected")
        return run

    def client_cycle() -> None:
        decode_with(client_mon)()
        client_cmd.encode(cmd_src)

    def robot_cycle() -> None:
        robot_mon.encode(mon_src)
        robot_cmd.recv_buffer[:n_cmd] = cmd_wire
        robot_cmd.decode_from_buffer(n_cmd)

    from anycontact.hal.fri.codec import CmdCodec, MsrCodec
    from anycontact.hal.interface import Command, Measurement

    msr, cmd = MsrCodec(), CmdCodec()
    msr_wire = bytes(msr.encode(Measurement()))
    msr_out, cmd1 = Measurement(), Command()

    def fri1_client_cycle() -> None:
        msr.buffer[:len(msr_wire)] = msr_wire
        msr.decode_from_buffer(len(msr_wire), msr_out)
        cmd.encode(cmd1)

    host = describe(with_floor=False)
    results = {
        "monitoring_decode_compiled": per_call_us(decode_with(client_mon), args.cycles),
        "monitoring_decode_python": per_call_us(decode_with(reference_mon), args.cycles // 3),
        "command_encode": per_call_us(lambda: client_cmd.encode(cmd_src), args.cycles),
        "client_cycle": per_call_us(client_cycle, args.cycles),  # decode monitoring + encode command
        "controller_cycle": per_call_us(robot_cycle, args.cycles // 3),  # encode monitoring + decode command (emulator)
        "fri1_client_cycle_floor": per_call_us(fri1_client_cycle, args.cycles),
    }
    report = {"benchmark": "sunrise_codec", "host": host, "cycles": args.cycles, "budget_us": BUDGET_US,
              "monitoring_bytes": n_mon, "command_bytes": n_cmd, "results": results,
              "load_average_1min_after": round(os.getloadavg()[0], 2)}
    print(f"Sunrise FRI codec ({n_mon}-byte monitoring, {n_cmd}-byte torque command), µs per call: "
          f"median / worst batch of 1000")
    print(line(host))
    for name, r in results.items():
        print(f"  {name:<28} {r['median_us']:7.2f}  {r['worst_batch_us']:7.2f}")
    verdict = "within" if results["client_cycle"]["median_us"] <= BUDGET_US else "OVER"
    print(f"client cycle {results['client_cycle']['median_us']:.1f} µs: {verdict} the {BUDGET_US:.0f} µs budget")
    write_report(args.out, report)
    print(f"written {args.out}")
    return 0
