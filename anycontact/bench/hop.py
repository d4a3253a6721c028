"""``anycontact bench hop``: the floor of one Python-to-Python hop on this machine.

The control chain crosses three process boundaries per cycle (robot -> estimator -> controller
-> robot), so what one hop costs bounds what the chain can reach, whatever the services compute.
Two processes play ping-pong at the control period (default 5 ms): the "ping" side sends a
512-byte message (a robot state's size) and waits for the echo; one-way = round trip / 2.
Transports, each in turn, both processes SCHED_FIFO (``--rt-priority``) and holding a PM QoS
CPU wake-up latency request (``--cpu-latency-us``, as the fabric's real-time services do; -1 =
none, to see what deep CPU idle states cost) when permitted:

- ``udp``            raw UDP sockets between the two Python processes (the OS + interpreter floor);
- ``zenoh``          the fabric's control QoS (peer-to-peer TCP on loopback, REAL_TIME, express,
                     DROP; :mod:`anycontact.common.zenoh_session` settings), each callback handed by
                     Zenoh's receiving thread to a zenoh-python thread (as the services' are);
- ``zenoh-direct``   the same, each callback run in Zenoh's receiving thread itself (no faster between
                     processes on this host, so the services do not; in-process they do, below);
- ``zenoh-lowlatency`` the same with Zenoh's low-latency unicast transport (QoS off). Not used by
                     the fabric: without QoS the 600 kB depth frames would share the control
                     streams' priority, and that transport does not fragment large messages;
- ``zenoh-recv``     how the far end waits: a Python thread of its own blocked in the subscriber's
                     FIFO channel (``recv``) instead of Zenoh's thread running a callback;
- ``zenoh-spin``     the far end busy-polls the channel (``try_recv`` in a loop): the wake-up of an
                     idle vCPU never happens, at the price of a whole core;
- ``zenoh-local``    both ends in one process and one session (the composed deployment's
                     in-process delivery: no TCP, a zenoh-python thread runs the callback);
- ``zenoh-local-direct`` the same with direct callbacks: the echo runs inside the ping's ``put``,
                     the answer's callback inside the echo's (the composed chain after the state,
                     ``[zenoh] control_callbacks = "direct"``).

``--rounds N`` splits each transport's time into N turns, the transports taking turns, so a phase
of a slower host (on this shared VM the speed of a fixed workload varies up to 2x over seconds)
falls on all of them alike.

Each transport also reports the far end's CPU use (share of one core over the run) and the host's
cpuidle driver (``none``: the vCPU halts in the hypervisor and a PM QoS request changes nothing).

Prints percentiles of the one-way latency [µs] and writes ``.bench/hop.json`` (or ``--out``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from anycontact.bench import add_rt_priority, bench_parser, write_report
from anycontact.common import rt
from anycontact.common.paths import child_cwd
from anycontact.common.timing import exact_stats_us
from anycontact.launcher.supervisor import free_tcp_port, free_udp_port

TRANSPORTS = ("udp", "zenoh", "zenoh-direct", "zenoh-lowlatency", "zenoh-recv", "zenoh-spin", "zenoh-local",
              "zenoh-local-direct")
#: transports whose callbacks run in Zenoh's receiving thread (ZenohSession.subscriber direct=True)
DIRECT = ("zenoh-direct", "zenoh-local-direct")
#: transports with both ends in one process
LOCAL = ("zenoh-local", "zenoh-local-direct")
PAYLOAD_BYTES = 512
LOWLATENCY = {"transport/unicast/lowlatency": True, "transport/unicast/qos/enabled": False}


# --------------------------------------------------------------------------- the two roles

def cpuidle_driver() -> str:
    """The kernel's cpuidle driver ('none': idle vCPUs halt in the hypervisor, PM QoS has no effect)."""
    try:
        return Path("/sys/devices/system/cpu/cpuidle/current_driver").read_text().strip()
    except OSError:
        return "unknown"


def _zenoh_session(transport: str, listen: str, connect: str | None):
    from anycontact.common.zenoh_session import ZenohSession, ZenohSettings

    settings = ZenohSettings(mode="peer", listen=[listen], connect=[connect] if connect else [],
                             extra=dict(LOWLATENCY) if transport == "zenoh-lowlatency" else {})
    return ZenohSession(settings, handle_signals=False).open()


def _echo(transport: str, port: int, seconds: float) -> int:
    """The far end: send back every message at once (from the receiving thread); prints its CPU
    time at the end (JSON line ``{"cpu_s": ...}``)."""
    end = time.monotonic() + seconds
    try:
        return _echo_until(transport, port, end)
    finally:
        print(json.dumps({"cpu_s": time.process_time(), "seconds": seconds}), flush=True)


