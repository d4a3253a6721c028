"""The estimator in motion against the emulator's ground truth (issue 20): cases, runs, figures.

One lock-step :class:`~anycontact.hal.sim.emulator.LwrEmulator` run is recorded once
(:func:`record`: what the robot service would publish — quantised positions, measured joint
torques, its 40 Hz q̇ — and the truth: q̇, τ_ext = Σ J_cᵀF, the contact link, point and force) and
replayed through any number of :class:`~anycontact.common.estimation.estimator.ContactEstimator`
configurations (:func:`replay`, the true contact point every 6 cycles = a 30 Hz camera), so every
configuration sees exactly the same inputs. The arm is moved in position command mode (strategy
10, the KRC's stiff joint position control) or held in monitor mode; the human is a scenario of
force-profile pushes built here.

Cases (generated from a seed, not read from files), one family per item of the issue:

* :func:`free_motion_case` — no contact; a (1 − cos) profile on every joint together up to a peak
  velocity (each joint moving away from its nearer limit, the frequency raised until the travel
  fits within ±(limit − 10°)), link masses of the physics ±5 % off the model (random signs);
* :func:`step_case` — 3 N steps (5 ms ramp) on links 4-7 at rest or while moving, for the delay
  (in the table with link masses ±5 % off, as the free motions);
* :func:`push_case` — 8-25 N pushes on links 4-7 while the arm moves (or at rest), random world
  directions and points on the link's capsules (``s`` along the capsule, also close to a joint
  axis), each accepted only if :func:`anycontact.hal.sim.human.check_contact` passes at the pose
  where it starts (the hand touches that link alone, presses into it, the approach is clear).

Figures (:func:`free_motion_figures`, :func:`step_delays`, :func:`push_errors`):
false-detection rate and the largest decision ratio; detection delay; per-sample
|F̂ − F_obs| in the hold window, F_obs = the true force projected on the directions the estimate
reports observable (cycles without a valid F̂ count with F̂ = 0). Units N, m, s, rad.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from anycontact.common.estimation.contact_force import ForceConfig
from anycontact.common.estimation.detection import DetectionConfig
from anycontact.common.estimation.estimator import ContactEstimator, ContactPoint, EstimatorConfig
from anycontact.common.estimation.velocity import VelocityFilter
from anycontact.common.robot_params import RobotParams

PERIOD = 0.005
PERCEPTION_EVERY = 6  # cycles between contact-point reports (30 Hz)
NEAR_AXIS_S = 0.2  # static pushes at s <= this along the capsule count as "near a joint axis" in the table
QD_CUTOFF_HZ = 40.0  # the robot service's q̇ low-pass (the sim profile's setting)
LIMIT_MARGIN = np.radians(10.0)  # [rad] motions stay this far inside the joint limits
#: the three start poses of the free-motion item [deg]: the home pose, the estimator table's pose,
#: and one 4° from the wrist singularity (A5 = 0 aligns the axes of A4 and A6)
POSES_DEG = {
    "home": (0.0, 30.0, 0.0, -60.0, 0.0, 60.0, 0.0),
    "table": (10.0, 45.0, 10.0, -80.0, 20.0, 60.0, 10.0),
    "wrist_singular": (20.0, 40.0, -10.0, -70.0, 30.0, 4.0, 0.0),
}

#: the estimator as it was before issue 20, for the before/after tables: the robot's 40 Hz q̇,
#: gravity-only mass-error bound, no onset bound, a 1 s baseline tracked until detection,
#: σ_min = 3 cm, no lag compensation or smoothing of F̂ (reproduces the old golden trace)
LEGACY = EstimatorConfig(
    velocity="input",
    detection=DetectionConfig(model_error="gravity", onset_model_bound=False, acceleration_uncertainty=0.0,
                              baseline_time_s=1.0, track_ratio=1.0, release_on_base=False, onset_excess_norm=False),
    force=ForceConfig(sigma_min=0.03, lag_compensation=False, smoothing_sigma=0.0),
)

#: the first pass at issue 20 (before the rank hysteresis, the 7 cm rank rule, the acceleration
#: torque gain, the onset latch's release on the base only, the smoothing of the hidden
#: directions, and the onset test's pooled excess): the middle column of the table
FIRST_PASS = EstimatorConfig(acceleration_torque_gain=(0.0,),
                             detection=DetectionConfig(release_on_base=False, onset_excess_norm=False),
                             force=ForceConfig(sigma_min=0.05, sigma_hysteresis=0.0, smoothing_hidden_sigma=0.0))
#: the table's columns
CONFIGS = {"before": LEGACY, "first_pass": FIRST_PASS, "after": None}

Motion = Callable[[float], np.ndarray]


# ----------------------------------------------------------------------------------- motions

@dataclass(frozen=True)
class CosineMotion:
    """q(t) = q0 + A (1 − cos ωt) per joint for t ≥ 0 (q0 before): starts at rest, peak velocity A ω."""

    q0: np.ndarray
    amplitude: np.ndarray  # [rad] signed per joint
    omega: float  # [rad/s]

    def __call__(self, t: float) -> np.ndarray:
        return self.q0 + self.amplitude * (1.0 - np.cos(self.omega * max(t, 0.0)))

    @property
    def peak_velocity(self) -> np.ndarray:
        return np.abs(self.amplitude) * self.omega


def cosine_motion(params: RobotParams, q0: np.ndarray, peak: float, omega_min: float = 1.5,
                  rng: np.random.Generator | None = None) -> CosineMotion:
    """Every joint at peak velocity ``peak`` [rad/s] together, each moving away from its nearer
    limit (towards the other one when ``rng`` says so and there is room); ω ≥ ``omega_min`` [rad/s],
    raised until the travel 2·peak/ω fits inside the limits less :data:`LIMIT_MARGIN`."""
    q0 = np.asarray(q0, dtype=float)
    hi, lo = np.asarray(params.q_max) - LIMIT_MARGIN, np.asarray(params.q_min) + LIMIT_MARGIN
    if np.any(q0 >= hi) or np.any(q0 <= lo):
        raise ValueError("start pose outside the joint limits less the margin")
    far = np.where(hi - q0 >= q0 - lo, 1.0, -1.0)
    signs = far.copy()
    if rng is not None:  # towards the nearer limit where the travel fits at omega_min
        near_room = np.where(far > 0, q0 - lo, hi - q0)
        flip = (rng.random(q0.shape[0]) < 0.5) & (near_room >= 2.0 * peak / omega_min)
        signs[flip] *= -1.0
    room = np.where(signs > 0, hi - q0, q0 - lo)
    omega = max(float(omega_min), float(np.max(2.0 * peak / room)))
    return CosineMotion(q0, signs * peak / omega, omega)


# ----------------------------------------------------------------------------------- contacts

def link_poses(params: RobotParams, q: np.ndarray):
    from anycontact.hal.sim.human import link_poses_at

    return link_poses_at(params, q)


def random_push(params: RobotParams, rng: np.random.Generator, q: np.ndarray, t_start: float, force: float,
                links: tuple[int, ...] = (4, 5, 6, 7), s_range: tuple[float, float] = (0.05, 0.95),
                ramp_s: float = 0.05, hold_s: float = 0.6, release_s: float = 0.05, tries: int = 400) -> dict:
    """A force-profile push (scenario schema) on a random link of ``links`` in a random world
    direction at a random capsule point, that passes the geometry check with the robot at ``q``."""
    from anycontact.hal.sim.human import ContactSpec, check_contact

    poses = link_poses(params, q)
    for _ in range(tries):
        link = int(rng.choice(links))
        caps = [c for c in params.capsules if c.link == link]
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        spec = {"link": link, "t_start": float(t_start), "direction": d.tolist(), "profile": "force",
                "force": float(force), "ramp_s": ramp_s, "hold_s": hold_s, "release_s": release_s,
                "approach_s": 0.1, "s": float(rng.uniform(*s_range)), "capsule": int(rng.integers(len(caps)))}
        if not check_contact(params, ContactSpec.from_dict(spec), poses).problems():
            return spec
    raise RuntimeError(f"no push on links {links} passes the geometry check at q = {np.round(q, 3).tolist()}")


# ----------------------------------------------------------------------------------- runs

@dataclass
class Recording:
    """One emulator run, per cycle (N rows): inputs as the robot service publishes them and the truth."""

    name: str
    t: np.ndarray  # [s] KRC time
    q: np.ndarray  # (N, 7) [rad] msrJntPos
    tau_J: np.ndarray  # (N, 7) [Nm] msrJntTrq
    qd_robot: np.ndarray  # (N, 7) [rad/s] the robot service's q̇ (40 Hz low-pass)
    qd_true: np.ndarray  # (N, 7) [rad/s]
    tau_ext: np.ndarray  # (N, 7) [Nm] Σ J_cᵀ F
    link: np.ndarray  # (N,) first true contact's link, 0 = none
    point_link: np.ndarray  # (N, 3) [m]
    force: np.ndarray  # (N, 3) [N] world
    contacts: list[dict] = field(default_factory=list)  # the scenario's pushes (KRC times)
    meta: dict = field(default_factory=dict)


def enter_position_command_mode(emu, latency_s: float = 2e-4):
    """Bring a lock-step emulator from monitor mode into command mode with strategy 10 (joint
    position), mirroring its positions meanwhile; returns the (Command, KrlRequester) to go on with
    (:func:`step_along` or :func:`anycontact.hal.sim.lockstep.command_positions` every period)."""
    from anycontact.hal.interface import Command, FriState, Strategy
    from anycontact.hal.krl_channel import MODE_COMMAND, KrlRequester
    from anycontact.hal.sim.lockstep import stamped

    cmd, req = Command(), KrlRequester()
    req.request(MODE_COMMAND, int(Strategy.JOINT_POSITION))
    cmd.flags = 1
    for _ in range(round(3.0 / emu.period)):
        emu.measurement.mirrored_jnt_pos(cmd.jnt_pos)
        emu.step(stamped(cmd, req), latency_s)
        if emu.measurement.state == FriState.CMD:
            return cmd, req
    raise RuntimeError(f"the emulator did not enter command mode ({emu.last_stop_reason or emu.measurement.state!r})")


def step_along(emu, cmd, req, motion: Motion | None, t0: float, period: float = PERIOD, latency_s: float = 2e-4):
    """One lock-step period: held by the KRC (``motion`` None: monitor mode, no command) or
    commanding ``motion(t)`` [rad] for the end of the period, ``t`` [s] counted from ``t0`` (KRC
    time); ``cmd``, ``req`` from :func:`enter_position_command_mode`. Returns the next measurement."""
    from anycontact.hal.sim.lockstep import command_positions

    if motion is None:
        return emu.step(None, None)
    return command_positions(emu, cmd, req, motion(emu.time + period - t0), latency_s)


def record(params: RobotParams, name: str, seconds: float, *, q0: np.ndarray, motion: Motion | None = None,
           pushes: list[dict] | None = None, mass_scale: tuple[float, ...] | None = None, seed: int = 0) -> Recording:
    """Run the emulator for ``seconds``: held by the KRC (``motion`` None, monitor mode) or commanded
    along ``motion(t)`` (strategy 10, t from the start of command mode). ``pushes``: contacts in
    the scenario schema with ``t_start`` counted from the same origin."""
    from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
    from anycontact.hal.sim.human import Scenario

    emu = LwrEmulator(EmulatorConfig(q0=tuple(np.asarray(q0, float)), seed=seed, mass_scale=mass_scale,
                                     period_s=PERIOD), params)
    cmd, req = enter_position_command_mode(emu) if motion is not None else (None, None)
    t0 = float(emu.measurement.timestamp)
    contacts = [dict(p, t_start=p["t_start"] + t0) for p in (pushes or [])]
    if contacts:  # geometry checked by the caller at the pose each push starts in
        emu.set_scenario(Scenario.from_dict({"name": name, "contact": contacts, "geometry": "off"}))
    n = round(seconds / PERIOD)
    vf = VelocityFilter(PERIOD, QD_CUTOFF_HZ)
    rows = {k: np.zeros((n, 7)) for k in ("q", "tau_J", "qd_robot", "qd_true", "tau_ext")}
    t = np.zeros(n)
    link = np.zeros(n, dtype=np.int64)
    point, force = np.zeros((n, 3)), np.zeros((n, 3))
    for k in range(n):
        m = step_along(emu, cmd, req, motion, t0)
        gt = emu.ground_truth()
        t[k] = m.timestamp
        rows["q"][k] = m.msr_jnt_pos
        rows["tau_J"][k] = m.msr_jnt_trq
        rows["qd_robot"][k] = vf.update(rows["q"][k])
        rows["qd_true"][k] = gt.qd
        rows["tau_ext"][k] = gt.tau_ext
        if gt.contacts:
            c = gt.contacts[0]
            link[k], point[k], force[k] = c.link, c.point_link, c.force_world
    if emu.counters["limit_stops"]:
        raise RuntimeError(f"{name}: the emulator stopped the arm ({emu.last_stop_reason})")
    return Recording(name, t, link=link, point_link=point, force=force, contacts=contacts,
                     meta={"mass_scale": None if mass_scale is None else list(mass_scale), "seed": seed}, **rows)


@dataclass
class Trace:
    """The estimator's outputs per cycle of a :class:`Recording`."""

    r: np.ndarray  # (N, 7) [Nm]
    detected: np.ndarray  # (N,) bool
    ratio_absolute: np.ndarray  # (N,)
    ratio_onset: np.ndarray  # (N,)
    force: np.ndarray  # (N, 3) [N], 0 where not valid
    force_valid: np.ndarray  # (N,) bool
    rank: np.ndarray  # (N,)
    basis: np.ndarray  # (N, 3, 3) columns: directions, observable first
    sigma: np.ndarray  # (N, 3) [m]


