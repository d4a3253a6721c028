"""Test helper: a real profile started through the launcher, and a Zenoh peer to observe it.

``Stack`` runs ``python -m anycontact up <profile>`` as a subprocess with a unique robot name, its
own run directory and a free hub port (the launcher picks it and writes it into
``<run_dir>/profile.json``), then opens a peer session on that hub. Everything it starts is
stopped in :meth:`Stack.close` (SIGTERM to the launcher, then SIGKILL of anything left), and
:func:`processes_of` finds every process of the run by its unique run directory.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from repo import REPO_ROOT

from anycontact.common import fabric_auth
from anycontact.common import messages as m
from anycontact.common.profile import load_profile
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, peer_settings, services_alive
from anycontact.security.lab import processes_of


class Collector:
    """Thread-safe list of decoded messages of one stream."""

    def __init__(self, msg_type: type) -> None:
        self.dec = m.Decoder(msg_type)
        self.items: list[Any] = []
        self.lock = threading.Lock()

    def __call__(self, sample: Any) -> None:
        msg = self.dec.decode_sample(sample)
        if msg is not None:
            with self.lock:
                self.items.append(msg)

    def snapshot(self) -> list[Any]:
        with self.lock:
            return list(self.items)

    def clear(self) -> None:
        with self.lock:
            self.items.clear()


class Stack:
    def __init__(self, tmp: Path, profile: str = "sim-inproc", only: str = "robot,controller,monitor",
                 light: bool = True, extra_args: list[str] | None = None, pythonpath: list[str] | None = None) -> None:
        """``light``: the controller reads the robot state and runs the joint damping law, and the
        virtual human stays away (a damping-only arm pushed around drifts into a joint limit):
        the chain robot -> controller -> robot then measures the fabric, not the algorithms."""
        self.robot = f"t-{uuid.uuid4().hex[:10]}"
        self.run_dir = Path(tmp) / f"run-{self.robot}"
        self.topics = Topics(self.robot)
        self.log = open(Path(tmp) / f"launcher-{self.robot}.log", "wb")  # noqa: SIM115
        if light:
            prof = load_profile(profile)
            prof.services["controller"].config.update({"input": "state", "law": "joint_damping"})
            prof.services["controller"].after = ["robot"]
            prof.services["robot"].config.get("backend", {}).pop("scenario", None)
            if "sim_bridge" in prof.services:
                prof.services["sim_bridge"].config.pop("scenario", None)
            profile = str(prof.save_json(Path(tmp) / f"profile-{self.robot}.json"))
        cmd = [sys.executable, "-m", "anycontact", "up", profile, "--robot", self.robot,
               "--run-dir", str(self.run_dir), "--only", only, *(extra_args or [])]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([*(pythonpath or []), str(REPO_ROOT)]),
                   MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        self.proc = subprocess.Popen(cmd, cwd=str(REPO_ROOT), env=env, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        self.zs: ZenohSession | None = None
        self.timing = Collector(m.CycleTiming)
        self.commands = Collector(m.TorqueCommand)
        self.status: dict[str, m.ServiceStatus] = {}
        self._status_dec = m.Decoder(m.ServiceStatus)

    # ------------------------------------------------------------------ start / observe
    def wait_profile(self, timeout_s: float = 30.0) -> dict[str, Any]:
        path = self.run_dir / "profile.json"
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if path.exists():
                with contextlib.suppress(json.JSONDecodeError):
                    return json.loads(path.read_text())
            if self.proc.poll() is not None:
                raise RuntimeError(f"launcher exited with {self.proc.returncode}: {self.launcher_log()}")
            time.sleep(0.05)
        raise TimeoutError("launcher wrote no profile.json")

    def connect(self) -> ZenohSession:
        prof = self.wait_profile()
        # the launcher's run key: what this observer publishes on the control streams is authentic
        auth = fabric_auth.for_run_dir(self.run_dir) if prof["zenoh"].get("auth", "mac") == "mac" else None
        self.zs = ZenohSession(peer_settings(prof["zenoh"]["router"]), handle_signals=False, auth=auth)
        self.zs.open()
        self.zs.subscriber(self.topics.timing, self.timing)
        self.zs.subscriber(self.topics.command(), self.commands)
        self.zs.subscriber(self.topics.all_status, self._on_status)
        return self.zs

    def _on_status(self, sample: Any) -> None:
        st = self._status_dec.decode_sample(sample)
        if st is not None:
            self.status[st.name] = st

    def describe_miss(self, t: m.CycleTiming) -> str:
        """Where the time went in a missed cycle (the observer's copy of the command, if any)."""
        cmds = {c.seq: c for c in self.commands.snapshot()[-20000:]}
        c = cmds.get(t.seq)
        base = t.stamps.meas_recv
        if c is None:
            return f"seq {t.seq} {t.fallback_reason}: no command seen"
        cs = c.stamps
        return (f"seq {t.seq} {t.fallback_reason}: state_pub +{(t.stamps.state_pub - base) / 1e3:.0f} us, "
                f"ctrl_recv +{(cs.ctrl_recv - base) / 1e3:.0f} us, cmd_pub +{(cs.cmd_pub - base) / 1e3:.0f} us")

    def alive(self) -> list[str]:
        assert self.zs is not None
        return services_alive(self.zs, self.topics, timeout_s=1.0)

    def all_alive(self, names: list[str] | set[str], timeout_s: float = 5.0) -> bool:
        """True when every one of ``names`` answers the liveliness query within ``timeout_s``.

        One 1 s query is a snapshot: on the loaded CI host one returned only the launcher's token
        while the services it missed had just served 6 003 cycles (the replies came too late). A
        service that died stays absent through every retry, so this still fails for it."""
        end = time.monotonic() + timeout_s
        while True:
            if set(names) <= set(self.alive()):
                return True
            if time.monotonic() >= end:
                return False
            time.sleep(0.2)

    def wait_alive(self, names: list[str], timeout_s: float = 60.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if set(names) <= set(self.alive()):
                return
            if self.proc.poll() is not None:
                raise RuntimeError(f"launcher exited: {self.launcher_log()}")
            time.sleep(0.2)
        raise TimeoutError(f"not alive after {timeout_s} s: {set(names) - set(self.alive())}\n{self.launcher_log()}")

    def wait_commanding(self, timeout_s: float = 30.0) -> None:
        """Until the robot reports torque command mode without fallback."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            items = self.timing.snapshot()[-20:]
            if len(items) == 20 and all(t.commanding and not t.fallback for t in items):
                return
            time.sleep(0.1)
        raise TimeoutError(
            f"robot never reached torque command mode:\n{self.launcher_log()}\n{self.service_log('robot')}")

    def launcher_log(self) -> str:
        self.log.flush()
        with contextlib.suppress(OSError):
            return Path(self.log.name).read_text()[-4000:]
        return ""

    def service_log(self, name: str) -> str:
        with contextlib.suppress(OSError):
            return (self.run_dir / "logs" / f"{name}.log").read_text()[-4000:]
        return ""

    # ------------------------------------------------------------------ stop
    def stop_launcher(self, timeout_s: float = 30.0) -> int | None:
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                return None
        return self.proc.returncode

    def close(self) -> None:
        if self.zs is not None:
            self.zs.close()
        self.stop_launcher()
        for pid in processes_of(str(self.run_dir)):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait(5)
        self.log.close()


# the probes' common start: SCHED_FIFO 90 where permitted, and a SIGTERM that ends the loop
# (``stop``) so the probe prints what it saw; the script around it has imported os
_FIFO_AND_STOP_ON_TERM = r"""
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(90))
except OSError:
    pass
import signal
stop = False
def on_term(*_):
    global stop
    stop = True
signal.signal(signal.SIGTERM, on_term)
"""

# one sleeper per CPU: records every wake-up later than threshold_ns. argv: cpu, threshold_ns, period_ns
_PROBE = r"""
import os, sys, time
cpu, threshold_ns, period_ns = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
try:
    os.sched_setaffinity(0, {cpu})
except OSError:
    pass
""" + _FIFO_AND_STOP_ON_TERM.lstrip("\n") + r"""events = []
while not stop:
    t = time.monotonic_ns()
    time.sleep(period_ns / 1e9)
    late = time.monotonic_ns() - t - period_ns
    if late > threshold_ns:
        events.append((t, late))
print(" ".join(f"{a}:{b}" for a, b in events), flush=True)
"""

# loopback UDP ping-pong: catches network delivery stalls (softirq deferred to ksoftirqd, which is
# not real-time) that a sleeper does not see. argv: role (ping|echo), port, threshold_ns, period_ns
_NET_PROBE = r"""
import os, socket, sys, time
role, port, threshold_ns, period_ns = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
""" + _FIFO_AND_STOP_ON_TERM.lstrip("\n") + r"""s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(0.2)
events = []
if role == "echo":
    s.bind(("127.0.0.1", port))
    while not stop:
        try:
            data, addr = s.recvfrom(64)
        except (socket.timeout, InterruptedError):
            continue
        s.sendto(data, addr)
else:
    while not stop:
        t = time.monotonic_ns()
        s.sendto(t.to_bytes(8, "little"), ("127.0.0.1", port))
        try:
            data, _ = s.recvfrom(64)
        except (socket.timeout, InterruptedError):
            events.append((t, time.monotonic_ns() - t))
            continue
        rtt = time.monotonic_ns() - t
        if rtt > threshold_ns:
            events.append((t, rtt))
        time.sleep(period_ns / 1e9)
print(" ".join(f"{a}:{b}" for a, b in events), flush=True)
"""


class StallProbe:
    """Detects machine stalls (vCPU steal, kernel hiccups) that no software in this VM can avoid.

    One tiny SCHED_FIFO (if permitted) process per CPU sleeps ``period`` in a loop and records
    every wake-up later than ``threshold``; a loopback UDP ping-pong pair records every round trip
    above ``net_threshold`` (the fabric's messages cross the same kernel path). :meth:`stop`
    returns ``(start_ns, lateness_ns)`` events on the monotonic clock, so a test can tell a
    deadline miss the fabric caused from one the machine caused.
    """

    def __init__(self, threshold_s: float = 0.5e-3, period_s: float = 5e-4, net_threshold_s: float = 1.0e-3) -> None:
        cpus = sorted(os.sched_getaffinity(0))
        th, per = str(int(threshold_s * 1e9)), str(int(period_s * 1e9))
        self.procs = [
            subprocess.Popen([sys.executable, "-c", _PROBE, str(c), th, per], stdout=subprocess.PIPE, text=True)
            for c in cpus
        ]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tmp:
            tmp.bind(("127.0.0.1", 0))
            port = str(tmp.getsockname()[1])
        net_th = str(int(net_threshold_s * 1e9))
        self.procs += [
            subprocess.Popen([sys.executable, "-c", _NET_PROBE, role, port, net_th, "1000000"],
                             stdout=subprocess.PIPE, text=True)
            for role in ("echo", "ping")
        ]

    def stop(self) -> list[tuple[int, int]]:
        events: list[tuple[int, int]] = []
        for p in self.procs:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                out, _ = p.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                out, _ = p.communicate()
            for tok in (out or "").split():
                a, b = tok.split(":")
                events.append((int(a), int(b)))
        return sorted(events)


def explained_by_stall(t_ns: int, window_ns: int, events: list[tuple[int, int]], margin_ns: int = 2_000_000) -> bool:
    """True when a machine stall overlaps ``[t_ns, t_ns + window_ns]`` (± margin)."""
    lo, hi = t_ns - margin_ns, t_ns + window_ns + margin_ns
    return any(a <= hi and a + d >= lo for a, d in events)
