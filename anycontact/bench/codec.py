"""``anycontact bench codec``: FRI 1.x codec cost per cycle (µs).

Per FRI cycle the remote decodes one MSR (916 B) and encodes one CMD (376 B); the emulator does the
opposite. Each operation is timed over ``--cycles`` iterations with ``perf_counter_ns`` on realistic
contents (a measurement produced by the codec round trip of non-trivial values), in batches so
that the per-batch median and worst batch are reported. Writes ``.bench/codec.json`` (or ``--out``).
"""

from __future__ import annotations

import os
import platform

import numpy as np

from anycontact.bench import bench_parser, write_report
from anycontact.bench._host import per_call_us
from anycontact.hal.fri.codec import CmdCodec, MsrCodec
from anycontact.hal.interface import Command, FriQuality, FriState, Measurement


def _filled_measurement(rng: np.random.Generator) -> Measurement:
    m = Measurement(send_seq=123, refl_seq=122, state=FriState.CMD, quality=FriQuality.PERFECT, power=0x7F)
    for value in vars(m).values():
        if isinstance(value, np.ndarray) and value.dtype == np.float64:
            value[...] = rng.normal(size=value.shape)
    m.krl.int[:] = rng.integers(-100, 100, 16)
    return m


def _filled_command(rng: np.random.Generator) -> Command:
    c = Command(send_seq=5, refl_seq=123)
    for value in vars(c).values():
        if isinstance(value, np.ndarray) and value.dtype == np.float64:
            value[...] = rng.normal(size=value.shape)
    return c


def main(argv: list[str]) -> int:
    p = bench_parser("codec", __doc__.splitlines()[0])
    p.add_argument("--cycles", type=int, default=50_000, help="encode/decode round trips per message type")
    args = p.parse_args(argv)

    rng = np.random.default_rng(0)
    msr_src, cmd_src = _filled_measurement(rng), _filled_command(rng)
    msr_codec, cmd_codec = MsrCodec(), CmdCodec()
    msr_out, cmd_out = Measurement(), Command()
    msr_wire = bytes(msr_codec.encode(msr_src))
    cmd_wire = bytes(cmd_codec.encode(cmd_src))
    n_msr, n_cmd = len(msr_wire), len(cmd_wire)

    def msr_decode() -> None:
        msr_codec.buffer[:n_msr] = msr_wire  # what recv_into does
        msr_codec.decode_from_buffer(n_msr, msr_out)

    def cmd_decode() -> None:
        cmd_codec.buffer[:n_cmd] = cmd_wire
        cmd_codec.decode_from_buffer(n_cmd, cmd_out)

    def remote_cycle() -> None:
        msr_decode()
        cmd_codec.encode(cmd_src)

    def krc_cycle() -> None:
        msr_codec.encode(msr_src)
        cmd_decode()

    results = {
        "msr_decode": per_call_us(msr_decode, args.cycles),
        "msr_encode": per_call_us(lambda: msr_codec.encode(msr_src), args.cycles),
        "cmd_decode": per_call_us(cmd_decode, args.cycles),
        "cmd_encode": per_call_us(lambda: cmd_codec.encode(cmd_src), args.cycles),
        "remote_cycle": per_call_us(remote_cycle, args.cycles),  # decode MSR + encode CMD
        "krc_cycle": per_call_us(krc_cycle, args.cycles),  # encode MSR + decode CMD
    }
    report = {
        "benchmark": "codec",
        "cycles": args.cycles,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "load_avg": os.getloadavg(),
        "results": results,
    }
    print(f"FRI codec, {args.cycles} calls each (µs per call: mean / median batch / worst batch of 1000), "
          f"load average {os.getloadavg()[0]:.1f}")  # fmt: skip
    for name, r in results.items():
        print(f"  {name:<13} {r['mean_us']:7.2f}  {r['median_us']:7.2f}  {r['worst_batch_us']:7.2f}")
    write_report(args.out, report)
    print(f"written {args.out}")
    return 0