def replay(rec: Recording, params: RobotParams, config: EstimatorConfig | None = None) -> Trace:
    """Feed ``rec`` through a fresh estimator: the true contact point every :data:`PERCEPTION_EVERY` cycles."""
    est = ContactEstimator(params, config, period_s=PERIOD)
    n = rec.t.shape[0]
    out = Trace(np.zeros((n, 7)), np.zeros(n, bool), np.zeros(n), np.zeros(n), np.zeros((n, 3)), np.zeros(n, bool),
                np.zeros(n, np.int64), np.zeros((n, 3, 3)), np.zeros((n, 3)))
    for k in range(n):
        now = round(rec.t[k] * 1e9)
        if k % PERCEPTION_EVERY == 0:
            est.set_contact_points([ContactPoint(int(rec.link[k]), rec.point_link[k].copy(), now)]
                                   if rec.link[k] else [])
        e = est.step(float(rec.t[k]), now, rec.q[k], rec.qd_robot[k], rec.tau_J[k])
        out.r[k] = e.r
        out.detected[k] = e.detected
        out.ratio_absolute[k] = est.detector.ratio_absolute
        out.ratio_onset[k] = est.detector.ratio_onset
        out.force_valid[k] = e.force_valid
        if e.force_valid:
            out.force[k] = e.force[0]
        out.rank[k] = e.rank
        out.basis[k] = e.basis[:3, :3]
        out.sigma[k] = e.sigma[:3]
    return out


