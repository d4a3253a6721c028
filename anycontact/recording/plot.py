"""``anycontact plot RUN``: the seed paper's figures and the timing histograms from a recording.

Figures (matplotlib Agg; ``--format png|pdf|svg``), time axis = robot (KRC) clock from the first
recorded estimate [s]. In every time plot the contact episodes the estimator detected are shaded
in the colour of their link and labelled ``link k``; where a contact was detected but the
estimator had no usable contact point (missing, stale or invalid: F̂ cannot be computed there)
a grey hatched band says "no contact point" and F̂ is left out (a gap, never a zero).

- ``contact_impedance`` — like the paper's Fig. 5/6: residual r [Nm] per joint (FRI names A1 … A6
  from the robot's parameter file) [top]; estimated contact force F̂ components x, y, z [N] (world
  frame, solid) against the true force F (dashed, when the recording has simulation ground truth)
  with the error F̂ − F shaded between them [centre]; contact position error e = x_d − x_c [mm]
  [bottom], x_d = x_c(t_c) the contact point's position when the contact was first detected (paper
  Sec. V), x_c(t) = FK(q(t)) of that same point of the link.
- ``contact_force`` — like Fig. 8/9: residual [top]; ‖F̂‖ against ‖F‖ with the error band [centre];
  contact point velocity ẋ_c = J_c(q) q̇ [m/s] components [bottom].
- ``force_estimate`` (ground truth only) — F̂ against F per component with the error band, and
  ‖F̂ − F‖ [N] with its median over the cycles F̂ was valid.
- ``timing_hops`` — histograms of every hop of the commanding cycles (CycleTiming stamps): robot
  in → state out, state → estimator, estimator compute, estimate → controller, controller compute,
  command → robot, robot send. ``timing_end_to_end`` — end-to-end latency of the commanding cycles
  (measurement received → command sent) with the robot's deadline marked and explained. Cycles in
  monitor mode (no command expected) are left out of both: they have no controller in them.

Colours x, y, z = red, green, blue, as in the paper's Fig. 4.
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from anycontact.common import messages as m
from anycontact.common import topics as tp
from anycontact.common.cli_help import parser as cli_parser
from anycontact.common.recording.mcap_log import LogContents, read_log
from anycontact.common.timing import HOP_LABELS
from anycontact.common.timing import HOPS as PIPELINE_HOPS

FORMATS = ("png", "pdf", "svg")
XYZ_COLORS = ("tab:red", "tab:green", "tab:blue")
TIME_AXIS_LABEL = "time [s] (robot clock, from the first estimate)"
LINK_COLORS = ("0.6", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:orange", "tab:blue")
NO_POINT_COLOR = "0.55"
#: (label, from-stamp, to-stamp) of the pipeline hops the timing figure shows
HOPS = tuple((HOP_LABELS[name], a, b) for name, a, b in PIPELINE_HOPS if name in HOP_LABELS)
#: detected cycles closer than this merge into one episode [s] (a dropout of the detector is not a new contact)
EPISODE_MERGE_S = 0.05


@dataclass
class RunData:
    """The series the figures need, as arrays (one row per message, file order)."""

    est_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # [s] KRC clock
    est_seq: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    r: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    F_hat: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    detected: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    force_valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    point_status: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    link: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    point_link: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    q: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    qd: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))
    gt_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gt_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # sum over contacts [N]
    gt_link: np.ndarray = field(default_factory=lambda: np.zeros(0, int))  # first contact's link, 0 = none
    timing: list[m.CycleTiming] = field(default_factory=list)
    robot: str = ""
    robot_params: str = "lwr4"
    complete: bool = False

    @property
    def has_truth(self) -> bool:
        return len(self.gt_t) > 1


def load_run(path: str | os.PathLike[str]) -> RunData:
    """Read the estimates, ground truth and timing of a recording (depth frames are skipped)."""
    dec_est = msgspec.json.Decoder(m.ContactEstimate)
    dec_gt = msgspec.json.Decoder(m.GroundTruth)
    dec_tim = msgspec.json.Decoder(m.CycleTiming)
    est: list[m.ContactEstimate] = []
    gts: list[m.GroundTruth] = []
    out = RunData()
    contents = LogContents()
    for rec in read_log(path, contents):
        stream = tp.stream_of(rec.topic)
        if stream == tp.ESTIMATE:
            est.append(dec_est.decode(rec.data))
        elif stream == tp.GROUND_TRUTH:
            gts.append(dec_gt.decode(rec.data))
        elif stream == tp.TIMING:
            out.timing.append(dec_tim.decode(rec.data))
        if not out.robot and rec.topic.count("/") == 3:
            out.robot = rec.topic.split("/")[1]
    out.complete = contents.complete
    out.robot_params = contents.metadata.get("run", {}).get("robot_params", "lwr4")
    if est:
        out.est_t = np.array([e.state.krc_time for e in est])
        out.est_seq = np.array([e.seq for e in est])
        out.r = np.array([e.r for e in est])
        out.F_hat = np.array([e.F_hat for e in est])
        out.detected = np.array([e.detected for e in est])
        out.force_valid = np.array([e.force_valid for e in est])
        out.point_status = np.array([e.point_status for e in est])
        out.link = np.array([e.link for e in est])
        out.point_link = np.array([e.point_link for e in est])
        out.q = np.array([e.state.q for e in est])
        out.qd = np.array([e.state.qd for e in est])
    if gts:
        gts.sort(key=lambda g: g.time)
        out.gt_t = np.array([g.time for g in gts])
        out.gt_force = np.array([np.sum([c.force_world for c in g.contacts], axis=0) if g.contacts else np.zeros(3)
                                 for g in gts])
        out.gt_link = np.array([g.contacts[0].link if g.contacts else 0 for g in gts])
    return out


def joint_names(data: RunData) -> list[str]:
    """The robot's joint names from its parameter file (FRI: A1, A2, E1, A3, A4, A5, A6)."""
    from anycontact.common.robot_params import load_robot_params

    try:
        return list(load_robot_params(data.robot_params).joint_names)
    except (FileNotFoundError, KeyError, ValueError):
        return [f"joint {j + 1}" for j in range(data.r.shape[1])]