def _echo_until(transport: str, port: int, end: float) -> int:
    if transport == "udp":
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port + 1))
            s.settimeout(0.5)
            while time.monotonic() < end:
                with contextlib.suppress(TimeoutError):
                    data, _ = s.recvfrom(4096)
                    s.sendto(data, ("127.0.0.1", port))
        return 0
    from anycontact.common.zenoh_session import QOS_CONTROL

    zs = _zenoh_session(transport, "tcp/127.0.0.1:0", f"tcp/127.0.0.1:{port}")
    try:
        pub = zs.publisher("anycontact/bench-hop/pong/state", QOS_CONTROL)
        key = "anycontact/bench-hop/ping/state"
        if transport in ("zenoh-recv", "zenoh-spin"):
            sub = zs.session.declare_subscriber(key)  # FIFO channel: this process's thread waits
            spin = transport == "zenoh-spin"

            def serve() -> None:
                with contextlib.suppress(Exception):  # the session closes under it at the end
                    while time.monotonic() < end:
                        sample = sub.try_recv() if spin else sub.recv()
                        if sample is not None:
                            pub.put(sample.payload.to_bytes())

            threading.Thread(target=serve, name="echo", daemon=True).start()
        else:
            zs.subscriber(key, lambda s: pub.put(s.payload.to_bytes()), direct=transport in DIRECT)
        while time.monotonic() < end:
            time.sleep(0.1)
    finally:
        zs.close()
    return 0


def _ping(transport: str, port: int, cycles: int, period_s: float) -> list[int]:
    """The near end: one message per period, wait up to the period for its echo; RTTs [ns]."""
    payload = bytes(PAYLOAD_BYTES)
    rtts: list[int] = []
    if transport == "udp":
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", port))
            s.settimeout(period_s)
            time.sleep(0.5)
            for _ in range(cycles):
                t0 = time.perf_counter_ns()
                s.sendto(payload, ("127.0.0.1", port + 1))
                with contextlib.suppress(TimeoutError):
                    s.recvfrom(4096)
                    rtts.append(time.perf_counter_ns() - t0)
                time.sleep(max(0.0, period_s - (time.perf_counter_ns() - t0) * 1e-9))
        return rtts
    from anycontact.common.zenoh_session import QOS_CONTROL

    zs = _zenoh_session(transport, f"tcp/127.0.0.1:{port}", None)
    got = threading.Event()
    stamp = [0]

    def on_pong(_sample: Any) -> None:
        stamp[0] = time.perf_counter_ns()
        got.set()

    try:
        pub = zs.publisher("anycontact/bench-hop/ping/state", QOS_CONTROL)
        direct = transport in DIRECT
        zs.subscriber("anycontact/bench-hop/pong/state", on_pong, direct=direct)
        if transport in LOCAL:  # the echo in this process and session (composed delivery)
            echo_pub = zs.publisher("anycontact/bench-hop/pong/state", QOS_CONTROL)
            zs.subscriber("anycontact/bench-hop/ping/state", lambda s: echo_pub.put(s.payload.to_bytes()),
                          direct=direct)
        time.sleep(2.0)  # the echo side connects and declares
        for _ in range(cycles):
            got.clear()
            t0 = time.perf_counter_ns()
            pub.put(payload)
            if got.wait(period_s):
                rtts.append(stamp[0] - t0)
            time.sleep(max(0.0, period_s - (time.perf_counter_ns() - t0) * 1e-9))
    finally:
        zs.close()
    return rtts