# ----------------------------------------------------------------------------------- cases

def start_pose(pose: str, rng: np.random.Generator, jitter_deg: float = 0.0) -> np.ndarray:
    """``POSES_DEG[pose]`` [rad], each joint moved by a uniform ±``jitter_deg`` (a random pose around
    it; A6 of ``wrist_singular`` stays, so the wrist stays 4° from its singularity)."""
    q0 = np.radians(POSES_DEG[pose])
    if jitter_deg > 0.0:
        d = np.radians(rng.uniform(-jitter_deg, jitter_deg, q0.shape[0]))
        if pose == "wrist_singular":
            d[5] = 0.0
        q0 = q0 + d
    return q0


def mass_pattern(rng: np.random.Generator, error: float = 0.05) -> tuple[float, ...]:
    """Physics link masses = model × (1 ± ``error``), random signs."""
    return tuple(float(x) for x in 1.0 + error * rng.choice([-1.0, 1.0], 7))


def free_motion_case(params: RobotParams, pose: str, peak: float, seed: int, omega_min: float = 1.5,
                     mass_error: float = 0.05, jitter_deg: float = 0.0) -> Recording:
    """Free motion from ``POSES_DEG[pose]`` (± ``jitter_deg`` per joint, :func:`start_pose`): 0.3 s
    at rest, one period of the cosine profile, 0.3 s at rest; link masses ±``mass_error`` off
    (signs from ``seed``)."""
    rng = np.random.default_rng([seed, 20, list(POSES_DEG).index(pose)])
    q0 = start_pose(pose, rng, jitter_deg)
    mot = cosine_motion(params, q0, peak, omega_min, rng)
    lead = 0.3
    rec = record(params, f"free_{pose}_{peak:g}_{seed}", lead + 2.0 * np.pi / mot.omega + 0.3, q0=q0,
                 motion=lambda t: mot(t - lead), mass_scale=mass_pattern(rng, mass_error) if mass_error else None,
                 seed=seed)
    rec.meta.update(pose=pose, peak=peak, omega=mot.omega)
    return rec