def contact_kinematics(data: RunData) -> tuple[np.ndarray, np.ndarray]:
    """Contact position error e = x_d - x_c [m] and velocity ẋ_c [m/s] per estimate (NaN off contact).

    A contact episode starts when ``detected`` rises with a known link; the point (link, p_link)
    and x_d = x_c(t_c) are frozen then, and followed with the model until ``detected`` falls.
    """
    from anycontact.common.lwr_model import LwrModel
    from anycontact.common.robot_params import load_robot_params

    n = len(data.est_t)
    err = np.full((n, 3), np.nan)
    vel = np.full((n, 3), np.nan)
    if n == 0:
        return err, vel
    model = LwrModel(load_robot_params(data.robot_params))
    episode: tuple[int, np.ndarray, np.ndarray] | None = None  # (link, p_link, x_d)
    for i in range(n):
        if not data.detected[i] or data.link[i] == 0:
            episode = None
            continue
        model.update(data.q[i], data.qd[i])
        if episode is None or episode[0] != data.link[i]:
            p = data.point_link[i].copy()
            episode = (int(data.link[i]), p, model.point_world(int(data.link[i]), p).copy())
        link, p, x_d = episode
        x_c = model.point_world(link, p)
        err[i] = x_d - x_c
        vel[i] = model.point_jacobian(link, p) @ data.qd[i]
    return err, vel


@dataclass(frozen=True)
class Episode:
    """A detected contact: [start, end] [s on the plot's time axis] on ``link`` (0: link unknown)."""

    start: float
    end: float
    link: int


def contact_episodes(t: np.ndarray, detected: np.ndarray, link: np.ndarray,
                     merge_s: float = EPISODE_MERGE_S) -> list[Episode]:
    """Runs of detected cycles (gaps up to ``merge_s`` merged), each with its most frequent link."""
    idx = np.flatnonzero(detected)
    if not len(idx):
        return []
    out = []
    start = prev = idx[0]
    for i in [*idx[1:], None]:
        if i is None or t[i] - t[prev] > merge_s:
            links = link[start:prev + 1][detected[start:prev + 1]]
            known = links[links > 0]
            best = int(np.bincount(known).argmax()) if len(known) else 0
            out.append(Episode(float(t[start]), float(t[prev]), best))
            if i is not None:
                start = i
        if i is not None:
            prev = i
    return out


