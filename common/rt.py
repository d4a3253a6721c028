"""Real-time helpers for the cycle-critical processes: CPU pinning, SCHED_FIFO, CPU wake-up
latency (PM QoS), GC tuning.

Everything is best effort: without privileges (CAP_SYS_NICE) SCHED_FIFO is refused, and the
function says so in its return value instead of raising; the caller logs it once at start.
"""

from __future__ import annotations

import gc
import os
import struct
import threading
from collections.abc import Iterable


def pin_cpus(cpus: Iterable[int] | None) -> str:
    """Restrict the calling thread to ``cpus`` (ignored ones that do not exist). Returns a report line.

    Linux's ``sched_setaffinity(0)`` acts on the calling thread, and threads it starts afterwards
    inherit the set: called before any thread exists it pins the process, called later (the
    container's main loop thread) that thread alone, the threads already running keep theirs."""
    if not cpus:
        return "cpu affinity: unchanged"
    have = os.sched_getaffinity(0)
    want = {int(c) for c in cpus} & have
    if not want:
        return f"cpu affinity: none of {sorted(set(cpus))} available (have {sorted(have)}), unchanged"
    try:
        os.sched_setaffinity(0, want)
    except OSError as exc:
        return f"cpu affinity: refused ({exc})"
    return f"cpu affinity: {sorted(want)}"


def set_fifo(priority: int | None) -> str:
    """Switch this process to SCHED_FIFO at ``priority`` (1..99) if permitted."""
    if not priority:
        return "scheduler: SCHED_OTHER (no rt_priority configured)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except (OSError, AttributeError) as exc:
        return f"scheduler: SCHED_FIFO {priority} refused ({exc}); running SCHED_OTHER"
    return f"scheduler: SCHED_FIFO {priority}"


def set_fifo_other_threads(priority: int) -> str:
    """SCHED_FIFO at ``priority`` for every thread of this process except the calling one.

    For a process that must stay SCHED_OTHER itself (the launcher: its children inherit the policy
    of the thread that forks them) but hosts latency-critical native threads (the Zenoh router's
    runtime, opened just before). Threads those threads create later inherit the priority."""
    me = threading.get_native_id()
    done, refused = 0, ""
    for tid in sorted(int(t) for t in os.listdir("/proc/self/task")):
        if tid == me:
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))
            done += 1
        except (OSError, AttributeError) as exc:
            refused = str(exc)
    if refused and not done:
        return f"scheduler: SCHED_FIFO {priority} for the router threads refused ({refused})"
    return f"scheduler: SCHED_FIFO {priority} for {done} router threads"


#: the PM QoS request of this process (the kernel drops it when the file is closed, e.g. at exit)
_PM_QOS_FD: int | None = None
PM_QOS_DEVICE = "/dev/cpu_dma_latency"


def request_cpu_latency(us: int | None) -> str:
    """Ask the kernel (PM QoS, ``/dev/cpu_dma_latency``) to keep every CPU's wake-up latency at
    most ``us`` microseconds while this process runs; ``None`` or negative = no request.

    A periodic loop sleeps most of its period; an idle CPU that halts (or enters a deep C-state)
    then takes long to wake for the next datagram. Measured on this 2-core VM (cpuidle driver
    ``haltpoll``, ``anycontact bench hop``): one Python UDP hop p50 126 -> 34 µs, one Zenoh hop
    p50 298 -> 142 µs; the 5 ms chain's end-to-end p50 1.84 -> 1.10 ms. The price: with 0 the idle
    CPUs poll instead of halting (they show busy to the hypervisor) while the process lives. The
    request is system-wide and ends with the process (no cleanup needed); needs root, refused
    gracefully otherwise."""
    global _PM_QOS_FD
    if us is None or us < 0:
        return "cpu wake-up latency: no request"
    try:
        fd = os.open(PM_QOS_DEVICE, os.O_WRONLY)
    except OSError as exc:
        return f"cpu wake-up latency: {PM_QOS_DEVICE} refused ({exc}); CPUs may sleep deeply between cycles"
    try:
        os.write(fd, struct.pack("i", int(us)))
    except OSError as exc:
        os.close(fd)
        return f"cpu wake-up latency: request refused ({exc})"
    if _PM_QOS_FD is not None:
        os.close(_PM_QOS_FD)
    _PM_QOS_FD = fd
    return f"cpu wake-up latency: <= {int(us)} us requested (PM QoS, held while this process runs)"