def push_case(params: RobotParams, pose: str, peak: float, seed: int, n_pushes: int = 4,
              forces: tuple[float, float] = (8.0, 25.0), s_range: tuple[float, float] = (0.05, 0.95),
              ramp_s: float = 0.05, hold_s: float = 0.6, gap_s: float = 0.15, omega_min: float = 1.5,
              links: tuple[int, ...] = (4, 5, 6, 7), mass_error: float = 0.0, jitter_deg: float = 0.0) -> Recording:
    """``n_pushes`` pushes one after the other while the arm moves at ``peak`` [rad/s] (0: held at
    the pose by the KRC in monitor mode); each push's geometry checked at the pose it starts in.
    ``mass_error``: physics link masses ± that share off the model; ``jitter_deg``: :func:`start_pose`."""
    rng = np.random.default_rng([seed, 30, list(POSES_DEG).index(pose), round(1000 * peak)])
    q0 = start_pose(pose, rng, jitter_deg)
    lead = 0.3
    mot = cosine_motion(params, q0, peak, omega_min, rng) if peak > 0.0 else None
    pushes, t = [], lead + 0.2
    for _ in range(n_pushes):
        q_at = mot(t - lead) if mot is not None else q0
        pushes.append(random_push(params, rng, q_at, t, float(rng.uniform(*forces)), links=links, s_range=s_range,
                                  ramp_s=ramp_s, hold_s=hold_s))
        t += ramp_s + hold_s + 0.05 + gap_s
    rec = record(params, f"push_{pose}_{peak:g}_{seed}", t + 0.1, q0=q0,
                 motion=(lambda tt: mot(tt - lead)) if mot is not None else None, pushes=pushes, seed=seed,
                 mass_scale=mass_pattern(rng, mass_error) if mass_error else None)
    rec.meta.update(pose=pose, peak=peak, omega=None if mot is None else mot.omega)
    return rec


