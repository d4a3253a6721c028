"""Real-time helpers for the cycle-critical processes: CPU pinning, SCHED_FIFO, CPU wake-up
latency (PM QoS), GC tuning.

Everything is best effort: without privileges (CAP_SYS_NICE) SCHED_FIFO is refused, and the
function says so in its return value instead of raising; the caller logs it once at start.
"""

from __future__ import annotations

import collections
import gc
import os
import struct
import threading
import time
from collections.abc import Callable, Iterable


def pin_cpus(cpus: Iterable[int] | None) -> str:
    """Restrict this process to ``cpus`` (ignored ones that do not exist). Returns a report line."""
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


# --------------------------------------------------------------------------- pre-warming a hop

def check_wait(wait: str, prewarm_us: float, spin_us: float) -> None:
    """A service's ``wait`` / ``prewarm_us`` / ``spin_us`` keys (see :class:`HotWorker`): ValueError
    when the two times are set without ``wait = "hot"`` (they would silently do nothing)."""
    if wait != "hot" and (prewarm_us or spin_us):
        raise ValueError(f'prewarm_us ({prewarm_us:g}) and spin_us ({spin_us:g}) need wait = "hot" (wait is {wait!r})')


class HotWorker:
    """Runs a hop's step in its own thread that is awake and warm when the periodic input comes.

    Why: on the shared 2-core VM a step that follows a few milliseconds of sleep costs several times
    its back-to-back figure (the estimator's service path 30 -> 120-230 µs p50, ``anycontact bench
    estimator --idle-ms 4.5``): caches and branch predictors hold other work by then. A dry step
    on shadow objects just before, then a spin until the input, halves it in that bench
    (``--prewarm-us 450``: 86-120 µs p50). Inside the full profile it did not help (see the
    README's timing section): the other processes of the chain run between the dry run and the
    input. Hence an option (``wait = "hot"``), not the default.

    The subscriber's callback only :meth:`submit` s the decoded input (with its receive stamp);
    this thread handles every input in order. Between inputs it waits the way the profile chose:

    1. sleep (event wait: an input that comes earlier is handled at once) until ``lead_us``
       before the next input is due (the last input's arrival + one period);
    2. ``dry()``: the step on shadow objects (see :class:`Prewarmer`), so code and data are warm;
    3. spin (``os.sched_yield`` between polls: the GIL is free for the callback) until the input
       comes or ``spin_us`` past the due time;
    4. still nothing: block until the input comes (a late input is still handled, one thread
       wake-up later, exactly like the callback path) -- the spin is bounded, never a busy core.

    The dry run is ``dry()``: the hop's step on *shadow* objects (never the real ones, so a dry run
    changes no output), fed the last real input. It runs in this thread, so an input that arrives
    during it waits at most its length (``overlaps`` counts those); the lead must cover it. ``handle`` and ``dry``
    exceptions are counted (``errors``), never stop the thread. CPU: about ``lead_us + spin_us``
    per period (spinning at the process's priority) plus one dry step."""

    def __init__(self, handle: Callable[[object, int], None], period_s: float, lead_us: float, spin_us: float,
                 dry: Callable[[], None] | None = None, name: str = "hot-worker") -> None:
        if lead_us < 0 or spin_us < 0 or (lead_us + spin_us) * 1e-6 >= period_s:
            raise ValueError(f"{name}: lead {lead_us} µs + spin {spin_us} µs must be >= 0 and below the period "
                             f"{period_s * 1e6:g} µs")
        self._handle = handle
        self._dry = dry
        self._period_ns = round(period_s * 1e9)
        self._lead_ns = round(lead_us * 1e3)
        self._spin_ns = round(spin_us * 1e3)
        self._items: collections.deque[tuple[object, int]] = collections.deque()
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._last = 0
        self.handled = 0
        self.in_spin = 0  # inputs taken while spinning (the thread was awake and warm)
        self.overlaps = 0  # inputs that came during a dry run
        self.blocked = 0  # inputs that came after the spin window (taken from a blocking wait)
        self.dry_runs = 0
        self.errors = 0
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> HotWorker:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._ready.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)

    def submit(self, item: object, t_recv_ns: int) -> None:
        """From the subscriber's callback: hand over one input received at ``t_recv_ns``."""
        self._items.append((item, t_recv_ns))
        self._ready.set()

    def counters(self) -> dict[str, int]:
        return {"hot_handled": self.handled, "hot_in_spin": self.in_spin, "hot_overlaps": self.overlaps,
                "hot_blocked": self.blocked, "hot_dry_runs": self.dry_runs, "hot_errors": self.errors}

    def _drain(self) -> None:
        items = self._items
        while items:
            item, t = items.popleft()
            self._last = t
            try:
                self._handle(item, t)
            except Exception:
                self.errors += 1
            self.handled += 1

    def _loop(self) -> None:
        set_timer_slack(1000)
        ready, items, stop = self._ready, self._items, self._stop
        while not stop.is_set():
            if items:
                self._drain()
                continue
            ready.clear()  # every submit from here on sets it again
            if items:
                continue
            if not self._last:
                ready.wait(1.0)
                continue
            due = self._last + self._period_ns
            # 1. sleep until lead before the due time (an earlier input ends it)
            wake = due - self._lead_ns - time.monotonic_ns()
            if wake > 0 and ready.wait(wake / 1e9):
                continue
            # 2. the dry run
            if self._dry is not None and not items:
                try:
                    self._dry()
                    self.dry_runs += 1
                except Exception:
                    self.errors += 1
                if items:
                    self.overlaps += 1
                    continue
            # 3. bounded spin
            end = due + self._spin_ns
            while not items and time.monotonic_ns() < end and not stop.is_set():
                os.sched_yield()
            if items:
                self.in_spin += 1
                continue
            # 4. block until it comes
            while not items and not stop.is_set():
                ready.wait(1.0)
            if items:
                self.blocked += 1
