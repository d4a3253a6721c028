"""The four experiments of section V as data: controller configuration, human contacts, checks.

One :class:`Experiment` runs unchanged on every backend (rigid reference plant, in-process
emulator, full stack): the human is a list of contacts in the emulator's scenario schema
(``hal/sim/human.py``), the controller a validated change request (``anycontact.common.control.gains``).

Start pose: the robot's home pose (``[poses] home_deg`` of its parameter file), on the LWR 4
q0 = (0, 30, 0, −60, 0, 60, 0) deg (the emulator's default): the arm leans towards −X, the wrist
(link 6) at about (−0.59, 0, 0.66) m. World frame = robot base, z up. The robot is a run's choice
(``anycontact experiment --robot``, default lwr4); the LBR iiwa 7's home pose is the same arm shape
(its A2, A4, A6 turn the other way), so the pushes' world directions stay valid.

Paper vs. here
--------------
- V-C: with the stable force-error sign (``common/control/laws.py``) the robot drifts along
  −Y (away from where the +Y reference would be felt); the paper shows +Y. Same phenomenon.
- V-D: the paper pushes on links 3, 5, 6; so do we (link 5 with a slowly receding hand).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from anycontact.common.control.safety import SafetyConfig

Q0_DEG = (0.0, 30.0, 0.0, -60.0, 0.0, 60.0, 0.0)
PAPER_IMPEDANCE = {"K_p": 500.0, "K_d": 80.0, "K_N": 20.0}
PAPER_FORCE = {"K_d": 10.5, "K_f": 4.1, "K_N": 15.0}
#: the workspace box of the force experiments: around the start pose, ±0.3 m sideways
FORCE_BOX = SafetyConfig(box_min=(-0.9, -0.3, 0.2), box_max=(0.1, 0.3, 1.2), v_max=1.0)


@dataclass(frozen=True)
class Experiment:
    name: str
    section: str
    title: str
    request: dict[str, Any]  # controller change request (mode + gains)
    contacts: tuple[dict[str, Any], ...]  # human contacts, emulator scenario schema
    duration_s: float
    third_panel: str  # "error" (position error) | "velocity" (contact velocity)
    force_panel: str  # "components" | "modulus"
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    q0_deg: tuple[float, ...] | None = None  # None: the robot's home pose

    def start_deg(self, params: Any) -> tuple[float, ...]:
        """The start pose [deg] on the robot of ``params`` (a RobotParams)."""
        if self.q0_deg is not None:
            return tuple(self.q0_deg)
        return tuple(float(x) for x in np.degrees(params.home_q))

    def scenario_dict(self) -> dict[str, Any]:
        """The human as an emulator scenario document (``anycontact.hal.sim.human.Scenario.from_dict``)."""
        contacts = [dict(c) for c in self.contacts]
        return {"name": f"experiment_{self.name}", "description": self.title, "contact": contacts}

    def for_robot(self, params: Any) -> Experiment:
        """This experiment on the robot of ``params``: its start pose fixed (:meth:`start_deg`), each contact
        placed where the robot's parameter file says (``[experiments] contact_s``) and the gains of its mode
        that the file sets (``[experiments.impedance]`` / ``[experiments.force]``) replacing the paper's."""
        where = dict(params.experiment_contact_s)
        contacts = tuple({**c, "s": where[c["link"]]} if c["link"] in where else dict(c) for c in self.contacts)
        request = {k: dict(v) if isinstance(v, dict) else v for k, v in self.request.items()}
        mode = request.get("mode")
        for m, gain, value in params.experiment_gains:
            if m == mode:
                request[m][gain] = value
        return replace(self, contacts=contacts, q0_deg=self.start_deg(params), request=request)


def _push(link: int, t: float, d, force: float, hold: float = 2.5, ramp: float = 0.4, release: float = 0.4, **kw):
    return {"link": link, "t_start": t, "direction": list(d), "profile": "force", "force": force,
            "ramp_s": ramp, "hold_s": hold, "release_s": release, **kw}


def _hand(link: int, t: float, d, depth: float, hold: float, ramp: float = 0.3, release: float = 0.3, **kw):
    return {"link": link, "t_start": t, "direction": list(d), "profile": "spring", "depth": depth,
            "ramp_s": ramp, "hold_s": hold, "release_s": release, **{"stiffness": 2000.0, "damping": 40.0, **kw}}


#: a human hand for the force experiments: 500 N/m, 30 N s/m (relaxed human arms: a few hundred
#: to ~1000 N/m). With K_f = 4.1, K_d = 10.5 the force loop's bandwidth is K_f k / K_d ≈ 200 1/s;
#: with a 2000 N/m hand (≈ 780 1/s) it is far above the estimator's K_I = 50 1/s and the loop
#: chatters on the emulator (overshoot, contact lost: measured).
SOFT_HAND = {"stiffness": 500.0, "damping": 30.0}