def step_case(params: RobotParams, pose: str, peak: float, seed: int, n_steps: int = 4,
              force: float = 3.0, mass_error: float = 0.0, jitter_deg: float = 0.0) -> Recording:
    """3 N steps (5 ms ramp, 0.3 s hold, 0.25 s apart) on links 4-7, at rest or while moving."""
    return push_case(params, pose, peak, seed, n_pushes=n_steps, forces=(force, force), ramp_s=0.005, hold_s=0.3,
                     gap_s=0.25, mass_error=mass_error, jitter_deg=jitter_deg)


# ----------------------------------------------------------------------------------- figures

def free_motion_figures(rec: Recording, tr: Trace) -> dict:
    """False detections of a contact-free run: the fraction of cycles, the first time, the peak ratios."""
    hits = np.nonzero(tr.detected)[0]
    return {"case": rec.name, "detected_fraction": float(tr.detected.mean()),
            "first_detection_s": float(rec.t[hits[0]] - rec.t[0]) if hits.size else None,
            "peak_ratio_absolute": float(tr.ratio_absolute.max()), "peak_ratio_onset": float(tr.ratio_onset.max()),
            "peak_qd": float(np.abs(rec.qd_true).max())}


def step_delays(rec: Recording, tr: Trace) -> list[float]:
    """Per push: time from its start to the first detected cycle within it [s] (inf: never)."""
    out = []
    for c in rec.contacts:
        inside = (rec.t >= c["t_start"]) & (rec.t <= c["t_start"] + c["ramp_s"] + c["hold_s"])
        hits = np.nonzero(tr.detected & inside)[0]
        out.append(float(rec.t[hits[0]] - c["t_start"]) if hits.size else float("inf"))
    return out


def detected_outside_contacts(rec: Recording, tr: Trace, after_s: float = 0.1) -> int:
    """Cycles detected while no push is on (a push's release plus ``after_s`` still counts as on)."""
    on = np.zeros(rec.t.shape[0], bool)
    for c in rec.contacts:
        on |= (rec.t >= c["t_start"]) & (rec.t <= c["t_start"] + c["ramp_s"] + c["hold_s"] + c["release_s"] + after_s)
    return int(np.count_nonzero(tr.detected & ~on))


def push_errors(rec: Recording, tr: Trace, settle_s: float) -> list[dict]:
    """Per push: the per-sample |F̂ − F_obs| [N] from ``settle_s`` after its ramp to the end of its hold."""
    out = []
    for c in rec.contacts:
        t1 = c["t_start"] + c["ramp_s"] + c["hold_s"]
        idx = np.nonzero((rec.t > c["t_start"] + c["ramp_s"] + settle_s) & (rec.t <= t1))[0]
        err = np.zeros(idx.shape[0])
        for j, k in enumerate(idx):
            V = tr.basis[k][:, : tr.rank[k]]
            err[j] = np.linalg.norm(tr.force[k] - V @ (V.T @ rec.force[k]))
        out.append({"link": int(c["link"]), "force": float(c["force"]), "s": float(c["s"]),
                    "mean": float(err.mean()), "p95": float(np.percentile(err, 95)), "max": float(err.max()),
                    "rank": int(tr.rank[idx].min()), "sigma_min": float(tr.sigma[idx][:, 2].min()),
                    "valid": float(tr.force_valid[idx].mean())})
    return out


def with_robot_velocity(rec: Recording, qd: np.ndarray) -> Recording:
    """The same run with another q̇ in place of the robot service's (for the velocity comparison)."""
    return Recording(**{**rec.__dict__, "qd_robot": qd})


def differenced_velocity(rec: Recording, cutoff_hz: float) -> np.ndarray:
    """The robot service's velocity filter at another cut-off (0 = the plain backward difference)."""
    vf = VelocityFilter(PERIOD, cutoff_hz)
    return np.array([vf.update(q).copy() for q in rec.q])


def quadratic_velocity(rec: Recording) -> np.ndarray:
    """The estimator's own q̇ (:class:`~anycontact.common.estimation.velocity.QuadraticVelocity`) per cycle."""
    from anycontact.common.estimation.velocity import QuadraticVelocity

    v = QuadraticVelocity(PERIOD)
    return np.array([v.update(q).copy() for q in rec.q])


# ----------------------------------------------------------------------------------- the table

#: what each item of the issue requires (the table's verdicts)
TARGETS = {
    "free_motion": "no detected cycle (1.5 rad/s peak on every joint, 3 poses, link masses ±5 %)",
    "step_delay": "3 N step on links 4-7 (link masses ±5 %): detected within 60 ms (every step whose torque exceeds "
                  "1.5x the onset threshold)",
    "dynamic": "8-25 N pushes, arm at up to 0.6 rad/s: per-sample |F̂-F| on the observable directions p95 <= 0.3 N, "
               "mean <= 0.15 N",
    "static": "8-25 N pushes at rest, also near a joint axis: per-sample p95 <= max(0.3 N, 3 %)",
}