def _runs(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """[start, end] times of the runs of ``mask`` (a run of one sample spans half a period each side)."""
    if not mask.any():
        return []
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.005
    edges = np.flatnonzero(np.diff(np.r_[0, mask.astype(np.int8), 0]))
    return [(float(t[a]) - dt / 2, float(t[b - 1]) + dt / 2) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def no_point_mask(data: RunData) -> np.ndarray:
    """Cycles with a detected contact but no usable contact point (F̂ not computable there)."""
    return data.detected & ~data.force_valid & (data.point_status != m.POINT_OK)


def _time(data: RunData) -> np.ndarray:
    return data.est_t - data.est_t[0] if len(data.est_t) else data.est_t


def _note_if_no_contact(ax, episodes: list[Episode]) -> None:
    if not episodes:
        ax.text(0.5, 0.5, "no contact detected in this recording", transform=ax.transAxes, ha="center",
                va="center", fontsize=10, color="0.4", bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.85})


def _shade(ax, episodes: list[Episode], no_point: list[tuple[float, float]], label_top: bool = False) -> None:
    for e in episodes:
        ax.axvspan(e.start, e.end, color=LINK_COLORS[e.link % len(LINK_COLORS)], alpha=0.12, lw=0)
        if label_top:
            ax.annotate(f"link {e.link}" if e.link else "link ?", xy=((e.start + e.end) / 2, 1.0),
                        xycoords=("data", "axes fraction"), ha="center", va="bottom", fontsize=8,
                        color=LINK_COLORS[e.link % len(LINK_COLORS)])
    for a, b in no_point:
        ax.axvspan(a, b, facecolor=(0.5, 0.5, 0.5, 0.18), edgecolor=NO_POINT_COLOR, hatch="////", lw=0)


def _shade_all(axes, episodes: list[Episode], no_point: list[tuple[float, float]]) -> None:
    """:func:`_shade` on every axis of a figure, the link labels on the top one."""
    for i, ax in enumerate(axes):
        _shade(ax, episodes, no_point, label_top=i == 0)


def _legend_extra(ax, handles_labels: tuple[list, list], any_no_point: bool) -> None:
    from matplotlib.patches import Patch

    handles, labels = handles_labels
    if any_no_point:
        handles = [*handles, Patch(facecolor=(0.5, 0.5, 0.5, 0.18), edgecolor=NO_POINT_COLOR, hatch="////")]
        labels = [*labels, "contact, no usable\ncontact point: no F̂"]
    _outside_legend(ax, handles, labels)


def _outside_legend(ax, handles=None, labels=None, **kw) -> None:
    """A legend right of the axes (never over the data)."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    ax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0, **kw)


def _xyz_time_axis(ax, t: np.ndarray, y: np.ndarray, label: str, ylabel: str) -> None:
    """The figure's bottom axis: the x, y, z columns of ``y`` (n, 3) against ``t`` [s], legend
    entries ``label`` + x/y/z, the time label."""
    for k, c in enumerate(XYZ_COLORS):
        ax.plot(t, y[:, k], color=c, lw=0.9, label=f"{label}{'xyz'[k]}")
    ax.set_ylabel(ylabel)
    ax.set_xlabel(TIME_AXIS_LABEL)
    _outside_legend(ax)
    ax.grid(alpha=0.3)


def _residual_axis(ax, t: np.ndarray, r: np.ndarray, names: list[str]) -> None:
    for j in range(r.shape[1]):
        ax.plot(t, r[:, j], lw=0.8, label=names[j] if j < len(names) else f"joint {j + 1}")
    ax.set_ylabel("residual r [Nm]")
    _outside_legend(ax, title="joint", title_fontsize=7)
    ax.grid(alpha=0.3)


def true_force_at(data: RunData, t_krc: np.ndarray) -> np.ndarray | None:
    """The true force F [N] interpolated at the estimates' KRC times (None without ground truth)."""
    if not data.has_truth:
        return None
    return np.stack([np.interp(t_krc, data.gt_t, data.gt_force[:, k]) for k in range(3)], axis=1)


def shown_estimate(data: RunData) -> np.ndarray:
    """F̂ where the estimator marked it valid, NaN elsewhere (so the plot shows gaps, not zeros)."""
    F = data.F_hat.astype(float).copy()
    F[~data.force_valid] = np.nan
    return F


def force_error_stats(data: RunData) -> dict[str, float]:
    """Median / p95 ‖F̂ − F‖ [N] over the cycles F̂ was valid and a true contact existed; the share
    of the detected in-contact cycles with a valid F̂."""
    F = true_force_at(data, data.est_t)
    out: dict[str, float] = {"valid_share_of_detected": float(data.force_valid[data.detected].mean())
                             if data.detected.any() else float("nan")}
    if F is None:
        return out
    touching = np.linalg.norm(F, axis=1) > 0.5
    use = data.force_valid & touching
    if use.any():
        e = np.linalg.norm(data.F_hat[use] - F[use], axis=1)
        out.update(median_N=float(np.median(e)), p95_N=float(np.percentile(e, 95)), n=int(use.sum()))
    return out


def _save(fig, out: Path, name: str, fmt: str) -> Path:
    path = out / f"{name}.{fmt}"
    fig.savefig(path, dpi=110 if fmt == "png" else None, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def _force_axis(ax, t: np.ndarray, F_hat: np.ndarray, F_true: np.ndarray | None, components: range,
                ylabel: str) -> None:
    for k in components:
        c = XYZ_COLORS[k]
        ax.plot(t, F_hat[:, k], color=c, lw=0.9, label=f"F̂{'xyz'[k]}")
        if F_true is not None:
            ax.plot(t, F_true[:, k], color=c, lw=0.8, ls="--", alpha=0.8, label=f"F{'xyz'[k]} true")
            ax.fill_between(t, F_hat[:, k], F_true[:, k], where=np.isfinite(F_hat[:, k]), color=c, alpha=0.18,
                            lw=0, label=f"F̂{'xyz'[k]} − F{'xyz'[k]}")
    ax.axhline(0.0, color="k", lw=0.4)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)


def plot_contact_impedance(data: RunData, err: np.ndarray, out: Path, fmt: str = "png") -> Path:
    import matplotlib.pyplot as plt

    t = _time(data)
    episodes = contact_episodes(t, data.detected, data.link)
    no_point = _runs(t, no_point_mask(data))
    F_true = true_force_at(data, data.est_t)
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(11, 8.5))
    _residual_axis(axes[0], t, data.r, joint_names(data))
    _force_axis(axes[1], t, shown_estimate(data), F_true, range(3), "contact force F̂, F [N] (world)")
    _legend_extra(axes[1], axes[1].get_legend_handles_labels(), bool(no_point))
    _note_if_no_contact(axes[1], episodes)
    _note_if_no_contact(axes[2], episodes)
    _xyz_time_axis(axes[2], t, 1e3 * err, "e", "contact position error e [mm]")
    _shade_all(axes, episodes, no_point)
    stats = force_error_stats(data)
    note = (f"; median ‖F̂ − F‖ {stats['median_N']:.2f} N over {stats['n']} valid cycles" if "median_N" in stats
            else "")
    fig.suptitle(f"contact impedance view — {data.robot}{note}", fontsize=10)
    fig.tight_layout()
    return _save(fig, out, "contact_impedance", fmt)