NATURAL = Experiment(
    name="natural-inertia", section="V-A", title="Contact impedance, natural contact inertia (Fig. 5)",
    request={"mode": "impedance", "impedance": {**PAPER_IMPEDANCE, "M_d": "natural"}},
    # push directions with a well-conditioned contact Jacobian: pushed *down*, the link-4 point near
    # the elbow is nearly singular (σ_min ≈ 0.06 m, natural inertia ≈ 96 kg, ζ ≈ 0.18) and its
    # release drives the elbow beyond its speed limit (the guard trips, as it must)
    contacts=(
        _push(6, 1.0, (0, 1, 0), 12.0, hold=3.0),
        _push(4, 6.0, (0, -1, 0), 10.0, hold=3.0, s=0.5),  # -y: clear of link 3 (anycontact.hal.sim.human check)
        _push(5, 11.0, (0, 0, -1), 10.0, hold=3.0),
    ),
    duration_s=16.0, third_panel="error", force_panel="components",
)

MODIFIED = Experiment(
    name="modified-inertia", section="V-B", title="Contact impedance, M_d = diag(20, 3, 10) (Fig. 6)",
    request={"mode": "impedance", "impedance": {**PAPER_IMPEDANCE, "M_d": [20.0, 3.0, 10.0]}},
    contacts=(  # always link 6; sudden release (20 ms) so the free response shows eq. (13)
        _push(6, 1.0, (1, 0, 0), 10.0, hold=2.0, release=0.02),
        _push(6, 5.5, (0, 1, 0), 10.0, hold=2.0, release=0.02),
        _push(6, 10.0, (0, 0, -1), 10.0, hold=2.0, release=0.02),
    ),
    duration_s=14.5, third_panel="error", force_panel="components",
)

DRIFT = Experiment(
    name="force-drift", section="V-C", title="Contact force control, F_d = (0, 15, 0): drift (Fig. 8)",
    request={"mode": "force", "force": {**PAPER_FORCE, "F_d": [0.0, 15.0, 0.0], "compatible": False}},
    contacts=(
        _hand(6, 1.0, (0, 1, 0), depth=0.04, hold=3.0, **SOFT_HAND),  # along Y: regulated to 15 N
        # along X, the hand keeps up with the retracting arm (12 cm in 0.4 s), then withdraws: Y is
        # left unopposed and the arm drifts along it until the guard brakes it
        _hand(6, 6.0, (1, 0, 0), depth=0.12, hold=0.2, ramp=0.4, release=0.3, stiffness=1000.0),
    ),
    duration_s=9.0, third_panel="velocity", force_panel="modulus", safety=FORCE_BOX,
)

COMPATIBLE = Experiment(
    name="force-compatible", section="V-D",
    title="Contact force control with task compatibility, |F_d| = 15 N (Fig. 9)",
    request={"mode": "force", "force": {**PAPER_FORCE, "compatible": True, "F_norm": 15.0}},
    # link 3 is rank 2 at q0: pushed along X (s = 0.8, the best-conditioned side) the estimate
    # misses the force component in the null space of J_cᵀ, so |F̂| = 15 N while |F| is larger
    contacts=(
        # (its transient on the emulator takes ~2.5 s to settle below 0.5 N: a 4 s hold)
        _hand(3, 1.0, (1, 0, 0), depth=0.04, hold=4.0, s=0.4, **SOFT_HAND),  # s 0.4: clear of link 4
        # link 5: pushed, held, then the hand recedes slowly (3 s) and the arm follows it. Down and
        # towards -X, where the arm is well conditioned (LWR 4 at q0, s 0.5: force-loop inertia
        # Λ_d = 1/(dᵀ J_c M⁻¹ J_cᵀ d) 8.9 kg, lever arm σ_d = 1/√(dᵀ (J_c J_cᵀ)⁻¹ d) 0.70 m, still
        # 0.68 m after following 4 cm). The earlier (0.6, 0, -0.8) pushed along J_c's weakest
        # direction: Λ_d 54 kg (the soft-hand loop rang at ~1 Hz for seconds after any disturbance,
        # e.g. a burst of robot fallbacks), σ_d 0.13 m (residual noise x 7.7 on F̂: 0.45 of 0.5 N in
        # lock step), and following the hand drove σ_3 below the estimator's 7 cm: rank 2 at
        # t = 11.5 s, F̂ 15 -> 4.7 N while the true force stayed 15 N, the law pushed, the guard
        # tripped at 1 m/s (stack, real time).
        _hand(5, 6.5, (-0.6, 0, -0.8), depth=0.04, hold=2.0, release=3.0, **SOFT_HAND),
        _hand(6, 13.0, (0, 0, -1), depth=0.04, hold=2.5, **SOFT_HAND),
    ),
    duration_s=17.0, third_panel="velocity", force_panel="modulus", safety=FORCE_BOX,
)

EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (NATURAL, MODIFIED, DRIFT, COMPATIBLE)}


def contact_windows(exp: Experiment) -> list[tuple[float, float, float, float]]:
    """Per contact: (t_start, end of ramp, end of hold, end of release) [s]."""
    out = []
    for c in exp.contacts:
        t0 = float(c["t_start"])
        r, h, rel = float(c.get("ramp_s", 0.3)), float(c.get("hold_s", 2.0)), float(c.get("release_s", 0.3))
        out.append((t0, t0 + r, t0 + r + h, t0 + r + h + rel))
    return out


Check = Callable[..., dict[str, Any]]