def _cases(params: RobotParams, quick: bool, seeds: tuple[int, ...] | None = None) -> dict[str, list[Recording]]:
    seeds = seeds or ((1,) if quick else (1, 2))
    poses = list(POSES_DEG)
    out: dict[str, list[Recording]] = {"free": [], "free_exact": [], "step": [], "dynamic": [], "static": []}
    for pose in poses:
        out["free_exact"].append(free_motion_case(params, pose, 1.5, 1, mass_error=0.0))
        for seed in seeds:
            for peak, omega_min in ((0.5, 1.5), (0.75, 1.5), (1.0, 1.5), (1.5, 1.5), (1.5, 2.5)) if not quick \
                    else ((1.5, 1.5),):
                out["free"].append(free_motion_case(params, pose, peak, seed, omega_min=omega_min))
            for peak in (0.0, 0.6):
                out["step"].append(step_case(params, pose, peak, seed, mass_error=0.05))
            for peak in (0.3, 0.6):
                out["dynamic"].append(push_case(params, pose, peak, seed))
            out["static"].append(push_case(params, pose, 0.0, seed, ramp_s=0.01, hold_s=0.7))
            out["static"].append(push_case(params, pose, 0.0, seed + 100, ramp_s=0.01, hold_s=0.7, s_range=(0.02, 0.2)))
    return out


def detectable(rec: Recording, contact: dict, onset_base: np.ndarray, factor: float = 1.5) -> bool:
    """A push whose settled joint torque exceeds ``factor`` x the onset threshold on some joint."""
    k = min(int(np.searchsorted(rec.t, contact["t_start"] + contact["ramp_s"] + 0.1)), rec.t.shape[0] - 1)
    return bool(np.any(np.abs(rec.tau_ext[k]) > factor * onset_base))


def _push_summary(rows: list[dict], static: bool) -> dict:
    """Pass count against the issue's target (static: p95 <= max(0.3 N, 3 %); moving: p95 <= 0.3 N
    and mean <= 0.15 N), worst and typical figures, and how many of the pushes had rank < 3."""
    if not rows:
        return {"pushes": 0, "passed": 0, "max_mean": None, "max_p95": None, "median_p95": None, "rank_below_3": 0}
    ok = [e["p95"] <= max(0.3, 0.03 * e["force"]) if static else e["p95"] <= 0.3 and e["mean"] <= 0.15 for e in rows]
    return {"pushes": len(rows), "passed": sum(ok), "max_mean": max(e["mean"] for e in rows),
            "max_p95": max(e["p95"] for e in rows), "median_p95": float(np.median([e["p95"] for e in rows])),
            "rank_below_3": sum(e["rank"] < 3 for e in rows)}


def evaluate(params: RobotParams, cases: dict[str, list[Recording]], config: EstimatorConfig | None) -> dict:
    """The issue's figures for one estimator configuration on the recorded cases."""
    onset_base = np.asarray((config or EstimatorConfig()).detection.onset_base, dtype=float)
    free = [free_motion_figures(r, replay(r, params, config)) for r in cases["free"]]
    delays, missed, spurious, link_delays = [], 0, 0, []
    for rec in cases["step"]:
        tr = replay(rec, params, config)
        spurious += detected_outside_contacts(rec, tr)
        for c, d in zip(rec.contacts, step_delays(rec, tr), strict=True):
            if detectable(rec, c, onset_base):
                delays.append(d)
                link_delays.append((int(c["link"]), d))
                missed += not np.isfinite(d)
    dyn = [dict(e, peak=r.meta["peak"], case=r.name) for r in cases["dynamic"]
           for e in push_errors(r, replay(r, params, config), settle_s=0.2)]
    st = [dict(e, case=r.name) for r in cases["static"]
          for e in push_errors(r, replay(r, params, config), settle_s=0.3)]
    finite = [d for d in delays if np.isfinite(d)]
    per_peak: dict[str, dict] = {}
    for f, rec in zip(free, cases["free"], strict=True):
        d = per_peak.setdefault(f"{rec.meta['peak']:g}", {"cases": 0, "cases_with_detection": 0,
                                                            "max_detected_fraction": 0.0, "peak_ratio": 0.0})
        d["cases"] += 1
        d["cases_with_detection"] += int(f["detected_fraction"] > 0)
        d["max_detected_fraction"] = max(d["max_detected_fraction"], f["detected_fraction"])
        d["peak_ratio"] = max(d["peak_ratio"], f["peak_ratio_absolute"], f["peak_ratio_onset"])
    by_link: dict[str, list[float]] = {}
    for link, d in link_delays:
        by_link.setdefault(str(link), []).append(d)
    per_link = {k: {"steps": len(v), "missed": sum(not np.isfinite(x) for x in v),
                    "max_s": max((x for x in v if np.isfinite(x)), default=None)} for k, v in sorted(by_link.items())}
    dyn_by_peak = {f"{pk:g}": _push_summary([e for e in dyn if e["peak"] == pk], False)
                   for pk in sorted({e["peak"] for e in dyn})}
    return {
        "free_motion": {"cases": len(free), "cases_with_detection": sum(f["detected_fraction"] > 0 for f in free),
                        "max_detected_fraction": max(f["detected_fraction"] for f in free),
                        "peak_ratio": max(max(f["peak_ratio_absolute"], f["peak_ratio_onset"]) for f in free),
                        "per_peak": per_peak, "per_case": free},
        "step_delay": {"steps": len(delays), "missed": missed, "max_s": max(finite) if finite else None,
                       "median_s": float(np.median(finite)) if finite else None,
                       "detected_outside_pushes": spurious, "per_link": per_link},
        "dynamic": {"pushes": len(dyn), "passed": sum(e["p95"] <= 0.3 and e["mean"] <= 0.15 for e in dyn),
                    "max_mean": max(e["mean"] for e in dyn), "max_p95": max(e["p95"] for e in dyn),
                    "median_p95": float(np.median([e["p95"] for e in dyn])), "per_peak": dyn_by_peak,
                    "per_push": dyn},
        "static": {"pushes": len(st), "passed": sum(e["p95"] <= max(0.3, 0.03 * e["force"]) for e in st),
                   "max_p95": max(e["p95"] for e in st), "median_p95": float(np.median([e["p95"] for e in st])),
                   "near_axis": _push_summary([e for e in st if e["s"] <= NEAR_AXIS_S], True),
                   "elsewhere": _push_summary([e for e in st if e["s"] > NEAR_AXIS_S], True), "per_push": st},
    }