def plot_contact_force(data: RunData, vel: np.ndarray, out: Path, fmt: str = "png") -> Path:
    import matplotlib.pyplot as plt

    t = _time(data)
    episodes = contact_episodes(t, data.detected, data.link)
    no_point = _runs(t, no_point_mask(data))
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(11, 8.5))
    _residual_axis(axes[0], t, data.r, joint_names(data))
    f_hat = np.linalg.norm(shown_estimate(data), axis=1)
    axes[1].plot(t, f_hat, color="k", lw=0.9, label="‖F̂‖")
    F_true = true_force_at(data, data.est_t)
    if F_true is not None:
        f_true = np.linalg.norm(F_true, axis=1)
        axes[1].plot(t, f_true, color="0.45", ls="--", lw=0.8, label="‖F‖ true")
        axes[1].fill_between(t, f_hat, f_true, where=np.isfinite(f_hat), color="tab:orange", alpha=0.3, lw=0,
                             label="‖F̂‖ − ‖F‖")
    axes[1].set_ylabel("‖contact force‖ [N]")
    axes[1].grid(alpha=0.3)
    _legend_extra(axes[1], axes[1].get_legend_handles_labels(), bool(no_point))
    _note_if_no_contact(axes[1], episodes)
    _note_if_no_contact(axes[2], episodes)
    _xyz_time_axis(axes[2], t, vel, "ẋc,", "contact point velocity ẋc [m/s]")
    _shade_all(axes, episodes, no_point)
    fig.suptitle(f"contact force view — {data.robot}", fontsize=10)
    fig.tight_layout()
    return _save(fig, out, "contact_force", fmt)


