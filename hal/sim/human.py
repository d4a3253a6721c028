"""The virtual human: timed contacts on the robot's links, read from scenario files (TOML).

A scenario (``hal/sim/scenarios/<name>.toml``) is a list of contacts::

    name = "push_link6"
    description = "..."
    [[contact]]
    link = 6                    # 1..7
    t_start = 1.0               # [s] KRC time at which the hand touches
    direction = [0, 1, 0]       # world direction of the push (normalised by the loader)
    profile = "force"           # "force": force-controlled push;  "spring": spring-damper hand
    force = 15.0                # [N] (force) peak force
    ramp_s = 0.3                # [s] rise time (cosine ramp)
    hold_s = 2.0                # [s]
    release_s = 0.3             # [s]
    stiffness = 2000.0          # [N/m] (spring) hand stiffness
    damping = 40.0              # [N s/m] (spring) hand damping
    depth = 0.01                # [m] (spring) how far the hand surface advances past the touch point
    s = 0.5                     # where on the link's capsule: 0 = segment start a, 1 = end b
    capsule = 0                 # which capsule of the link (order of the parameter file)
    point_link = [x, y, z]      # optional: explicit contact point in the link frame [m]
    approach_s = 0.5            # [s] hand approach / withdrawal time (visual only)

Contact point: unless ``point_link`` is given, it is the point of the capsule surface that a hand
pushing along ``direction`` touches first: centre c = a + s (b − a), surface normal n = the part
of −direction perpendicular to the capsule axis (in the link frame, computed with the pose at
``t_start``), point = c + r n; when the push runs (nearly) along the axis (perpendicular part
< 0.3) the hand touches the end cap instead: point = a or b + r (−direction). From then on the
point is fixed in the link frame.

Profiles (forces always along the fixed world ``direction`` d, the hand slides frictionlessly):
* ``force``: |F| = force · e(t), e = cosine ramp 0→1 over ramp_s, 1 for hold_s, 1→0 over release_s.
* ``spring``: the hand surface is a plane ⟂ d anchored in the world; it sits at the touch point at
  t_start and advances by depth · e(t). Penetration δ = h(t) − x_c·d, F = max(0, k δ − c v_c·d)
  (unilateral: the hand never pulls). The robot can push back against it.

Visual geometry: the mocap bodies ``hand`` (sphere r 0.045) and ``forearm`` (capsule r 0.035,
0.25 m along its local z) are placed every FRI period — the hand touching the surface at the
contact point (its centre on the outward surface normal there, hand radius off the surface: it
never penetrates, also when the push runs oblique to the normal), the forearm behind it along −d.
Before a contact the hand approaches from 0.4 m away (along −d) during approach_s, afterwards it
withdraws the same way; with no contact in sight it is parked ``PARK_DISTANCE`` behind the
last/next contact point. Only one hand is drawn (the first active contact); forces of simultaneous
contacts all apply.

Geometry check (:func:`check_contact`): a depth camera can only attribute a touch to a link if the
human touches that link alone. Every contact is checked against the link capsules of the parameter
file at the robot's pose — when the scenario is given to the virtual human (the emulator's q0, or
the pose at ``set_scenario``; a failure follows ``Scenario.geometry``) and again when its hand is
placed at t_start (a failure then is only recorded: that pose is the controller's): the hand and the
forearm must stay ``OTHER_LINK_CLEARANCE`` (1 cm) from every other link (base included), the hand
must touch the pushed link (±0.5 mm), the forearm must not cut into it, the hand's 0.4 m approach
must not pass through another link, nothing below the floor, and the push must press into the
surface (≤ 72.5° off the inward normal). ``Scenario.geometry`` says what a failure does: "strict"
(default for scenario files) raises :class:`ScenarioGeometryError` naming the contact, the link
and the millimetres; "warn" (default for scenarios built in code) records it in
``VirtualHuman.geometry_problems``; "off" skips the check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numba as nb
import numpy as np

from anycontact.common import array_table as at
from anycontact.common.array_table import AddressTable
from anycontact.common.compat import tomllib
from anycontact.common.paths import named_file
from anycontact.common.robot_params import RobotParams
from anycontact.hal.sim.period_kernel import envelope as _compiled_envelope
from anycontact.hal.sim.physics import cross3

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
HAND_RADIUS = 0.045  # [m] must match hal/sim/mjcf.py's hand geom
PARK_DISTANCE = 0.4  # [m] hand distance from the contact point when not touching
PROFILES = ("force", "spring")


def contact_envelope(tau: float, ramp_s: float, hold_s: float, release_s: float) -> float:
    """Contact envelope e ∈ [0, 1] at ``tau`` [s] after the contact starts: cosine ramp up over
    ``ramp_s``, hold for ``hold_s``, cosine ramp down over ``release_s``; 0 before and after.

    One definition for both paths: this is the compiled :func:`~anycontact.hal.sim.period_kernel.envelope`
    that the fast period kernel evaluates, so the reference human and the kernel cannot drift apart."""
    return float(_compiled_envelope(float(tau), float(ramp_s), float(hold_s), float(release_s)))


@dataclass(frozen=True)
class ContactSpec:
    """One timed contact of a scenario (see the module docstring for the fields)."""

    link: int
    t_start: float
    direction: np.ndarray
    profile: str = "force"
    force: float = 10.0
    ramp_s: float = 0.3
    hold_s: float = 2.0
    release_s: float = 0.3
    stiffness: float = 2000.0
    damping: float = 40.0
    depth: float = 0.01
    s: float = 0.5
    capsule: int = 0
    point_link: np.ndarray | None = None
    approach_s: float = 0.5

    @property
    def t_end(self) -> float:
        return self.t_start + self.ramp_s + self.hold_s + self.release_s

    def envelope(self, t: float) -> float:
        """e(t) ∈ [0, 1]: cosine ramp up, hold, cosine ramp down; 0 outside the contact."""
        return contact_envelope(t - self.t_start, self.ramp_s, self.hold_s, self.release_s)

    @classmethod
    def from_dict(cls, d: dict) -> ContactSpec:
        d = dict(d)
        known = set(cls.__dataclass_fields__)
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"scenario contact: unknown keys {sorted(unknown)}")
        direction = np.asarray(d.pop("direction"), dtype=float)
        if direction.shape != (3,) or not np.all(np.isfinite(direction)) or np.linalg.norm(direction) < 1e-9:
            raise ValueError("scenario contact: direction must be a finite non-zero 3-vector")
        direction = direction / np.linalg.norm(direction)
        pl = d.pop("point_link", None)
        point = None if pl is None else np.asarray(pl, dtype=float).reshape(3)
        spec = cls(direction=direction, point_link=point, **d)
        if not 1 <= spec.link <= 7:
            raise ValueError(f"scenario contact: link must be 1..7, got {spec.link}")
        if spec.profile not in PROFILES:
            raise ValueError(f"scenario contact: profile must be one of {PROFILES}, got {spec.profile!r}")
        if min(spec.ramp_s, spec.hold_s, spec.release_s, spec.approach_s) < 0:
            raise ValueError("scenario contact: times must be >= 0")
        return spec


#: what the virtual human does with a contact whose visible hand/forearm fails :func:`check_contact`
GEOMETRY_MODES = ("strict", "warn", "off")


@dataclass(frozen=True)
class Scenario:
    """A named list of contacts (sorted by ``t_start``).

    ``geometry`` ("strict" | "warn" | "off"): how the contact geometry is checked
    (:func:`check_contact`) when the scenario is given to the virtual human and when each hand is
    placed. "strict" raises :class:`ScenarioGeometryError`, "warn" records the problems in
    ``VirtualHuman.geometry_problems`` (for force-only uses where nobody looks at the hand),
    "off" skips the check. Scenario files default to "strict"; scenarios built in code
    (:meth:`from_dict`) to "warn" unless the document says otherwise.

    ``robot``: the robot (parameter-file name, ``common/robots/<robot>.toml``) whose geometry the
    contacts were placed on — where a hand touches only its link depends on the arm's capsules.
    """

    name: str
    description: str = ""
    contacts: tuple[ContactSpec, ...] = field(default_factory=tuple)
    geometry: str = "strict"
    robot: str = "lwr4"

    @classmethod
    def from_dict(cls, d: dict, name: str = "", default_geometry: str = "warn") -> Scenario:
        unknown = set(d) - {"name", "description", "contact", "geometry", "robot"}
        if unknown:
            raise ValueError(f"scenario: unknown keys {sorted(unknown)}")
        geometry = str(d.get("geometry", default_geometry))
        if geometry not in GEOMETRY_MODES:
            raise ValueError(f"scenario: geometry must be one of {GEOMETRY_MODES}, got {geometry!r}")
        contacts = tuple(sorted((ContactSpec.from_dict(c) for c in d.get("contact", [])), key=lambda c: c.t_start))
        return cls(
            name=str(d.get("name", name)),
            description=str(d.get("description", "")),
            contacts=contacts,
            geometry=geometry,
            robot=str(d.get("robot", "lwr4")),
        )


def scenario_path(name_or_path: str | Path) -> Path:
    """A shipped scenario by name (``hal/sim/scenarios/<name>.toml``) or a path to a TOML file."""
    path = named_file(name_or_path, SCENARIO_DIR)
    if path is not None:
        return path
    raise FileNotFoundError(f"scenario {name_or_path!r} not found (shipped: {', '.join(available_scenarios())})")


def load_scenario(name_or_path: str | Path, params: RobotParams | None = None, q: np.ndarray | None = None) -> Scenario:
    """Read a scenario file (geometry check "strict" unless the file says otherwise).

    With ``params`` the contact geometry is validated right here at configuration ``q`` [rad]
    (default: the emulator's default start pose) — :func:`validate_scenario`. Without, the check
    runs when the virtual human gets the scenario, at the arm's pose then.
    """
    path = scenario_path(name_or_path)
    with open(path, "rb") as f:
        sc = Scenario.from_dict(tomllib.load(f), name=path.stem, default_geometry="strict")
    if params is not None and sc.geometry == "strict":
        validate_scenario(sc, params, q)
    return sc


def available_scenarios(robot: str | None = None) -> list[str]:
    """The shipped scenarios' names; with ``robot`` only those placed on that robot (``Scenario.robot``)."""
    names = sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))
    return names if robot is None else [n for n in names if load_scenario(n).robot == robot]