def lag_matched(rec: Recording) -> Recording:
    """The run as a lag-matched residual sees it: q̇ = the plain difference (q_k − q_{k−1})/T, which
    is exact at the interval's midpoint, with q and τ_J also at the midpoints (the means of their
    two samples): everything 2.5 ms late, but of the same instant."""
    q, tau = rec.q.copy(), rec.tau_J.copy()
    q[1:] = 0.5 * (rec.q[1:] + rec.q[:-1])
    tau[1:] = 0.5 * (rec.tau_J[1:] + rec.tau_J[:-1])
    qd = np.zeros_like(q)
    qd[1:] = np.diff(rec.q, axis=0) / PERIOD
    return Recording(**{**rec.__dict__, "q": q, "qd_robot": qd, "tau_J": tau})


def velocity_figures(params: RobotParams, free: list[Recording]) -> dict:
    """q̇ candidates for the residual on free-motion runs with the exact model (r should stay 0):
    rms error against the true q̇ (at its own instant), the lag, the rms of r on A1/A2 (its noise
    and bias) [Nm] and the largest |r_i| / onset_base_i the detector would have to tolerate (the
    residual fed with each candidate; "quadratic" is the estimator's own, also with its
    acceleration torque gain β as the last row)."""
    onset_base = np.asarray(DetectionConfig().onset_base, dtype=float)
    alpha = VelocityFilter(PERIOD, QD_CUTOFF_HZ).alpha
    plain = EstimatorConfig(velocity="input")
    lags = {"lowpass_40hz": (1.0 - alpha) / alpha * PERIOD + PERIOD / 2, "difference": PERIOD / 2,
            "lag_matched": PERIOD / 2, "quadratic": 0.0, "quadratic_beta": 0.0, "true": 0.0}
    cands = (("lowpass_40hz", lambda r: (r, plain)),
             ("difference", lambda r: (with_robot_velocity(r, differenced_velocity(r, 0.0)), plain)),
             ("lag_matched", lambda r: (lag_matched(r), plain)),
             ("quadratic", lambda r: (r, EstimatorConfig(acceleration_torque_gain=(0.0,)))),
             ("quadratic_beta", lambda r: (r, None)),
             ("true", lambda r: (with_robot_velocity(r, r.qd_true), plain)))
    out = {}
    for name, make in cands:
        err, peak, rms = [], [], []
        for r in free:
            r2, cfg = make(r)
            qd = r2.qd_robot if cfg is plain else quadratic_velocity(r)
            ref = r.qd_true
            if name == "lag_matched":  # its q̇ belongs to the interval's midpoint
                ref = np.vstack([ref[:1], 0.5 * (ref[1:] + ref[:-1])])
            err.append(float(np.sqrt(np.mean((qd[3:] - ref[3:]) ** 2))))
            tr = replay(r2, params, cfg)
            peak.append(float(np.max(np.abs(tr.r) / onset_base)))
            rms.append(float(np.sqrt(np.mean(tr.r[20:, :2] ** 2))))
        out[name] = {"rms_error_rad_s": float(np.mean(err)), "lag_s": lags[name], "r_rms_a1_a2_nm": float(np.mean(rms)),
                     "peak_r_over_onset_base": max(peak)}
    return out


