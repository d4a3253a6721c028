"""The configuration of one emulated robot (:class:`EmulatorConfig`), with its checks."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from anycontact.hal import krl_channel as kc
from anycontact.hal.interface import Strategy
from anycontact.hal.sim.fri_timing import QualityThresholds
from anycontact.hal.sim.integrators import INTEGRATORS

#: [s] the FRI sample period used when none is configured (the deploy profiles' 5 ms)
DEFAULT_PERIOD_S = 0.005


@dataclass
class EmulatorConfig:
    """Everything that makes one emulated robot; ``None`` values come from the parameter file.

    Units: s, rad, Nm. ``q0`` is the start configuration (default: the parameter file's
    damping reference pose, 0/30/0/-60/0/60/0 deg).
    """

    period_s: float = DEFAULT_PERIOD_S  # FRI sample period (1..100 ms)
    physics_dt: float = 2.5e-4  # see hal/sim/physics.py
    seed: int = 0
    q0: tuple[float, ...] | None = None  # [rad]
    robot: str = "lwr4"  # common/robots/<robot>.toml
    # model mismatch: physics masses = nominal * scale; explicit scale wins over the seeded draw
    mass_scale: tuple[float, ...] | None = None
    mass_mismatch_std: float = 0.0  # > 0: scale ~ N(1, std) per link, seeded
    friction_scale: float = 1.0  # motor friction = published values * scale
    #: the torque loop's friction observer [Hz], 0 = no friction compensation; None = the parameter file's
    friction_observer_hz: float | None = None
    torque_derivative_gain: float | None = None  # K_S [s] of the torque loop; None = parameter file
    torque_loop_hz: float | None = None  # torque-loop rate; None = parameter file (4 kHz = every step)
    # sensors
    encoder_resolution: float | None = None  # [rad]
    encoder_noise_std: float | None = None  # [rad]
    torque_noise_std: float | None = None  # [Nm]
    torque_bias: tuple[float, ...] | None = None  # [Nm]
    # KRC controllers
    position_stiffness: float = 5000.0  # [Nm/rad] strategy 10 / holds
    position_damping: float = 0.7  # normalized
    impedance_default_stiffness: float = 1000.0  # [Nm/rad] strategy 30 until JNTSTIFF is commanded
    impedance_default_damping: float = 0.7
    initial_strategy: int = int(Strategy.JOINT_POSITION)
    est_ext_gain: float = 25.0  # [1/s] K_I of the KRC's own residual
    # strategy 20 until CARTSTIFF / CARTDAMP are commanded (KUKA's example values), FRI layout
    # [X, Y, Z, A(Rz), B(Ry), C(Rx)] [N/m, Nm/rad] and normalized damping
    cartesian_default_stiffness: tuple[float, ...] = (2000.0, 2000.0, 2000.0, 200.0, 200.0, 200.0)
    cartesian_default_damping: float = 0.7
    # strategy 20's null-space joint spring (ASSUMED, KUKA does not publish it) [Nm/rad], damping ratio
    cartesian_nullspace_stiffness: float = 20.0
    cartesian_nullspace_damping: float = 0.7
    # FRI
    quality: QualityThresholds = field(default_factory=QualityThresholds)
    start_quality_hold_s: float = kc.START_QUALITY_HOLD_S
    krl_wait_timeout_s: float = kc.WAIT_TIMEOUT_S
    auto_open: bool = True  # the KRL program runs friOpen at reset
    # human
    scenario: str | None = None  # name in hal/sim/scenarios or a path; None = nobody
    human_rate_hz: float = 1000.0  # contact forces re-evaluated at this rate (zero-order hold between)
    human_visual: bool = True  # place the hand/forearm bodies for a depth camera (False: skip)
    # "compiled" (default): one numba call per period; "reference": the Python loop around mj_step
    integrator: str = "compiled"

    @classmethod
    def from_dict(cls, d: dict) -> EmulatorConfig:
        """Build from a plain dict (e.g. a TOML table); unknown keys are an error.

        Besides the fields: ``q0_deg`` (start configuration in degrees) and ``quality`` as a table
        of :class:`QualityThresholds` fields.
        """
        d = dict(d)
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names - {"q0_deg"}
        if unknown:
            raise ValueError(f"EmulatorConfig: unknown keys {sorted(unknown)}")
        if isinstance(d.get("quality"), dict):
            d["quality"] = QualityThresholds.from_dict(d["quality"])
        if "q0_deg" in d:  # convenience for hand-written TOML: degrees, converted here
            if d.get("q0") is not None:
                raise ValueError("EmulatorConfig: give q0 [rad] or q0_deg, not both")
            d["q0"] = tuple(np.radians(np.asarray(d.pop("q0_deg"), dtype=float)))
        for k in ("q0", "mass_scale", "torque_bias", "cartesian_default_stiffness"):
            if d.get(k) is not None:
                d[k] = tuple(float(x) for x in d[k])
        cfg = cls(**d)
        cfg.validate()
        return cfg

    def validate(self, n_joints: int | None = None) -> None:
        """Raise ValueError for an impossible configuration; per-joint tuples must have ``n_joints``
        values (the robot's, checked again by the emulator once the parameter file is read)."""
        if n_joints is not None:
            for k in ("q0", "mass_scale", "torque_bias"):
                v = getattr(self, k)
                if v is not None and len(v) != n_joints:
                    raise ValueError(f"EmulatorConfig.{k} needs {n_joints} values, got {len(v)}")
        if len(self.cartesian_default_stiffness) != 6:
            raise ValueError("EmulatorConfig.cartesian_default_stiffness needs 6 values (FRI layout)")
        if not 0.001 - 1e-12 <= self.period_s <= 0.1 + 1e-12:
            raise ValueError("period_s must be within 1..100 ms")
        ratio = self.period_s / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError("period_s must be an integer multiple of physics_dt")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")
        if self.physics_dt > 3e-4:
            raise ValueError("physics_dt > 0.3 ms is unstable for the wrist's elastic mode (see physics.py)")