def _quat_z_to(v: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) rotating +z onto the unit vector ``v``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(np.dot(z, v))
    if c < -1.0 + 1e-9:
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = cross3(z, v)
    q = np.array([1.0 + c, axis[0], axis[1], axis[2]])
    return q / np.linalg.norm(q)


# -- geometry of the visible human (validation) ---------------------------------------------------
#: [m] radius of the forearm capsule of hal/sim/mjcf.py and its length along -direction
FOREARM_RADIUS = 0.035
FOREARM_LENGTH = 0.25
#: [m] the hand and forearm must stay this far from every link but the touched one: closer, a depth
#: camera cannot tell which link is touched (perception's ambiguity threshold, services/perception)
OTHER_LINK_CLEARANCE = 0.01
#: smallest cosine between a push and the inward surface normal (the automatic contact point
#: guarantees > 0.3, see the module docstring; an explicit ``point_link`` must too)
MIN_PRESS = 0.3
#: [m] tolerance of "touching": the hand surface within this of the touched link's surface
TOUCH_TOLERANCE = 5e-4

Pose = tuple[np.ndarray, np.ndarray]  # (R 3x3, o 3): world pose of a link frame


class ScenarioGeometryError(ValueError):
    """A scenario contact whose visible hand or forearm is not an unambiguous touch of its link."""


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance [m] from point p to the segment a-b (a == b: a point)."""
    ab = b - a
    L2 = float(ab @ ab)
    s = 0.0 if L2 < 1e-18 else min(max(float((p - a) @ ab) / L2, 0.0), 1.0)
    return float(np.linalg.norm(p - (a + s * ab)))


def _segment_segment_distance(p0: np.ndarray, p1: np.ndarray, q0: np.ndarray, q1: np.ndarray) -> float:
    """Smallest distance [m] between the segments p0-p1 and q0-q1 (either may be a point)."""
    u, v, w = p1 - p0, q1 - q0, p0 - q0
    a, b, c, d, e = float(u @ u), float(u @ v), float(v @ v), float(u @ w), float(v @ w)
    if a < 1e-18:
        return _point_segment_distance(p0, q0, q1)
    if c < 1e-18:
        return _point_segment_distance(q0, p0, p1)
    den = a * c - b * b
    s = min(max((b * e - c * d) / den, 0.0), 1.0) if den > 1e-18 else 0.0
    t = (b * s + e) / c
    if t < 0.0:
        t, s = 0.0, min(max(-d / a, 0.0), 1.0)
    elif t > 1.0:
        t, s = 1.0, min(max((b - d) / a, 0.0), 1.0)
    return float(np.linalg.norm(w + s * u - t * v))


def link_poses_at(params: RobotParams, q: np.ndarray) -> list[Pose]:
    """World poses of links 0 (base) .. 7 at configuration q [rad] (Pinocchio, FRI joint order)."""
    from anycontact.common.lwr_model import LwrModel

    poses: list[Pose] = [(np.eye(3), np.zeros(3))]
    poses += [(T[:3, :3].copy(), T[:3, 3].copy()) for T in LwrModel(params).link_poses(np.asarray(q, float))]
    return poses


def surface_geometry(params: RobotParams, spec: ContactSpec, R_link: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(point, outward unit normal), both in the link frame, of the contact ``spec`` (module docstring).

    ``R_link``: the link's world rotation at the touch. With ``point_link`` given, the normal is the
    capsule's at that point (the point must lie on one of the link's capsule surfaces).
    """
    caps = [c for c in params.capsules if c.link == spec.link]
    if not caps:
        raise ValueError(f"link {spec.link} has no surface capsule")
    if spec.point_link is not None:
        p = spec.point_link
        best = None
        for cap in caps:
            ab = cap.b - cap.a
            L2 = float(ab @ ab)
            s = 0.0 if L2 < 1e-18 else min(max(float((p - cap.a) @ ab) / L2, 0.0), 1.0)
            foot = cap.a + s * ab
            dist = float(np.linalg.norm(p - foot))
            if best is None or abs(dist - cap.radius) < abs(best[0] - best[2]):
                best = (dist, foot, cap.radius)
        dist, foot, r = best
        if abs(dist - r) > TOUCH_TOLERANCE or dist < 1e-9:
            raise ScenarioGeometryError(
                f"contact on link {spec.link} at t = {spec.t_start:g} s: point_link {list(np.round(p, 4))} is "
                f"{(dist - r) * 1000:+.1f} mm off the link's surface (the hand must touch it)"
            )
        return p.copy(), (p - foot) / dist
    cap = caps[min(spec.capsule, len(caps) - 1)]
    c = cap.a + spec.s * (cap.b - cap.a)
    n = -(R_link.T @ spec.direction)  # facing the hand (link frame)
    axis = cap.b - cap.a
    L = float(np.linalg.norm(axis))
    if L > 1e-9:
        u = axis / L
        perp = n - (n @ u) * u
        if np.linalg.norm(perp) > 0.3:  # the hand comes from the side: cylinder part
            n = perp
        else:  # the push runs along the capsule axis: the hand touches an end cap
            c = cap.b if n @ u > 0 else cap.a
    n = n / np.linalg.norm(n)
    return c + cap.radius * n, n


