"""``anycontact bench tls``: what TLS, the router hop and access control cost the 5 ms loop.

Two processes play the loop's two ends (:mod:`anycontact.security.loopcheck`: the "robot" publishes a
512-byte state every period and waits for the "controller"'s command of the same sequence number),
over each transport in turn, on loopback:

- ``tcp-peer``        the fabric's default: peers connected directly over TCP;
- ``tls-peer``        the same over mTLS (pure TLS cost);
- ``tcp-router``      both clients of a router process over TCP (the router hop);
- ``tls-router``      clients of a router over mTLS;
- ``tls-router-acl``  the ``secure`` profile: mTLS and the generated access control in the router.

Every process runs SCHED_FIFO (``--rt-priority``, default 40) as the deployment's systemd units do;
where that is not permitted they run at normal priority and say so. Prints a table of round-trip
percentiles (state published -> command received, µs) and misses, and writes ``.bench/tls.json`` (or ``--out``).
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from anycontact.bench import bench_parser, write_report
from anycontact.common.paths import child_cwd
from anycontact.launcher.supervisor import free_tcp_port
from anycontact.security import certs
from anycontact.security import zenoh_config as zc

SCENARIOS = ("tcp-peer", "tls-peer", "tcp-router", "tls-router", "tls-router-acl")
IDENTITIES = ("robot", "controller", "router")


def _no_scouting() -> dict[str, Any]:
    return {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def scenario_configs(name: str, certs_dir: Path, robot: str, port: int) -> dict[str, dict[str, Any]]:
    """Zenoh configs of the processes of one scenario: ``router`` (optional), ``pinger``, ``ponger``."""
    ep_tcp, ep_tls = f"tcp/127.0.0.1:{port}", f"tls/127.0.0.1:{port}"
    if name == "tcp-peer":
        return {"pinger": {"mode": "peer", "listen": {"endpoints": [ep_tcp]}, "scouting": _no_scouting()},
                "ponger": {"mode": "peer", "connect": {"endpoints": [ep_tcp]}, "listen": {"endpoints": []},
                           "scouting": _no_scouting()}}
    if name == "tls-peer":
        pinger = zc.router_config([ep_tls], certs_dir, robot, [], acl=False)  # a TLS listener ...
        pinger["mode"] = "peer"  # ... in peer mode, presenting the router certificate
        ponger = zc.client_config("controller", [ep_tls], certs_dir)
        ponger["mode"] = "peer"
        return {"pinger": pinger, "ponger": ponger}
    if name == "tcp-router":
        client = {"mode": "client", "connect": {"endpoints": [ep_tcp]}, "scouting": _no_scouting()}
        return {"router": {"mode": "router", "listen": {"endpoints": [ep_tcp]}, "scouting": _no_scouting()},
                "pinger": client, "ponger": client}
    acl = name == "tls-router-acl"
    return {"router": zc.router_config([ep_tls], certs_dir, robot, ["robot", "controller"], acl=acl),
            "pinger": zc.client_config("robot", [ep_tls], certs_dir),
            "ponger": zc.client_config("controller", [ep_tls], certs_dir)}


def _module_cmd(role: str, config: Path, robot: str, *extra: str) -> list[str]:
    return [sys.executable, "-m", "anycontact.security.loopcheck", role, "--config", str(config), "--robot", robot,
            *extra]


@contextlib.contextmanager
def _background(cmd: list[str], ready: Path, log: Path, timeout_s: float = 15.0) -> Iterator[subprocess.Popen]:
    with open(log, "w") as out:
        proc = subprocess.Popen(cmd, cwd=child_cwd(), stdout=out, stderr=subprocess.STDOUT,
                                env=dict(os.environ))
    try:
        deadline = time.monotonic() + timeout_s
        while not ready.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"{cmd[3]} did not start: {log.read_text()[-1500:]}")
            time.sleep(0.05)
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def run_scenario(name: str, work: Path, certs_dir: Path, cycles: int, period_ms: float,
                 deadline_ms: float, rt_priority: int | None = None) -> dict[str, Any]:
    robot = f"bench-{os.getpid()}-{name}"
    rt = ("--rt-priority", str(rt_priority)) if rt_priority else ()
    configs = scenario_configs(name, certs_dir, robot, free_tcp_port())
    paths = {role: zc.write_json5(c, work / f"{name}-{role}.json5") for role, c in configs.items()}
    out = work / f"{name}-result.json"
    with contextlib.ExitStack() as stack:
        if "router" in paths:
            stack.enter_context(_background(
                _module_cmd("router", paths["router"], robot, "--ready-file", str(work / f"{name}-router.ready"), *rt),
                work / f"{name}-router.ready", work / f"{name}-router.log"))
        if name.endswith("-peer"):  # the listening side must be up before the other connects
            pinger = subprocess.Popen(_module_cmd("pinger", paths["pinger"], robot, "--cycles", str(cycles),
                                                  "--period-ms", str(period_ms), "--deadline-ms", str(deadline_ms),
                                                  "--out", str(out), *rt),
                                      cwd=child_cwd(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            time.sleep(1.0)
            stack.enter_context(_background(
                _module_cmd("ponger", paths["ponger"], robot, "--ready-file", str(work / f"{name}-ponger.ready"), *rt),
                work / f"{name}-ponger.ready", work / f"{name}-ponger.log"))
            try:
                _, err = pinger.communicate(timeout=cycles * period_ms / 1e3 + 60)
            finally:
                if pinger.poll() is None:
                    pinger.kill()
                    pinger.wait(5)
        else:
            stack.enter_context(_background(
                _module_cmd("ponger", paths["ponger"], robot, "--ready-file", str(work / f"{name}-ponger.ready"), *rt),
                work / f"{name}-ponger.ready", work / f"{name}-ponger.log"))
            proc = subprocess.run(_module_cmd("pinger", paths["pinger"], robot, "--cycles", str(cycles),
                                              "--period-ms", str(period_ms), "--deadline-ms", str(deadline_ms),
                                              "--out", str(out), *rt),
                                  cwd=child_cwd(), capture_output=True, text=True,
                                  timeout=cycles * period_ms / 1e3 + 60, check=False)
            err = proc.stderr
    if not out.exists():
        raise RuntimeError(f"{name}: pinger produced no result: {err!s:.1500}")
    return json.loads(out.read_text())


def main(argv: list[str]) -> int:
    parser = bench_parser("tls", __doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=4000, help="cycles per scenario (default 4000 = 20 s)")
    parser.add_argument("--period-ms", type=float, default=5.0, help="cycle period [ms]")
    parser.add_argument("--deadline-ms", type=float, default=4.0, help="deadline after the measurement [ms]")
    parser.add_argument("--scenarios", default=",".join(SCENARIOS), help="comma-separated scenarios to run")
    parser.add_argument("--rt-priority", type=int, default=40,
                        help="SCHED_FIFO priority of every process, as the systemd units set it (0: normal)")
    args = parser.parse_args(argv)
    names = [n for n in args.scenarios.split(",") if n]
    unknown = set(names) - set(SCENARIOS)
    if unknown:
        print(f"bench tls: unknown scenarios {sorted(unknown)}; known: {', '.join(SCENARIOS)}", file=sys.stderr)
        return 2
    results: dict[str, Any] = {}
    failed: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="bench-tls-") as tmp:
        work = Path(tmp)
        certs_dir = work / "certs"
        certs.init(certs_dir, IDENTITIES, days=1, ca_days=1)
        for name in names:
            try:
                results[name] = run_scenario(name, work, certs_dir, args.cycles, args.period_ms, args.deadline_ms,
                                             args.rt_priority)
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                print(f"{name:<15} FAILED: {exc!s:.300}", flush=True)
                failed[name] = str(exc)[:2000]
                continue
            r = results[name]
            print(f"{name:<15} p50 {r['rtt_p50_us']:7.0f} µs  p99 {r['rtt_p99_us']:7.0f}  p99.9 "
                  f"{r['rtt_p999_us']:7.0f}  max {r['rtt_max_us']:7.0f}  misses {r['misses']}/{r['cycles']}",
                  flush=True)
    if not results:
        print("bench tls: every scenario failed", file=sys.stderr)
        return 1
    base = results.get("tcp-peer") or next(iter(results.values()))
    report = {"benchmark": "tls", "unit": "microseconds, round trip state -> command", "period_ms": args.period_ms,
              "deadline_ms": args.deadline_ms, "cycles": args.cycles, "payload_bytes": 512,
              "rt_priority": args.rt_priority, "load_average": os.getloadavg(),
              "machine": os.uname().nodename, "cpus": os.cpu_count(), "results": results, "failed": failed,
              "p50_over_tcp_peer_us": {n: r["rtt_p50_us"] - base["rtt_p50_us"] for n, r in results.items()}}
    write_report(args.out, report)
    print(f"bench tls: wrote {args.out}")
    return 1 if failed else 0