def accuracy_table(params: RobotParams, quick: bool = False, seeds: tuple[int, ...] | None = None) -> dict:
    """Record the cases once, evaluate the estimator before issue 20 (:data:`LEGACY`), after its
    first pass (:data:`FIRST_PASS`) and now (:data:`CONFIGS`). ``seeds``: the case generator's
    seeds (default 1, 2; ``quick`` 1) — other seeds give fresh cases to check that a setting
    chosen on the table's cases holds on others."""
    cases = _cases(params, quick, seeds)
    return {"targets": TARGETS, **{k: evaluate(params, cases, c) for k, c in CONFIGS.items()},
            "velocity": velocity_figures(params, cases["free_exact"]),
            "cases": {k: [r.name for r in v] for k, v in cases.items()}}


def format_table(report: dict) -> str:
    """The before / first pass / after table as text (one row per figure, one column per configuration)."""
    cols = [k for k in CONFIGS if k in report]
    heads = {"before": "before issue 20", "first_pass": "first pass", "after": "after"}

    def ms(x):
        return "never" if x is None else f"{1000 * x:.0f} ms"

    rows = []
    for pk in report[cols[0]]["free_motion"]["per_peak"]:
        rows.append((f"free motion {pk} rad/s: cases detected / worst share / peak ratio",
                     lambda d, pk=pk: f"{d['free_motion']['per_peak'][pk]['cases_with_detection']}"
                     f"/{d['free_motion']['per_peak'][pk]['cases']} / "
                     f"{100 * d['free_motion']['per_peak'][pk]['max_detected_fraction']:.1f} % / "
                     f"{d['free_motion']['per_peak'][pk]['peak_ratio']:.2f}"))
    rows.append(("3 N steps: missed / max delay / median", lambda d: f"{d['step_delay']['missed']}"
                 f"/{d['step_delay']['steps']} / {ms(d['step_delay']['max_s'])} / {ms(d['step_delay']['median_s'])}"))
    for link in report[cols[0]]["step_delay"]["per_link"]:
        rows.append((f"3 N steps on link {link}: missed / max delay", lambda d, link=link: _link_cell(d, link)))
    rows.append(("3 N steps: cycles detected without a push",
                 lambda d: f"{d['step_delay']['detected_outside_pushes']}"))
    for pk in report[cols[0]]["dynamic"]["per_peak"]:
        rows.append((f"pushes at {pk} rad/s: passed / worst mean / worst p95 / median p95",
                     lambda d, pk=pk: _push_cell(d["dynamic"]["per_peak"][pk], True)))
    for part, label in (("near_axis", f"near an axis (s <= {NEAR_AXIS_S:g})"), ("elsewhere", "elsewhere")):
        rows.append((f"static pushes {label}: passed / worst p95 / median p95",
                     lambda d, part=part: _push_cell(d["static"][part], False)))
    rows.append(("pushes at rank < 3: moving / static", _rank_cell))
    w = max(len(r[0]) for r in rows)
    cw = max(30, *(len(f(report[c])) for _, f in rows for c in cols))
    lines = [f"{'':{w}}" + "".join(f"  {heads[c]:>{cw}}" for c in cols)]
    lines += [f"{name:{w}}" + "".join(f"  {f(report[c]):>{cw}}" for c in cols) for name, f in rows]
    v = report["velocity"]
    lines.append("")
    lines.append("q̇ for the residual, free motion at 1.5 rad/s with the exact model: rms error vs the true q̇, lag, "
                 "rms r on A1/A2, peak |r_i| / onset_base_i")
    for k in v:
        lines.append(f"  {k:<15} {v[k]['rms_error_rad_s']:.4f} rad/s  {1000 * v[k]['lag_s']:4.1f} ms  "
                     f"{v[k]['r_rms_a1_a2_nm']:.3f} Nm  {v[k]['peak_r_over_onset_base']:.2f}")
    return "\n".join(lines)


def _link_cell(d: dict, link: str) -> str:
    x = d["step_delay"]["per_link"][link]
    return f"{x['missed']}/{x['steps']} / " + ("never" if x["max_s"] is None else f"{1000 * x['max_s']:.0f} ms")


def _rank_cell(d: dict) -> str:
    moving = sum(v["rank_below_3"] for v in d["dynamic"]["per_peak"].values())
    static = d["static"]["near_axis"]["rank_below_3"] + d["static"]["elsewhere"]["rank_below_3"]
    return f"{moving}/{d['dynamic']['pushes']} / {static}/{d['static']['pushes']}"


def _push_cell(d: dict, moving: bool) -> str:
    if not d["pushes"]:
        return "-"
    head = f"{d['passed']}/{d['pushes']}"
    if moving:
        return f"{head} / {d['max_mean']:.2f} / {d['max_p95']:.2f} / {d['median_p95']:.2f} N"
    return f"{head} / {d['max_p95']:.2f} / {d['median_p95']:.2f} N"