#: mlockall flags (Linux): current and future mappings, each page locked when first touched
_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4


def lock_memory() -> str:
    """Keep this process's memory in RAM (``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)``).

    A real-time loop must never wait for a page to come back from swap. ``MCL_ONFAULT`` locks each
    page when it is first touched instead of populating every mapping at once (the 8 MB stack of
    every Zenoh and numba thread would otherwise become resident): the hot path's pages are touched
    during warm-up, so they are locked before the first commanding cycle. Needs ``RLIMIT_MEMLOCK``
    (the systemd units set ``LimitMEMLOCK=infinity``) or root; refused gracefully otherwise."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT) != 0:
            err = ctypes.get_errno()
            return f"memory lock: mlockall refused ({os.strerror(err)}); pages may be swapped out"
    except (OSError, AttributeError) as exc:
        return f"memory lock: not available ({exc})"
    return "memory lock: mlockall (current and future pages, locked on first touch)"


def set_timer_slack(ns: int) -> str:
    """Set the calling thread's timer slack (``prctl(PR_SET_TIMERSLACK)``) to ``ns`` nanoseconds.

    Linux lets a sleeping thread wake up to its timer slack (default 50 µs) late so that wake-ups
    can be merged; a periodic loop that sleeps until a deadline wants it small (1 µs), which lets it
    sleep closer to the deadline instead of busy-waiting the last part. Best effort, never raises."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(29, ctypes.c_ulong(int(ns)), 0, 0, 0) != 0:  # PR_SET_TIMERSLACK
            return f"timer slack: refused (errno {ctypes.get_errno()})"
    except (OSError, AttributeError) as exc:
        return f"timer slack: not available ({exc})"
    return f"timer slack: {int(ns)} ns"


def quiet_gc() -> str:
    """Move everything allocated so far out of the collector's view.

    Call once after setup: collections then scan only objects made since, which keeps even a full
    collection short (the cycle's objects are freed by reference counting, few reach the GC).
    """
    gc.collect()
    gc.freeze()
    return "gc: everything allocated during setup frozen (collections scan only new objects)"


def apply(cpus: Iterable[int] | None = None, rt_priority: int | None = None) -> list[str]:
    return [pin_cpus(cpus), set_fifo(rt_priority), quiet_gc()]


# --------------------------------------------------------------------------- one thread
# (os.sched_* with pid 0 act on the calling thread on Linux: a backend's receive thread, say)

def save_thread_scheduling() -> tuple[object, object, object]:
    """The calling thread's (CPU set, policy, priority), for :func:`restore_thread_scheduling`."""
    try:
        return os.sched_getaffinity(0), os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    except (OSError, AttributeError):
        return None, None, None


def restore_thread_scheduling(saved: tuple[object, object, object]) -> None:
    """Undo :func:`apply_thread_realtime` (best effort, never raises)."""
    cpus, policy, priority = saved
    try:
        if policy is not None:
            os.sched_setscheduler(0, policy, os.sched_param(priority))  # type: ignore[arg-type]
        if cpus is not None:
            os.sched_setaffinity(0, cpus)  # type: ignore[arg-type]
    except (OSError, AttributeError, ValueError):
        pass


def apply_thread_realtime(cpu: int | None, priority: int | None) -> dict[str, object]:
    """Pin the calling thread to ``cpu`` and/or switch it to SCHED_FIFO ``priority``.

    Never raises: what could not be applied is reported in the returned dict (``errors``)."""
    status: dict[str, object] = {"cpu": None, "sched_fifo": None, "errors": []}
    errors: list[str] = status["errors"]  # type: ignore[assignment]
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {int(cpu)})
            status["cpu"] = int(cpu)
        except (OSError, ValueError, AttributeError) as exc:
            errors.append(f"affinity cpu {cpu}: {exc}")
    if priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
            status["sched_fifo"] = int(priority)
        except (OSError, ValueError, AttributeError) as exc:
            errors.append(f"SCHED_FIFO {priority}: {exc}")
    return status