def hand_centre(point_world: np.ndarray, normal_world: np.ndarray) -> np.ndarray:
    """Centre [m] of the hand sphere touching the surface at ``point_world`` (outward normal)."""
    return point_world + HAND_RADIUS * normal_world


def forearm_segment(hand: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis end points [m] of the forearm behind a hand centred at ``hand`` pushing along ``direction``."""
    start = hand - direction * (0.5 * HAND_RADIUS)
    return start, start - direction * FOREARM_LENGTH


@dataclass(frozen=True)
class ContactCheck:
    """Clearances [m] of one contact's visible human at one robot pose (surface to surface).

    ``hand_other``/``forearm_other``: to the nearest capsule of any other link (incl. the base);
    ``hand_own``: hand to the touched link (0 = touching, < 0 = inside); ``forearm_own``: forearm to
    the touched link; ``approach``: the hand sweeping in along ``direction`` from
    ``PARK_DISTANCE`` away, to any other link; ``floor``: lowest human point above z = 0.
    """

    index: int
    link: int
    t_start: float
    point_world: np.ndarray
    hand_other: float
    hand_other_link: int
    hand_own: float
    forearm_other: float
    forearm_other_link: int
    forearm_own: float
    approach: float
    approach_link: int
    floor: float
    press: float = 1.0  # cosine between the push direction and the inward surface normal

    @property
    def human_other(self) -> float:
        """Smallest clearance of hand or forearm to another link [m]."""
        return min(self.hand_other, self.forearm_other)

    def problems(self, clearance: float = OTHER_LINK_CLEARANCE) -> list[str]:
        """What is wrong (empty: an unambiguous touch), in words with the figures."""
        out = []
        need = f"(needs >= {clearance * 1000:.0f} mm from every other link)"
        for part, v, link in (
            ("hand", self.hand_other, self.hand_other_link),
            ("forearm", self.forearm_other, self.forearm_other_link),
        ):
            if v < 0.0:
                out.append(f"the {part} is {-v * 1000:.1f} mm inside link {link} {need}")
            elif v < clearance:
                out.append(f"the {part} comes within {v * 1000:.1f} mm of link {link} {need}")
        if abs(self.hand_own) > TOUCH_TOLERANCE:
            out.append(f"the hand is {self.hand_own * 1000:+.1f} mm from the touched surface (must touch it)")
        if self.forearm_own < 0.0:
            out.append(f"the forearm cuts {-self.forearm_own * 1000:.1f} mm into the touched link")
        if self.approach < 0.0:
            out.append(f"the approaching hand passes {-self.approach * 1000:.1f} mm through link {self.approach_link}")
        if self.floor < 0.0:
            out.append(f"the human reaches {-self.floor * 1000:.1f} mm below the floor")
        if self.press < MIN_PRESS:
            out.append(
                f"the push runs {np.degrees(np.arccos(np.clip(self.press, -1, 1))):.0f} deg off the inward surface "
                f"normal (at most {np.degrees(np.arccos(MIN_PRESS)):.0f} deg: it must press into the surface)"
            )
        return out

    def describe(self) -> str:
        return (
            f"contact #{self.index} (link {self.link}, t_start = {self.t_start:g} s, point "
            f"{np.round(self.point_world, 3).tolist()} m world)"
        )


def check_contact(params: RobotParams, spec: ContactSpec, poses: list[Pose], index: int = 0) -> ContactCheck:
    """Clearances of the visible human of ``spec`` with the robot at link ``poses`` (links 0..7)."""
    R, o = poses[spec.link]
    pl, nl = surface_geometry(params, spec, R)
    pw, nw = R @ pl + o, R @ nl
    d = spec.direction
    hand = hand_centre(pw, nw)
    fa, fb = forearm_segment(hand, d)
    far = hand - d * PARK_DISTANCE
    best = {"hand_other": (np.inf, -1), "forearm_other": (np.inf, -1), "approach": (np.inf, -1)}
    hand_own = forearm_own = np.inf
    for cap in params.capsules:
        Rc, oc = poses[cap.link]
        a, b = Rc @ cap.a + oc, Rc @ cap.b + oc
        dh = _point_segment_distance(hand, a, b) - cap.radius - HAND_RADIUS
        df = _segment_segment_distance(fa, fb, a, b) - cap.radius - FOREARM_RADIUS
        if cap.link == spec.link:
            hand_own, forearm_own = min(hand_own, dh), min(forearm_own, df)
            continue
        da = _segment_segment_distance(far, hand, a, b) - cap.radius - HAND_RADIUS
        for key, v in (("hand_other", dh), ("forearm_other", df), ("approach", da)):
            if v < best[key][0]:
                best[key] = (v, cap.link)
    floor = min(hand[2] - HAND_RADIUS, far[2] - HAND_RADIUS, min(fa[2], fb[2]) - FOREARM_RADIUS)
    return ContactCheck(
        index=index, link=spec.link, t_start=spec.t_start, point_world=pw,
        hand_other=best["hand_other"][0], hand_other_link=best["hand_other"][1], hand_own=hand_own,
        forearm_other=best["forearm_other"][0], forearm_other_link=best["forearm_other"][1],
        forearm_own=forearm_own, approach=best["approach"][0], approach_link=best["approach"][1], floor=floor,
        press=-float(d @ nw),
    )  # fmt: skip


def check_scenario(scenario: Scenario, params: RobotParams, poses: list[Pose]) -> list[ContactCheck]:
    """:func:`check_contact` for every contact of ``scenario`` at one robot pose."""
    return [check_contact(params, c, poses, i) for i, c in enumerate(scenario.contacts)]


def raise_for_problems(scenario_name: str, checks: list[ContactCheck], where: str) -> None:
    """Raise :class:`ScenarioGeometryError` listing every contact that is not an unambiguous touch."""
    bad = [(c, c.problems()) for c in checks]
    bad = [(c, p) for c, p in bad if p]
    if not bad:
        return
    lines = [f"scenario {scenario_name!r}: {len(bad)} contact(s) a depth camera could not attribute ({where}):"]
    lines += [f"  {c.describe()}: " + "; ".join(p) for c, p in bad]
    raise ScenarioGeometryError("\n".join(lines))


def validate_scenario(scenario: Scenario, params: RobotParams, q: np.ndarray | None = None) -> list[ContactCheck]:
    """Check every contact at configuration ``q`` [rad] (default: the emulator's default start pose,
    ``params.home_q``); raise :class:`ScenarioGeometryError` if any fails. The checks."""
    q = np.asarray(params.home_q if q is None else q, dtype=float)
    checks = check_scenario(scenario, params, link_poses_at(params, q))
    raise_for_problems(scenario.name, checks, f"robot at q = {np.round(np.degrees(q), 1).tolist()} deg")
    return checks


#: :func:`place_hand`'s state: the placed hand centre (3) and direction (3); results
PLACED_SIZE = 6
PLACED_NOTHING, PLACED_MOVED, PLACED_NEW_DIRECTION = 0, 1, 2


@nb.njit(cache=True)
def place_hand(h0, h1, h2, d, placed, mocap_pos, hand_i, forearm_i, hand_pos, forearm_pos):
    """Put the hand centre at (h0, h1, h2) [m, world] and the forearm's axis start half a hand radius
    behind it along −``d`` (:func:`forearm_segment`), into ``hand_pos``, ``forearm_pos`` (in place) and
    the mocap rows ``hand_i``, ``forearm_i`` of ``mocap_pos`` (−1 = no such body). ``placed`` holds
    what was placed last (NaN after a reset): PLACED_NOTHING when neither moved (nothing written),
    PLACED_NEW_DIRECTION when ``d`` changed (the caller sets the forearm's orientation), else PLACED_MOVED."""
    new_dir = not (d[0] == placed[3] and d[1] == placed[4] and d[2] == placed[5])
    if not new_dir and h0 == placed[0] and h1 == placed[1] and h2 == placed[2]:
        return PLACED_NOTHING
    placed[0], placed[1], placed[2] = h0, h1, h2
    if new_dir:
        placed[3], placed[4], placed[5] = d[0], d[1], d[2]
    b = 0.5 * HAND_RADIUS
    hand_pos[0], hand_pos[1], hand_pos[2] = h0, h1, h2
    forearm_pos[0], forearm_pos[1], forearm_pos[2] = h0 - d[0] * b, h1 - d[1] * b, h2 - d[2] * b
    if hand_i >= 0:
        for k in range(3):
            mocap_pos[hand_i, k] = hand_pos[k]
    if forearm_i >= 0:
        for k in range(3):
            mocap_pos[forearm_i, k] = forearm_pos[k]
    return PLACED_NEW_DIRECTION if new_dir else PLACED_MOVED


#: the arrays :func:`place_touching_at` reads from its address table, in table order
#: (the contact point is an argument: the integrator rebinds it to rows of its contact buffer)
TOUCHING_ARRAYS = ("xmat", "normal_hand", "d", "last_hand", "placed", "mocap_pos", "hand_pos", "forearm_pos")


@nb.njit(cache=True)
def place_touching_at(tab, point, body, hand_i, forearm_i):
    """:func:`place_touching_hand` with 8 of its arrays read from the address table ``tab``
    (:data:`TOUCHING_ARRAYS`, one per active contact): two array arguments per period instead of 9."""
    return place_touching_hand(at.f64_2d(tab, 0), body, at.f64_1d(tab, 1), point, at.f64_1d(tab, 2),
                               at.f64_1d(tab, 3), at.f64_1d(tab, 4), at.f64_2d(tab, 5), hand_i, forearm_i,
                               at.f64_1d(tab, 6), at.f64_1d(tab, 7))  # fmt: skip


@nb.njit(cache=True)
def place_touching_hand(xmat, body, normal_hand, point, d, last_hand, placed, mocap_pos, hand_i, forearm_i, hand_pos,
                        forearm_pos):  # fmt: skip
    """The hand touching ``point`` [m, world]: centre = point + R ``normal_hand`` (R = row-major
    ``xmat[body]``, the link's rotation now; ``normal_hand`` = the link-frame normal × hand radius),
    kept in ``last_hand``, then :func:`place_hand`."""
    r = xmat[body]
    n0, n1, n2 = normal_hand[0], normal_hand[1], normal_hand[2]
    h0 = r[0] * n0 + r[1] * n1 + r[2] * n2 + point[0]
    h1 = r[3] * n0 + r[4] * n1 + r[5] * n2 + point[1]
    h2 = r[6] * n0 + r[7] * n1 + r[8] * n2 + point[2]
    last_hand[0], last_hand[1], last_hand[2] = h0, h1, h2
    return place_hand(h0, h1, h2, d, placed, mocap_pos, hand_i, forearm_i, hand_pos, forearm_pos)


#: :func:`approach_touch`'s per-contact constants (:meth:`VirtualHuman._approach_constants`): mode
#: (APPROACH_CAPSULE: surface_geometry's capsule case, from the link's rotation now; APPROACH_FIXED: a
#: ``point_link`` contact, whose point and normal do not depend on the pose), then the capsule's
#: a (3), b (3), radius and the spec's s, then the fixed point (3) and normal (3) in the link frame
AP_MODE, AP_A, AP_B, AP_RADIUS, AP_S, AP_POINT, AP_NORMAL = 0, 1, 4, 7, 8, 9, 12
AP_SIZE = 15
APPROACH_CAPSULE, APPROACH_FIXED = 0.0, 1.0


@nb.njit(cache=True)
def approach_touch(xmat, xpos, body, geo, d, last_hand):
    """Where the hand of a contact that has not started yet would touch: its centre [m, world] into
    ``last_hand`` — :func:`surface_geometry` at the link's rotation now (``xmat[body]``, row-major),
    the point to the world with ``xpos[body]``, then :func:`hand_centre` (the same steps as the
    Python functions, in plain float arithmetic)."""
    r = xmat[body]
    if geo[AP_MODE] == APPROACH_FIXED:
        p0, p1, p2 = geo[AP_POINT], geo[AP_POINT + 1], geo[AP_POINT + 2]
        n0, n1, n2 = geo[AP_NORMAL], geo[AP_NORMAL + 1], geo[AP_NORMAL + 2]
    else:
        a0, a1, a2 = geo[AP_A], geo[AP_A + 1], geo[AP_A + 2]
        b0, b1, b2 = geo[AP_B], geo[AP_B + 1], geo[AP_B + 2]
        s = geo[AP_S]
        c0, c1, c2 = a0 + s * (b0 - a0), a1 + s * (b1 - a1), a2 + s * (b2 - a2)
        # n = -(R^T d): facing the hand, link frame
        n0 = -(r[0] * d[0] + r[3] * d[1] + r[6] * d[2])
        n1 = -(r[1] * d[0] + r[4] * d[1] + r[7] * d[2])
        n2 = -(r[2] * d[0] + r[5] * d[1] + r[8] * d[2])
        x0, x1, x2 = b0 - a0, b1 - a1, b2 - a2
        L = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
        if L > 1e-9:
            u0, u1, u2 = x0 / L, x1 / L, x2 / L
            nu = n0 * u0 + n1 * u1 + n2 * u2
            q0, q1, q2 = n0 - nu * u0, n1 - nu * u1, n2 - nu * u2
            if math.sqrt(q0 * q0 + q1 * q1 + q2 * q2) > 0.3:  # the hand comes from the side: cylinder part
                n0, n1, n2 = q0, q1, q2
            elif nu > 0:  # along the capsule axis: an end cap
                c0, c1, c2 = b0, b1, b2
            else:
                c0, c1, c2 = a0, a1, a2
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
        rad = geo[AP_RADIUS]
        p0, p1, p2 = c0 + rad * n0, c1 + rad * n1, c2 + rad * n2
    o = xpos[body]
    for k in range(3):
        pw = r[3 * k] * p0 + r[3 * k + 1] * p1 + r[3 * k + 2] * p2 + o[k]
        nw = r[3 * k] * n0 + r[3 * k + 1] * n1 + r[3 * k + 2] * n2
        last_hand[k] = pw + HAND_RADIUS * nw


@nb.njit(cache=True)
def place_hand_behind(touch, d, gap, placed, mocap_pos, hand_i, forearm_i, hand_pos, forearm_pos):
    """:func:`place_hand` with the hand centre ``gap`` [m] behind ``touch`` along −``d`` (approach,
    withdrawal): touch − d·gap, as numpy's ``touch - d * gap``."""
    if gap != 0.0:
        return place_hand(touch[0] - d[0] * gap, touch[1] - d[1] * gap, touch[2] - d[2] * gap, d, placed, mocap_pos,
                          hand_i, forearm_i, hand_pos, forearm_pos)  # fmt: skip
    return place_hand(touch[0], touch[1], touch[2], d, placed, mocap_pos, hand_i, forearm_i, hand_pos, forearm_pos)


class ActiveContact:
    """Run-time state of one contact: its point and normal on the link and its current force."""

    def __init__(
        self, spec: ContactSpec, point_link: np.ndarray, normal_link: np.ndarray, point_world: np.ndarray
    ) -> None:
        self.spec = spec
        self.link = spec.link
        self.point_link = point_link
        self.normal_link = normal_link
        self.touch_world = point_world.copy()  # where the hand touched at t_start
        self.point_world = point_world.copy()
        self.force_world = np.zeros(3)
        self.touch_along_d = float(point_world @ spec.direction)
        self.until = spec.t_end + 1e-12  # [s] active while t <= until
        # plain floats for the per-period hand placement (a numpy call costs far more than the arithmetic)
        self.normal_hand = tuple(float(x) * HAND_RADIUS for x in normal_link)  # hand radius along the normal
        self.direction = tuple(float(x) for x in spec.direction)
        self.normal_hand_array = np.array(self.normal_hand)  # the same for the compiled placement
        #: place_touching_at's address table once the hand was placed on this contact (VirtualHuman.update)
        self.visual_table: np.ndarray | None = None
        self.visual_arrays: AddressTable | None = None  # the AddressTable behind it (keeps its arrays alive)
        self.body = -1  # the link's MuJoCo body id (set with visual_table)


#: :attr:`VirtualHuman._still` for the hand parked where it is (no contact touched since the reset)
_STILL_PARKED = -1.0


class VirtualHuman:
    """Applies a scenario's contact forces to an :class:`~anycontact.hal.sim.physics.ElasticArm`.

    The contact geometry (:func:`check_contact`) is checked at the arm's pose when the scenario is
    given (:meth:`reset`: the emulator's reset at q0, or ``set_scenario``) — a failure there
    follows ``Scenario.geometry`` ("strict" raises) — and again when each contact starts (the arm
    may have moved under the controller): a failure then is recorded, never raised, so that a
    running emulated KRC does not die mid-run. ``load_checks`` keeps the load-time figures,
    ``geometry_problems`` the messages of every recorded failure.
    """

    def __init__(self, scenario: Scenario | None, params: RobotParams, arm, visual: bool = True) -> None:
        self.scenario = scenario or Scenario(name="none")
        self.visual = bool(visual)  # False: never move the hand/forearm bodies (nobody renders)
        self.params = params
        self.arm = arm
        m = arm.model
        self._hand_mocap = self._mocap_id(m, "hand")
        self._forearm_mocap = self._mocap_id(m, "forearm")
        self.active: list[ActiveContact] = []
        self._next = 0  # index of the next contact to activate
        self._vel6 = np.zeros(6)
        self._pw = np.zeros(3)
        self.hand_pos = np.array([1.2, -1.2, 0.3])
        self.hand_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self.forearm_pos = self.hand_pos + np.array([0.0, 0.0, HAND_RADIUS])
        self.forearm_quat = np.array([1.0, 0.0, 0.0, 0.0])
        self._last_visual_hand: np.ndarray | None = None  # hand centre at the last touch
        self._last_visual_dir = np.array([0.0, 1.0, 0.0])
        self._parked_dir = np.array([0.0, 1.0, 0.0])
        # what the mocap bodies show now: hand centre, direction [m, unit]; NaN = nothing placed yet
        self._placed = np.full(PLACED_SIZE, np.nan)
        self._last_dir_source: np.ndarray | None = None  # the array _last_visual_dir was copied from
        #: the hand's last placement while nobody is near changed nothing: the hand gap [m] it was
        #: placed at behind the last touch (withdrawn), or _STILL_PARKED (parked where it was); the
        #: same placement again would change nothing either (no other placement ran since: each
        #: clears it), so :meth:`_place_visuals` skips its compiled call. None: not known
        self._still: float | None = None
        # views on MjData's arrays, taken once (each attribute access builds a new numpy view)
        self._xmat, self._mocap_pos, self._mocap_quat = arm.data.xmat, arm.data.mocap_pos, arm.data.mocap_quat
        self._xpos = arm.data.xpos
        self._approach_geo: dict[int, tuple[np.ndarray, ContactSpec]] = {}  # _approach_constants' cache
        self.load_checks: list[ContactCheck] = []
        self.geometry_problems: list[str] = []
        # load the compiled hand placement now (numba's cache), not in a real-time run's first push
        z3, scratch = np.zeros(3), np.full(PLACED_SIZE, np.nan)
        place_touching_hand(self._xmat, 0, z3, z3, self._parked_dir, np.zeros(3), scratch, np.zeros((1, 3)), -1, -1,
                            np.zeros(3), np.zeros(3))  # fmt: skip
        place_hand(0.0, 0.0, 0.0, self._parked_dir, scratch, np.zeros((1, 3)), -1, -1, np.zeros(3), np.zeros(3))
        warm = np.zeros(AP_SIZE)
        warm[AP_MODE] = APPROACH_FIXED
        approach_touch(self._xmat, self._xpos, 0, warm, self._parked_dir, np.zeros(3))
        place_hand_behind(z3, self._parked_dir, 0.1, scratch, np.zeros((1, 3)), -1, -1, np.zeros(3), np.zeros(3))
        place_touching_at(AddressTable((self._xmat, z3, self._parked_dir, np.zeros(3), scratch, np.zeros((1, 3)),
                                        np.zeros(3), np.zeros(3)), "f" * len(TOUCHING_ARRAYS)).table, z3, 0, -1, -1)

    @staticmethod
    def _mocap_id(m: mujoco.MjModel, name: str) -> int:
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        return int(m.body_mocapid[b]) if b >= 0 else -1

    def reset(self) -> None:
        """Forget the run; check the scenario's contact geometry at the arm's current pose."""
        self.active.clear()
        self._next = 0
        self._last_visual_hand = None
        self._placed[:] = np.nan
        self._still = None
        self._last_dir_source = None
        self._approach_geo.clear()
        self.geometry_problems = []
        self.load_checks = []
        sc = self.scenario
        if sc.geometry != "off" and sc.contacts:
            self.load_checks = check_scenario(sc, self.params, self.link_poses())
            self._handle(self.load_checks, "at the arm's pose when the scenario was set")

    def _handle(self, checks: list[ContactCheck], where: str) -> None:
        if self.scenario.geometry == "strict":
            raise_for_problems(self.scenario.name, checks, where)
        for c in checks:
            p = c.problems()
            if p:
                self.geometry_problems.append(f"{c.describe()} {where}: " + "; ".join(p))

    # -- contact geometry ---------------------------------------------------------------------
    def link_poses(self) -> list[Pose]:
        """World poses (R, o) of links 0..7 from the arm's current MuJoCo kinematics (copies)."""
        d = self.arm.data
        poses: list[Pose] = [(np.eye(3), np.zeros(3))]
        for b in self.arm.link_body_ids:
            poses.append((d.xmat[b].reshape(3, 3).copy(), d.xpos[b].copy()))
        return poses

    def contact_geometry(self, spec: ContactSpec) -> tuple[np.ndarray, np.ndarray]:
        """(point, outward normal) in the link frame for the arm's current pose (module docstring)."""
        R = self.arm.data.xmat[self.arm.link_body_ids[spec.link - 1]].reshape(3, 3)
        return surface_geometry(self.params, spec, R)

    def contact_point_link(self, spec: ContactSpec) -> np.ndarray:
        """The contact point in the link frame for the arm's current pose (module docstring)."""
        return self.contact_geometry(spec)[0]

    def _world(self, link: int, p_link: np.ndarray, out: np.ndarray) -> np.ndarray:
        b = self.arm.link_body_ids[link - 1]
        d = self.arm.data
        out[:] = d.xmat[b].reshape(3, 3) @ p_link + d.xpos[b]
        return out

    # -- per FRI period ------------------------------------------------------------------------
    def update(self, t: float, defer_touching: bool = False) -> ActiveContact | None:
        """Activate / retire contacts at KRC time ``t`` and place the visual hand and forearm.

        ``defer_touching``: when the hand stays on the contact it was placed on last period (the one
        compiled placement, :func:`place_touching_at`), leave that to the caller and return the contact:
        the caller places it before the period's physics, with :meth:`place_touching` or in its own
        compiled call (:attr:`mocap_ids`, then :meth:`touching_placed`). Otherwise None."""
        contacts = self.scenario.contacts
        while self._next < len(contacts) and contacts[self._next].t_start <= t + 1e-12:
            spec = contacts[self._next]
            if self.scenario.geometry != "off":  # the arm may have moved since the scenario was set
                # recorded, never raised: the pose now is the controller's doing, and a running KRC
                # must not die mid-run (the rejection is the check when the scenario is set)
                check = check_contact(self.params, spec, self.link_poses(), self._next)
                problems = check.problems()
                if problems:
                    where = f"when its hand was placed at t = {t:.3f} s"
                    self.geometry_problems.append(f"{check.describe()} {where}: " + "; ".join(problems))
            pl, nl = self.contact_geometry(spec)
            self.active.append(ActiveContact(spec, pl, nl, self._world(spec.link, pl, np.zeros(3))))
            self._next += 1
        active = self.active
        for a in active:
            if not t <= a.until:  # one retires: the list is rebuilt only then
                active = self.active = [a for a in active if t <= a.until]
                break
        if self.visual:
            if active:
                self._still = None  # a contact's placement follows (deferred or not)
            tab = active[0].visual_table if active else None
            if tab is None:
                self._place_visuals(t)
            elif defer_touching:
                return active[0]
            else:  # the hand stays on the contact it was placed on last period: one compiled call
                self.place_touching(active[0])
        return None

    def place_touching(self, a: ActiveContact) -> None:
        """The hand on ``a``, the contact it was placed on last period (what :meth:`update` deferred)."""
        self.touching_placed(a, place_touching_at(a.visual_table, a.point_world, a.body, self._hand_mocap,
                                                  self._forearm_mocap))  # fmt: skip

    @property
    def mocap_ids(self) -> tuple[int, int]:
        """The hand's and the forearm's mocap indices (-1: not in the model): with a deferred contact's
        ``visual_table``, ``point_world`` and ``body``, :func:`place_touching_at`'s arguments."""
        return self._hand_mocap, self._forearm_mocap

    def touching_placed(self, a: ActiveContact, moved: int) -> None:
        """After :func:`place_touching_at` placed the hand on ``a``: ``moved`` is what it returned."""
        if moved == PLACED_NEW_DIRECTION:
            self._orient(a.spec.direction)

    def _place_visuals(self, t: float) -> None:
        if self.active:
            self._place_touching(self.active[0])
            return
        contacts = self.scenario.contacts
        nxt = contacts[self._next] if self._next < len(contacts) else None
        if nxt is not None and t >= nxt.t_start - nxt.approach_s:
            self._still = None  # the hand follows the link: it moves every period
            withdrawn = False
            if self._last_visual_hand is None:
                self._last_visual_hand = np.zeros(3)
            touch, d = self._last_visual_hand, nxt.direction
            # the hand where it would touch at the link's pose now (one compiled call, not surface_geometry's numpy)
            approach_touch(self._xmat, self._xpos, self.arm.link_body_ids[nxt.link - 1],
                           self._approach_constants(nxt), d, touch)  # fmt: skip
            frac = (nxt.t_start - t) / nxt.approach_s if nxt.approach_s > 0 else 0.0
            gap = PARK_DISTANCE * min(max(frac, 0.0), 1.0)
        elif self._last_visual_hand is not None:
            touch, d = self._last_visual_hand, self._last_visual_dir
            last = contacts[self._next - 1] if self._next > 0 else None
            frac = (t - last.t_end) / last.approach_s if last is not None and last.approach_s > 0 else 1.0
            gap = PARK_DISTANCE * min(max(frac, 0.0), 1.0)
            if self._still == gap:  # withdrawn and placed at this gap already: nothing would move
                return
            withdrawn = True
        else:
            touch, d, gap = None, None, PARK_DISTANCE
        if touch is None:
            if self._still != _STILL_PARKED:
                still = self._set_mocap(self.hand_pos, self._parked_dir) == PLACED_NOTHING
                self._still = _STILL_PARKED if still else None
            return
        if self._last_visual_hand is None:
            self._last_visual_hand = np.zeros(3)
        if touch is not self._last_visual_hand:
            self._last_visual_hand[:] = touch
        if d is not self._last_visual_dir and d is not self._last_dir_source:  # a new direction: keep a copy
            self._last_visual_dir = d.copy()
            self._last_dir_source = d
        moved = place_hand_behind(touch, d, gap, self._placed, self._mocap_pos, self._hand_mocap, self._forearm_mocap,
                                  self.hand_pos, self.forearm_pos)  # fmt: skip
        if moved == PLACED_NEW_DIRECTION:
            self._orient(d)
        # withdrawn (not approaching): the same gap next period changes nothing if this one changed nothing
        self._still = gap if withdrawn and moved == PLACED_NOTHING else None

    def _approach_constants(self, spec: ContactSpec) -> np.ndarray:
        """:func:`approach_touch`'s constants for ``spec`` (:data:`AP_SIZE`), built on its first approach
        period and kept until the scenario is reset."""
        geo = self._approach_geo.get(id(spec))
        if geo is not None and geo[1] is spec:
            return geo[0]
        out = np.zeros(AP_SIZE)
        if spec.point_link is not None:  # independent of the pose (surface_geometry checks the point once)
            pl, nl = surface_geometry(self.params, spec, np.eye(3))
            out[AP_MODE] = APPROACH_FIXED
            out[AP_POINT : AP_POINT + 3], out[AP_NORMAL : AP_NORMAL + 3] = pl, nl
        else:
            caps = [c for c in self.params.capsules if c.link == spec.link]
            if not caps:
                raise ValueError(f"link {spec.link} has no surface capsule")
            cap = caps[min(spec.capsule, len(caps) - 1)]
            out[AP_MODE] = APPROACH_CAPSULE
            out[AP_A : AP_A + 3], out[AP_B : AP_B + 3] = cap.a, cap.b
            out[AP_RADIUS], out[AP_S] = cap.radius, spec.s
        self._approach_geo[id(spec)] = (out, spec)
        return out

    def _place_touching(self, a: ActiveContact) -> None:
        """The hand on contact ``a`` (hand_centre(point, R n) with the link's rotation R now), the
        forearm behind it: the every-period case of :meth:`_place_visuals`, one compiled call."""
        if self._last_visual_hand is None:
            self._last_visual_hand = np.zeros(3)
        d = a.spec.direction
        if d is not self._last_visual_dir and d is not self._last_dir_source:  # a new direction: keep a copy
            self._last_visual_dir = d.copy()
            self._last_dir_source = d
        moved = place_touching_hand(self._xmat, self.arm.link_body_ids[a.link - 1], a.normal_hand_array, a.point_world,
                                    d, self._last_visual_hand, self._placed, self._mocap_pos, self._hand_mocap,
                                    self._forearm_mocap, self.hand_pos, self.forearm_pos)  # fmt: skip
        if moved == PLACED_NEW_DIRECTION:
            self._orient(d)
        # from the next period on update() places this hand through one address table (every array
        # in it is updated in place only; the contact and its table are dropped when it retires or at reset)
        a.body = int(self.arm.link_body_ids[a.link - 1])
        a.visual_arrays = AddressTable((self._xmat, a.normal_hand_array, d, self._last_visual_hand,
                                        self._placed, self._mocap_pos, self.hand_pos, self.forearm_pos),
                                       "f" * len(TOUCHING_ARRAYS))  # fmt: skip
        a.visual_table = a.visual_arrays.table

    def _set_mocap(self, hand: np.ndarray, d: np.ndarray) -> int:
        """Place the hand centre at ``hand`` and the forearm behind it along −``d`` (skipped when nothing
        moved); what :func:`place_hand` returned."""
        moved = place_hand(hand[0], hand[1], hand[2], d, self._placed, self._mocap_pos, self._hand_mocap,
                           self._forearm_mocap, self.hand_pos, self.forearm_pos)  # fmt: skip
        if moved == PLACED_NEW_DIRECTION:
            self._orient(d)
        return moved

    def _orient(self, d: np.ndarray) -> None:
        """The forearm's orientation for a new direction ``d`` (the hand's never changes); a reset
        clears the placed direction, so it is set again after one."""
        self.forearm_quat = _quat_z_to(-np.asarray(d, dtype=float))
        if self._hand_mocap >= 0:
            self._mocap_quat[self._hand_mocap] = self.hand_quat
        if self._forearm_mocap >= 0:
            self._mocap_quat[self._forearm_mocap] = self.forearm_quat

    # -- per physics step ----------------------------------------------------------------------
    def apply(self, t: float) -> None:
        """Compute each active contact's force at time ``t`` and add it to the arm (xfrc_applied)."""
        if not self.active:
            return
        arm = self.arm
        arm.clear_external()
        for a in self.active:
            spec = a.spec
            d = spec.direction
            self._world(a.link, a.point_link, a.point_world)
            e = spec.envelope(t)
            if spec.profile == "force":
                mag = spec.force * e
            else:
                b = int(arm.link_body_ids[a.link - 1])
                mujoco.mj_objectVelocity(arm.model, arm.data, mujoco.mjtObj.mjOBJ_XBODY, b, self._vel6, 0)
                # world-aligned velocity of the body frame origin (xpos), then of the point: v + w x (p - xpos)
                o, pw, vel = arm.data.xpos[b], a.point_world, self._vel6
                wx = cross3(vel[0:3], (pw[0] - o[0], pw[1] - o[1], pw[2] - o[2]))
                v_d = (vel[3] + wx[0]) * d[0] + (vel[4] + wx[1]) * d[1] + (vel[5] + wx[2]) * d[2]
                depth = a.touch_along_d + spec.depth * e - (pw[0] * d[0] + pw[1] * d[1] + pw[2] * d[2])
                mag = spec.stiffness * depth - spec.damping * v_d if depth > 0.0 else 0.0
                mag = max(mag, 0.0)
            np.multiply(spec.direction, mag, out=a.force_world)
            if mag != 0.0:
                arm.apply_point_force(a.link, a.point_world, a.force_world)

    @property
    def in_contact(self) -> bool:
        return any(np.any(a.force_world != 0.0) for a in self.active)