def plot_force_estimate(data: RunData, out: Path, fmt: str = "png") -> Path | None:
    """F̂ against the true F per component with the error band, and ‖F̂ − F‖ (ground truth only)."""
    import matplotlib.pyplot as plt

    F_true = true_force_at(data, data.est_t)
    if F_true is None:
        return None
    t = _time(data)
    episodes = contact_episodes(t, data.detected, data.link)
    no_point = _runs(t, no_point_mask(data))
    F_hat = shown_estimate(data)
    fig, axes = plt.subplots(4, 1, sharex=True, figsize=(11, 9))
    for k in range(3):
        _force_axis(axes[k], t, F_hat, F_true, range(k, k + 1), f"F{'xyz'[k]} [N]")
        _legend_extra(axes[k], axes[k].get_legend_handles_labels(), bool(no_point))
    e = np.linalg.norm(F_hat - F_true, axis=1)
    axes[3].plot(t, e, color="k", lw=0.8, label="‖F̂ − F‖")
    stats = force_error_stats(data)
    if "median_N" in stats:
        axes[3].axhline(stats["median_N"], color="tab:orange", ls=":", lw=1.0,
                        label=f"median {stats['median_N']:.2f} N (p95 {stats['p95_N']:.2f} N)")
    _note_if_no_contact(axes[3], episodes)
    axes[3].set_ylabel("force error ‖F̂ − F‖ [N]")
    axes[3].set_xlabel(TIME_AXIS_LABEL)
    axes[3].grid(alpha=0.3)
    _legend_extra(axes[3], axes[3].get_legend_handles_labels(), bool(no_point))
    _shade_all(axes, episodes, no_point)
    share = stats["valid_share_of_detected"]
    fig.suptitle(f"estimated F̂ against the true force F (world frame) — {data.robot}; F̂ valid on "
                 f"{100 * share:.0f} % of the detected in-contact cycles", fontsize=10)
    fig.tight_layout()
    return _save(fig, out, "force_estimate", fmt)


def commanding_cycles(timing: list[m.CycleTiming]) -> tuple[list[m.CycleTiming], bool]:
    """The cycles in which the robot expected a command (torque mode); (cycles, True) when the
    recording says so, else every cycle and False (recordings without the ``commanding`` flag)."""
    cmd = [c for c in timing if c.commanding]
    return (cmd, True) if cmd else (list(timing), False)


def hop_latencies_us(timing: list[m.CycleTiming]) -> dict[str, np.ndarray]:
    """Per-hop latency [µs] for every cycle where both stamps of the hop are set."""
    out: dict[str, np.ndarray] = {}
    for name, a, b in HOPS:
        v = np.array([(getattr(c.stamps, b) - getattr(c.stamps, a)) / 1e3 for c in timing
                      if getattr(c.stamps, a) and getattr(c.stamps, b)])
        if len(v):
            out[name] = v
    return out


