"""``anycontact bench perception_age``: how old the contact points the estimator uses are, in the demo.

Runs ``anycontact up <profile> --demo`` (default profile ``sim``, in a fresh run directory) — or
reads an existing recording with ``--recording`` — and from the recording's streams reports
(printed, and JSON in ``.bench/perception_age.json`` or ``--out``):

* ``point``: over the cycles where the estimator detected a contact and had a point (status ok or
  stale), the point's age (``ContactEstimate.point_age``: now − the depth frame's capture stamp)
  p50/p95 [ms] and the fraction refused as stale (older than the estimator's limit, 0.15 s);
* ``in_contact``: the demo's criterion, from the emulator's ground truth: over the cycles where the
  human really touches the robot, from the estimator's first detection in each contact episode
  on, the share whose contact point was valid and fresh (status ok); ``episodes`` and per
  episode the cycles counted (a contact the estimator never detected counts no cycles: it is
  listed with ``detected = false``);
* ``perception``: contact-location rate [Hz], capture → contact-published latency p50/p95/p99 [ms]
  (also split into the frames that carry a contact and the others), the interval between
  locations; ``depth``: depth-frame rate as recorded, capture → recorded latency;
  the camera's and perception's counters (frames, late renders, dropped frames);
* ``control``: end-to-end cycle latency p50/p99 [µs] and deadline misses while commanding — the
  chain the depth pipeline must never slow down;
* ``cpu`` (when it ran the demo): every service's share of one core [%] in the steady state, from
  its process CPU time (``/proc/<pid>/stat`` utime + stime, all threads) sampled once a second
  from ``--cpu-warmup`` seconds after the service appeared until its last sample before shutdown
  (start-up imports and compilation are left out).

The figures depend on the machine's load (printed with them): compare runs made back to back.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgspec
import numpy as np

from anycontact.bench import bench_parser, write_report
from anycontact.common import messages as m
from anycontact.common import topics as tp
from anycontact.common.recording.mcap_log import LogContents, read_log
from anycontact.common.recording.streams import depth_header


def _p(a: np.ndarray, q: float) -> float:
    return float(np.percentile(a, q)) if a.size else float("nan")


def analyse(path: str | os.PathLike[str]) -> dict:
    """The figures of one recording (see the module docstring)."""
    dec_est = msgspec.json.Decoder(m.ContactEstimate)
    dec_loc = msgspec.json.Decoder(m.ContactLocation)
    dec_tim = msgspec.json.Decoder(m.CycleTiming)
    dec_st = msgspec.json.Decoder(m.ServiceStatus)
    dec_gt = msgspec.json.Decoder(m.GroundTruth)
    det, age, status, loc, tim, meas, gt = [], [], [], [], [], [], []
    depth: dict[int, tuple[int, int]] = {}
    counters: dict[str, dict] = {}
    contents = LogContents()
    for rec in read_log(path, contents):
        s = tp.stream_of(rec.topic)
        if s == tp.ESTIMATE:
            e = dec_est.decode(rec.data)
            det.append(e.detected)
            age.append(e.point_age)
            status.append(e.point_status)
            meas.append(e.stamps.meas_recv)
        elif s == tp.GROUND_TRUTH:
            g = dec_gt.decode(rec.data)
            gt.append((g.stamp, bool(g.contacts)))
        elif s == tp.CONTACTS:
            c = dec_loc.decode(rec.data)
            loc.append((c.frame_stamp, c.pub_stamp, len(c.contacts)))
        elif s == tp.TIMING:
            t = dec_tim.decode(rec.data)
            tim.append((t.latency, t.commanding, t.deadline_met))
        elif s == tp.DEPTH:  # only the header fields (the image is most of the message)
            try:
                seq, stamp = depth_header(rec.data, rec.encoding)
            except (ValueError, KeyError, msgspec.DecodeError):
                continue
            depth[seq] = (stamp, rec.log_time_ns)
        elif s == tp.STATUS:
            counters[rec.topic.split("/")[2]] = dec_st.decode(rec.data).counters
    out: dict = {"recording": str(path)}
    det_a, age_a, st_a = np.array(det, bool), np.array(age), np.array(status)
    have = det_a & ((st_a == m.POINT_OK) | (st_a == m.POINT_STALE))
    a = age_a[have] * 1e3
    out["point"] = {
        "detected_cycles": int(det_a.sum()),
        "detected_with_point": int(have.sum()),
        "age_ms_p50": _p(a, 50),
        "age_ms_p95": _p(a, 95),
        "stale_fraction": float(np.mean(st_a[have] == m.POINT_STALE)) if have.any() else float("nan"),
    }
    if gt and meas:
        out["in_contact"] = _in_contact(np.array(meas, np.int64), det_a, st_a, gt)
    if len(loc) > 2:
        fs, pb, nc = np.array(loc, float).T
        lat, iv = (pb - fs) / 1e6, np.diff(pb) / 1e6
        with_contact = nc > 0
        out["perception"] = {
            "locations": len(loc),
            "contact_frames": int(with_contact.sum()),
            "rate_hz": float((len(pb) - 1) / ((pb[-1] - pb[0]) / 1e9)),
            "capture_to_contact_ms_p50": _p(lat, 50),
            "capture_to_contact_ms_p95": _p(lat, 95),
            "capture_to_contact_ms_p99": _p(lat, 99),
            # the frames that carry a contact (clustering, sphere fit, surface point) and the others
            "contact_frames_ms_p50": _p(lat[with_contact], 50),
            "contact_frames_ms_p95": _p(lat[with_contact], 95),
            "contact_frames_ms_p99": _p(lat[with_contact], 99),
            "empty_frames_ms_p50": _p(lat[~with_contact], 50),
            "empty_frames_ms_p95": _p(lat[~with_contact], 95),
            "empty_frames_ms_p99": _p(lat[~with_contact], 99),
            "interval_ms_p50": _p(iv, 50),
            "interval_ms_p95": _p(iv, 95),
            "counters": counters.get("perception", {}),
        }
    if len(depth) > 2:
        st, lg = np.array([depth[k] for k in sorted(depth)], float).T
        # log times are wall clock (arrival at the recorder), the stamps host monotonic
        lg -= float(contents.metadata.get("run", {}).get("wall_minus_monotonic_ns", 0))
        out["depth"] = {
            "frames": len(depth),
            "rate_hz": float((len(lg) - 1) / ((lg[-1] - lg[0]) / 1e9)),
            "capture_to_recorded_ms_p50": _p((lg - st) / 1e6, 50),
            "camera_counters": counters.get("camera", {}),
        }
    if tim:
        lat_us = np.array([t[0] for t in tim]) / 1e3
        cmd = np.array([t[1] for t in tim], bool)
        met = np.array([t[2] for t in tim], bool)
        out["control"] = {
            "cycles": len(tim),
            "commanding": int(cmd.sum()),
            "cycle_latency_us_p50": _p(lat_us, 50),
            "cycle_latency_us_p99": _p(lat_us, 99),
            "deadline_missed": int((cmd & ~met).sum()),
        }
    return out


def _in_contact(meas_ns: np.ndarray, detected: np.ndarray, status: np.ndarray, gt: list[tuple[int, bool]]) -> dict:
    """The ``in_contact`` figures: estimates matched to the latest ground truth stamped before their measurement."""
    g = np.array(sorted(gt), dtype=np.int64)
    k = np.searchsorted(g[:, 0], meas_ns, side="right") - 1
    touching = np.where(k >= 0, g[np.clip(k, 0, None), 1] > 0, False)
    episodes, counted, valid = [], 0, 0
    edges = np.flatnonzero(np.diff(np.r_[0, touching.astype(np.int8), 0]))
    for start, end in zip(edges[::2], edges[1::2], strict=True):
        hits = np.flatnonzero(detected[start:end])
        ep = {"cycles": int(end - start), "detected": bool(hits.size)}
        if hits.size:
            ok = status[start + hits[0] : end] == m.POINT_OK
            ep.update(after_detection=int(ok.size), valid_fresh=int(ok.sum()), detection_delay_cycles=int(hits[0]))
            counted, valid = counted + ok.size, valid + int(ok.sum())
        episodes.append(ep)
    return {"episodes": episodes, "cycles_after_detection": counted,
            "valid_fresh_share": valid / counted if counted else float("nan")}


_CLK_TCK = os.sysconf("SC_CLK_TCK")


def _parent(pid: int) -> int:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return -1


def _service_processes(launcher_pid: int) -> dict[int, str]:
    """pid → service name of the ``anycontact.services.run_service <name>`` children of ``launcher_pid``
    (other stacks on the same machine are left out)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit() or _parent(int(d)) != launcher_pid:
            continue
        try:
            argv = Path(f"/proc/{d}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"anycontact.services.run_service" in argv:
            i = argv.index(b"anycontact.services.run_service")
            if i + 1 < len(argv):
                out[int(d)] = argv[i + 1].decode()
    return out


def _cpu_seconds(pid: int) -> float | None:
    """utime + stime of a process (all its threads) [s], None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _CLK_TCK  # fields 14, 15 of proc(5)


class CpuSampler:
    """Samples every service process's CPU time once a second while a demo runs (see the docstring)."""

    def __init__(self, warmup_s: float = 5.0, period_s: float = 1.0) -> None:
        self.warmup_s, self.period_s = warmup_s, period_s
        self.samples: dict[tuple[int, str], list[tuple[float, float]]] = {}

    def poll(self, launcher_pid: int) -> None:
        now = time.monotonic()
        for pid, name in _service_processes(launcher_pid).items():
            cpu = _cpu_seconds(pid)
            if cpu is not None:
                self.samples.setdefault((pid, name), []).append((now, cpu))

    def run(self, proc: subprocess.Popen, stop_after_s: float) -> None:
        """Poll until ``proc`` exits or ``stop_after_s`` passed (the demo's own end comes first)."""
        t_end = time.monotonic() + stop_after_s
        while proc.poll() is None and time.monotonic() < t_end:
            self.poll(proc.pid)
            time.sleep(self.period_s)

    def shares(self, shutdown_margin_s: float = 2.0) -> dict[str, dict[str, float]]:
        """Per service: steady-state share of one core [%], the window it covers [s], CPU seconds."""
        out = {}
        for (pid, name), s in self.samples.items():
            t0 = s[0][0] + self.warmup_s
            window = [x for x in s if x[0] >= t0]
            if len(window) > 2:  # leave the last samples out: shutdown work is not steady state
                window = window[: max(2, len(window) - int(shutdown_margin_s / self.period_s))]
            if len(window) < 2 or window[-1][0] - window[0][0] <= 0:
                continue
            dt, dc = window[-1][0] - window[0][0], window[-1][1] - window[0][1]
            key = name if name not in out else f"{name}[{pid}]"  # a restarted service: one row per process
            out[key] = {"core_pct": 100.0 * dc / dt, "window_s": dt, "cpu_s": dc, "total_cpu_s": s[-1][1]}
        return dict(sorted(out.items()))


def _run_demo(profile: str, seconds: float, sampler: CpuSampler | None = None) -> Path:
    run_dir = Path(tempfile.mkdtemp(prefix="perception_age_"))
    cmd = [sys.executable, "-m", "anycontact.cli", "up", profile, "--demo", "--seconds", str(seconds),
           "--run-dir", str(run_dir), "--quiet"]
    with subprocess.Popen(cmd) as proc:
        if sampler is not None:
            sampler.run(proc, seconds + 240)
        try:
            proc.wait(timeout=seconds + 240)
        except subprocess.TimeoutExpired:
            proc.terminate()
            proc.wait(timeout=30)
    recs = sorted(run_dir.rglob("*.mcap"), key=lambda p: p.stat().st_mtime)
    if not recs:
        raise RuntimeError(f"the demo wrote no recording under {run_dir}")
    return recs[-1]


def main(argv: list[str]) -> int:
    ap = bench_parser("perception_age", __doc__.splitlines()[0])
    ap.add_argument("--recording", default="", help="analyse this recording instead of running the demo")
    ap.add_argument("--profile", default="sim", help="the profile whose stack is measured")
    ap.add_argument("--seconds", type=float, default=20.0, help="measured seconds after the barrier")
    ap.add_argument("--cpu-warmup", type=float, default=5.0,
                    help="[s] after a service appeared, left out of its CPU share")
    args = ap.parse_args(argv)
    from anycontact.bench._host import describe, line

    host = describe(with_floor=False)
    load0 = os.getloadavg()
    sampler = None if args.recording else CpuSampler(args.cpu_warmup)
    path = Path(args.recording) if args.recording else _run_demo(args.profile, args.seconds, sampler)
    res = {"benchmark": "perception_age", "host": host, "loadavg_before": load0, "loadavg_after": os.getloadavg(),
           **analyse(path)}
    if sampler is not None:
        res["cpu"] = sampler.shares()
    pt = res["point"]
    print(line(host))
    print(f"recording {path} (load average {load0[0]:.1f} before, {res['loadavg_after'][0]:.1f} after)")
    print(f"contact point age over {pt['detected_with_point']} detected cycles with a point: p50 "
          f"{pt['age_ms_p50']:.0f} ms, p95 {pt['age_ms_p95']:.0f} ms; refused as stale "
          f"{100 * pt['stale_fraction']:.0f} %")
    if "in_contact" in res:
        ic = res["in_contact"]
        n_det = sum(e["detected"] for e in ic["episodes"])
        print(f"in contact (ground truth), after detection: {100 * ic['valid_fresh_share']:.1f} % of "
              f"{ic['cycles_after_detection']} cycles with a valid, fresh point ({len(ic['episodes'])} contact "
              f"episodes, {n_det} detected)")
    if "perception" in res:
        pe = res["perception"]
        print(f"perception: {pe['rate_hz']:.1f} locations/s, capture -> contact p50 "
              f"{pe['capture_to_contact_ms_p50']:.2f} ms p95 {pe['capture_to_contact_ms_p95']:.2f} ms "
              f"p99 {pe['capture_to_contact_ms_p99']:.2f} ms; {pe['contact_frames']} frames with a contact: "
              f"p50 {pe['contact_frames_ms_p50']:.2f} ms p95 {pe['contact_frames_ms_p95']:.2f} ms "
              f"p99 {pe['contact_frames_ms_p99']:.2f} ms; without: p50 {pe['empty_frames_ms_p50']:.2f} ms "
              f"p99 {pe['empty_frames_ms_p99']:.2f} ms; counters {pe['counters']}")
    if "depth" in res:
        d = res["depth"]
        print(f"depth: {d['rate_hz']:.1f} frames/s recorded, capture -> recorded p50 "
              f"{d['capture_to_recorded_ms_p50']:.1f} ms; camera counters {d['camera_counters']}")
    if "control" in res:
        c = res["control"]
        print(f"control: cycle latency p50 {c['cycle_latency_us_p50']:.0f} us p99 {c['cycle_latency_us_p99']:.0f} us, "
              f"{c['deadline_missed']} deadline misses in {c['commanding']} commanding cycles")
    if res.get("cpu"):
        print("CPU share of one core per service (steady state, process CPU time): " + ", ".join(
            f"{k} {v['core_pct']:.1f} %" for k, v in res["cpu"].items()))
    out = write_report(args.out, res)
    print(f"wrote {out}")
    return 0