def _role_main(argv: list[str]) -> int:
    """``python -m anycontact.bench.hop --role echo|ping ...`` (the measuring processes)."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", choices=("echo", "ping"), required=True)
    ap.add_argument("--transport", choices=TRANSPORTS, required=True)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--cycles", type=int, default=4000)
    ap.add_argument("--period", type=float, default=0.005)
    ap.add_argument("--rt-priority", type=int, default=70)
    ap.add_argument("--cpu-latency-us", type=int, default=0)
    a = ap.parse_args(argv)
    sched = rt.set_fifo(a.rt_priority) + "; " + rt.request_cpu_latency(a.cpu_latency_us)
    if a.role == "echo":
        return _echo(a.transport, a.port, a.cycles * a.period + 8.0)
    rtts = _ping(a.transport, a.port, a.cycles, a.period)
    print(json.dumps({"scheduler": sched, "rtt_ns": rtts}))
    return 0


# --------------------------------------------------------------------------- driver

def run_transport(transport: str, cycles: int, period_s: float, rt_priority: int,
                  cpu_latency_us: int = 0) -> dict[str, Any]:
    """One turn of ``transport``: its figures (see :func:`summarise`) and the raw ``rtt_ns``."""
    port = free_udp_port() if transport == "udp" else free_tcp_port()
    base = [sys.executable, "-m", "anycontact.bench.hop", "--transport", transport, "--port", str(port),
            "--cycles", str(cycles), "--period", str(period_s), "--rt-priority", str(rt_priority),
            "--cpu-latency-us", str(cpu_latency_us)]
    env = dict(os.environ)
    ping_first = transport != "udp"  # the zenoh ping side listens, the echo side connects to it
    procs: list[subprocess.Popen] = []
    echo_cpu = None
    try:
        first, second = (["--role", "ping"], ["--role", "echo"]) if ping_first else (["--role", "echo"],
                                                                                     ["--role", "ping"])
        procs.append(subprocess.Popen(base + first, cwd=child_cwd(), env=env, stdout=subprocess.PIPE, text=True))
        if transport not in LOCAL:
            time.sleep(0.5)
            procs.append(subprocess.Popen(base + second, cwd=child_cwd(), env=env, stdout=subprocess.PIPE,
                                          text=True))
        ping = procs[0] if ping_first else procs[1]
        out, _ = ping.communicate(timeout=cycles * period_s + 60)
        if ping.returncode != 0:
            raise RuntimeError(f"{transport}: ping side failed ({ping.returncode})")
        echo = [p for p in procs if p is not ping]
        if echo:
            eout, _ = echo[0].communicate(timeout=30)
            with contextlib.suppress(ValueError, IndexError):
                e = json.loads(eout.strip().splitlines()[-1])
                echo_cpu = e["cpu_s"] / e["seconds"]
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(15)
            if p.poll() is None:
                p.kill()
                p.wait(5)
    res = json.loads(out.strip().splitlines()[-1])
    return summarise([res["rtt_ns"]], cycles, res["scheduler"], [echo_cpu] if echo_cpu is not None else [])


def summarise(turns: list[list[int]], sent: int, scheduler: str, echo_cpu: list[float]) -> dict[str, Any]:
    """The figures of one transport over its turns: one-way latency = RTT / 2 [µs], the pings not
    echoed within the period, the far end's mean share of a core (None: same process)."""
    rtts = [r for turn in turns for r in turn]
    one_way = exact_stats_us([r // 2 for r in rtts])
    return {
        "scheduler": scheduler,
        "sent": sent,
        "turns": len(turns),
        "echoed_in_period": len(rtts),
        "lost_or_late": sent - len(rtts),
        "one_way_us": one_way,
        "rtt_us_p50": float(np.percentile(rtts, 50)) / 1e3 if rtts else None,
        "echo_cpu_share": float(np.mean(echo_cpu)) if echo_cpu else None,
        "rtt_ns": rtts,
    }


def main(argv: list[str]) -> int:
    ap = bench_parser("hop", __doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="ping-pong time per transport (default 20)")
    ap.add_argument("--period", type=float, default=0.005, help="ping period [s] (default 0.005)")
    ap.add_argument("--transports", default=",".join(TRANSPORTS), help="comma-separated (default: %(default)s)")
    add_rt_priority(ap, 70, help="SCHED_FIFO priority of both ends (0 = off)")
    ap.add_argument("--cpu-latency-us", type=int, default=0,
                    help="PM QoS CPU wake-up latency both ends request [us] (-1 = none)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="turns per transport, the transports alternating (default 1: one after the other)")
    args = ap.parse_args(argv)
    rounds = max(1, args.rounds)
    cycles = max(100, round(args.seconds / args.period / rounds))
    results: dict[str, Any] = {"period_s": args.period, "cycles": cycles, "payload_bytes": PAYLOAD_BYTES,
                               "cpu_latency_us": args.cpu_latency_us, "cpuidle_driver": cpuidle_driver(),
                               "host_cpus": os.cpu_count(), "load_avg_start": os.getloadavg(), "transports": {}}
    print(f"one-way latency of one Python-to-Python hop, {rounds} x {cycles} pings at {args.period * 1e3:g} ms "
          f"({PAYLOAD_BYTES} B), microseconds; cpuidle driver: {results['cpuidle_driver']}")
    transports = [t for t in args.transports.split(",") if t]
    for transport in transports:
        if transport not in TRANSPORTS:
            raise SystemExit(f"unknown transport {transport!r}; known: {', '.join(TRANSPORTS)}")
    turns: dict[str, list[dict[str, Any]]] = {t: [] for t in transports}
    failed: dict[str, str] = {}
    for _ in range(rounds):
        for transport in transports:
            if transport in failed:
                continue
            try:
                turns[transport].append(run_transport(transport, cycles, args.period, args.rt_priority,
                                                      args.cpu_latency_us))
            except Exception as exc:
                failed[transport] = f"{type(exc).__name__}: {exc}"[:300]
    for transport in transports:
        if transport in failed:
            results["transports"][transport] = {"error": failed[transport]}
            print(f"{transport:<18} FAILED: {failed[transport]}")
            continue
        done = turns[transport]
        r = summarise([t["rtt_ns"] for t in done], cycles * len(done), done[0]["scheduler"],
                      [t["echo_cpu_share"] for t in done if t["echo_cpu_share"] is not None])
        r.pop("rtt_ns")
        s = r["one_way_us"]
        share = r["echo_cpu_share"]
        cpu = f"{100 * share:5.1f} % of a core" if share is not None else "(same process)"
        print(f"{transport:<18} p50 {s['p50']:7.1f}  p99 {s['p99']:7.1f}  p99.9 {s['p99.9']:7.1f}  "
              f"max {s['max']:8.1f}  lost/late {r['lost_or_late']}  far end {cpu}  ({r['scheduler']})")
        results["transports"][transport] = r
    results["load_avg_end"] = os.getloadavg()
    out = write_report(args.out, results)
    print(f"[bench hop] wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(_role_main(sys.argv[1:]))