def plot_timing(data: RunData, out: Path, fmt: str = "png") -> list[Path]:
    import matplotlib.pyplot as plt

    paths: list[Path] = []
    cycles, only_commanding = commanding_cycles(data.timing)
    which = "commanding cycles" if only_commanding else "all cycles (the recording does not mark commanding ones)"
    hops = hop_latencies_us(cycles)
    if hops:
        fig, axes = plt.subplots(len(hops), 1, figsize=(9, 1.95 * len(hops) + 1.0))
        axes = np.atleast_1d(axes)
        for ax, (name, v) in zip(axes, hops.items(), strict=True):
            ax.hist(v, bins=80, color="tab:blue", log=True)
            p50, p99 = np.percentile(v, [50, 99])
            ax.set_title(f"{name}: p50 {p50:.0f} µs, p99 {p99:.0f} µs, max {v.max():.0f} µs (n={len(v)})", fontsize=9)
            ax.set_ylabel("cycles")
            ax.set_xlabel("latency [µs]", fontsize=8, labelpad=1)
            ax.grid(alpha=0.3)
        fig.suptitle(f"per-hop latency, {which} — {data.robot}", fontsize=10)
        fig.tight_layout()
        paths.append(_save(fig, out, "timing_hops", fmt))
    if cycles:
        lat = np.array([c.latency / 1e3 for c in cycles if c.latency])
        deadline = max((c.deadline for c in cycles), default=0) / 1e3
        missed = sum(1 for c in cycles if not c.deadline_met)
        fallbacks = sum(1 for c in cycles if c.fallback)
        fig, ax = plt.subplots(figsize=(9, 4.2))
        if len(lat):
            top = max(float(lat.max()), deadline) * 1.02
            ax.hist(lat, bins=np.linspace(0.0, top, 150), color="tab:purple", log=True)
            p50, p99, p999 = np.percentile(lat, [50, 99, 99.9])
            stats = f"p50 {p50:.0f} µs, p99 {p99:.0f} µs, p99.9 {p999:.0f} µs, max {lat.max():.0f} µs"
        else:
            stats = "no latencies"
        if deadline:
            ax.axvline(deadline, color="r", ls="--", label=f"deadline {deadline:.0f} µs after the measurement:\n"
                       "a command arriving later is not used, the robot\nsends its damping fallback instead (a miss)")
            ax.legend(loc="upper left", fontsize=8)
        ax.set_title(f"end to end (FRI measurement in → command out), {which}: {stats}\n"
                     f"{len(cycles)} cycles over the whole recording, {missed} deadline misses "
                     f"({100 * missed / len(cycles):.2f} %), {fallbacks} fallbacks",
                     fontsize=9)
        ax.set_xlabel("latency after the measurement [µs]")
        ax.set_ylabel("cycles (log scale)")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        paths.append(_save(fig, out, "timing_end_to_end", fmt))
    return paths


def make_plots(path: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None,
               fmt: str = "png") -> list[Path]:
    """Every figure the recording supports; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {fmt!r}")
    path = Path(path)
    out = Path(out_dir) if out_dir else path.with_suffix("")
    out.mkdir(parents=True, exist_ok=True)
    data = load_run(path)
    paths: list[Path] = []
    if len(data.est_t):
        err, vel = contact_kinematics(data)
        paths.append(plot_contact_impedance(data, err, out, fmt))
        paths.append(plot_contact_force(data, vel, out, fmt))
        fe = plot_force_estimate(data, out, fmt)
        if fe is not None:
            paths.append(fe)
    paths += plot_timing(data, out, fmt)
    return paths


def main(argv: list[str]) -> int:
    p = cli_parser("anycontact plot", __doc__.split("\n")[0])
    p.add_argument("run", help="MCAP file written by the recorder")
    p.add_argument("--out", help="output directory (default: the file name without .mcap)")
    p.add_argument("--format", choices=FORMATS, default="png", help="figure file format (default: png)")
    a = p.parse_args(argv)
    if not Path(a.run).is_file():
        print(f"anycontact plot: no such file {a.run}", file=sys.stderr)
        return 2
    paths = make_plots(a.run, a.out, a.format)
    if not paths:
        print("anycontact plot: the recording has no estimates and no timing: nothing to plot", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
