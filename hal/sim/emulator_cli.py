"""``anycontact emulator``: the emulated robot controller on the network, from the command line.

``--protocol fri`` (default): a KUKA KRC speaking FRI 1.x (the LWR 4); ``--protocol sunrise``: a KUKA Sunrise
cabinet speaking Sunrise FRI (LBR iiwa / Med, :mod:`anycontact.hal.sim.sunrise_cabinet`), e.g.
``anycontact emulator --protocol sunrise --robot iiwa7``. Builds an
:class:`~anycontact.hal.sim.emulator.LwrEmulator` for ``--robot`` from ``--config`` (TOML/JSON with
:class:`~anycontact.hal.sim.config.EmulatorConfig` fields; with Sunrise an optional ``[sunrise]`` table of
:class:`~anycontact.hal.sim.sunrise_cabinet.SunriseAppConfig` fields) and the options, wraps it in a
:class:`~anycontact.hal.sim.krc_udp.KrcUdpLink` (Sunrise: :class:`~anycontact.hal.sim.sunrise_udp.SunriseUdpLink`)
with the fault injection of
:mod:`anycontact.hal.sim.link_faults`, runs until SIGINT/SIGTERM, ``--duration`` or ``--cycles`` and
writes the link's report (``--stats-out``).
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import signal
import sys
from pathlib import Path

from anycontact.common.cli_help import HelpFormatter
from anycontact.hal.sim.config import DEFAULT_PERIOD_S
from anycontact.hal.sim.krc_udp import PACINGS, KrcLinkConfig, KrcUdpLink
from anycontact.hal.sim.link_faults import LinkFaults

PROTOCOLS = ("fri", "sunrise")
#: the client's port when none is given: FRI 1.x's usual 49938, Sunrise's KUKA default 30200
DEFAULT_REMOTE = {"fri": ("127.0.0.1", 49938), "sunrise": ("127.0.0.1", 30200)}
DEFAULT_ROBOT = {"fri": "lwr4", "sunrise": "iiwa7"}


def _host_port(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host, int(port)


def _window(text: str) -> tuple[float, float]:
    start, _, dur = text.partition(":")
    try:
        return float(start), float(dur)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:DURATION in seconds, got {text!r}") from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(formatter_class=HelpFormatter,
        prog="anycontact emulator",
        description="Run the robot emulator as a KUKA controller on the network (FRI 1.x or Sunrise FRI over UDP).",
    )
    p.add_argument("--protocol", choices=PROTOCOLS, default="fri",
                   help="fri: a KRC with FRI 1.x (LWR 4); sunrise: a Sunrise cabinet (LBR iiwa / Med)")
    p.add_argument("--robot", default=None,
                   help="robot parameter file common/robots/<name>.toml (default: lwr4 with fri, iiwa7 with sunrise)")
    p.add_argument("--command-mode", choices=("torque", "position"), default=None,
                   help="sunrise: the emulated application's ClientCommandMode (default torque)")
    p.add_argument("--remote", type=_host_port, default=None,
                   help="remote HOST:PORT (default 127.0.0.1:49938 with fri, 127.0.0.1:30200 with sunrise)")
    p.add_argument("--bind", type=_host_port, default=("0.0.0.0", 0), help="local HOST:PORT (default any)")
    p.add_argument("--period", type=float, default=DEFAULT_PERIOD_S, help="FRI sample period [s] (0.001..0.1)")
    p.add_argument("--physics-dt", type=float, default=None, help="physics step [s] (default: emulator's)")
    p.add_argument("--pacing", choices=PACINGS, default="realtime",
                   help="realtime: the KRC's own clock; lockstep: one period per received command")
    p.add_argument("--scenario", default=None, help="virtual human scenario name or path")
    p.add_argument("--config", type=Path, default=None, help="TOML/JSON file with EmulatorConfig fields")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection and sensor noise")
    p.add_argument("--duration", type=float, default=None, help="stop after this much KRC time [s]")
    p.add_argument("--cycles", type=int, default=None, help="stop after this many periods")
    p.add_argument("--answer-window", type=float, default=0.7, help="realtime: answer deadline, fraction of T")
    p.add_argument("--lockstep-timeout", type=float, default=1.0, help="lockstep: answer timeout [s]")
    g = p.add_argument_group("fault injection (seeded by --seed)")
    g.add_argument("--faults-on", choices=("cmd", "msr", "both"), default="cmd", help="direction(s) affected")
    g.add_argument("--loss", type=float, default=0.0, help="datagram loss probability")
    g.add_argument("--burst-rate", type=float, default=0.0, help="probability a loss burst starts")
    g.add_argument("--burst-len", type=int, default=0, help="datagrams lost per burst")
    g.add_argument("--latency-ms", type=float, default=0.0, help="added one-way latency [ms]")
    g.add_argument("--jitter-ms", type=float, default=0.0, help="added uniform jitter [ms]")
    g.add_argument("--duplicate", type=float, default=0.0, help="duplication probability")
    g.add_argument("--reorder", type=float, default=0.0, help="reordering probability")
    g.add_argument("--faults-from", type=float, default=0.0, help="faults apply from this KRC time [s]")
    g.add_argument("--faults-until", type=float, default=math.inf, help="... until this KRC time [s]")
    g.add_argument("--blackout", type=_window, action="append", default=[], help="START:DURATION [s], repeatable")
    g.add_argument("--restart-at", type=float, action="append", default=[], help="KRC restart at [s], repeatable")
    g.add_argument("--restart-pause", type=float, default=0.2, help="silence during a restart [s]")
    g.add_argument("--restart-new-port", action="store_true", help="send from a new UDP port after a restart")
    p.add_argument("--stats-out", type=Path, default=None, help="write the run's report as JSON here at exit")
    p.add_argument("--cpu", type=int, default=None, help="pin to this CPU")
    p.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority (if permitted)")
    return p


def _emulator_config(args: argparse.Namespace) -> tuple:
    """(EmulatorConfig, the ``[sunrise]`` table or {}) from ``--config`` and the options."""
    from anycontact.hal.sim.emulator import EmulatorConfig

    d: dict = {}
    if args.config is not None:
        text = args.config.read_text()
        if args.config.suffix == ".json":
            d = json.loads(text)
        else:
            from anycontact.common.compat import tomllib

            d = tomllib.loads(text)
    d["period_s"] = args.period
    d["seed"] = args.seed
    if args.physics_dt is not None:
        d["physics_dt"] = args.physics_dt
    if args.scenario is not None:
        d["scenario"] = args.scenario
    app = dict(d.pop("sunrise", {}) or {})
    if args.protocol != "sunrise" and app:
        raise ValueError("a [sunrise] table needs --protocol sunrise")
    if args.command_mode is not None:
        app["command_mode"] = args.command_mode
    if args.robot is not None:
        d["robot"] = args.robot
    else:
        d.setdefault("robot", DEFAULT_ROBOT[args.protocol])
    return EmulatorConfig.from_dict(d), app


def link_config_from_args(args: argparse.Namespace) -> KrcLinkConfig:
    faults = LinkFaults(
        loss=args.loss, burst_rate=args.burst_rate, burst_len=args.burst_len,
        latency_s=args.latency_ms * 1e-3, jitter_s=args.jitter_ms * 1e-3,
        duplicate=args.duplicate, reorder=args.reorder, blackouts=tuple(args.blackout),
        start_s=args.faults_from, stop_s=args.faults_until,
    )  # fmt: skip
    none = LinkFaults()
    return KrcLinkConfig(
        remote=args.remote or DEFAULT_REMOTE[args.protocol],
        bind=args.bind,
        pacing=args.pacing,
        answer_window=args.answer_window,
        lockstep_timeout_s=args.lockstep_timeout,
        msr_faults=faults if args.faults_on in ("msr", "both") else none,
        cmd_faults=faults if args.faults_on in ("cmd", "both") else LinkFaults(),
        restart_at_s=tuple(args.restart_at),
        restart_pause_s=args.restart_pause,
        restart_new_port=args.restart_new_port,
        seed=args.seed,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    from anycontact.common.rt import apply_thread_realtime
    from anycontact.hal.sim.emulator import LwrEmulator

    try:
        link_cfg = link_config_from_args(args)
        link_cfg.validate()
        emu_cfg, app_table = _emulator_config(args)
        emulator = LwrEmulator(emu_cfg)
        if args.protocol == "sunrise":
            from anycontact.hal.sim.sunrise_cabinet import SunriseAppConfig, SunriseCabinet
            from anycontact.hal.sim.sunrise_udp import SunriseUdpLink

            link: KrcUdpLink = SunriseUdpLink(SunriseCabinet(emulator, SunriseAppConfig.from_dict(app_table)),
                                              link_cfg)
        else:
            link = KrcUdpLink(emulator, link_cfg)
    except (ValueError, OSError, KeyError) as exc:
        print(f"anycontact emulator: {exc}", file=sys.stderr)
        return 2
    rt = apply_thread_realtime(args.cpu, args.rt_priority)
    for err in rt["errors"]:  # type: ignore[union-attr]
        print(f"anycontact emulator: realtime settings not applied: {err}", file=sys.stderr)

    def _on_signal(signum: int, _frame: object) -> None:
        link.stop()

    signal.signal(signal.SIGTERM, _on_signal)
    signal.signal(signal.SIGINT, _on_signal)
    link.open()
    gc.collect()
    gc.freeze()  # everything built so far is permanent: no full collection scans it mid-run
    host, port = link.local_address
    remote = link_cfg.remote
    what = "Sunrise cabinet" if args.protocol == "sunrise" else "KRC"
    print(f"anycontact emulator: {what} ({emu_cfg.robot}) at {host}:{port} -> remote {remote[0]}:{remote[1]}, "
          f"T = {args.period * 1e3:g} ms, {args.pacing}", flush=True)  # fmt: skip
    try:
        report = link.run(duration_s=args.duration, cycles=args.cycles)
    finally:
        link.close()
    text = json.dumps(report, indent=2)
    if args.stats_out is not None:
        args.stats_out.parent.mkdir(parents=True, exist_ok=True)
        args.stats_out.write_text(text)
    c = report["counters"]
    state = report["sunrise"]["session_state"] if "sunrise" in report else report["emulator"]["state"]
    quality = report["sunrise"]["quality"] if "sunrise" in report else report["emulator"]["quality"]
    print(f"anycontact emulator: {report['cycles']} cycles, {c['answered']} answered, {c['missed']} missed, "
          f"final state {state} quality {quality}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
