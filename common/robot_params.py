"""Load the robot-parameter file (``common/robots/<name>.toml``) into typed, read-only arrays.

This is the only reader of the parameter file; every other module (Pinocchio model, MuJoCo
emulator model, limits checks, perception capsules) takes a :class:`RobotParams`.
Joint order is FRI's (A1, A2, E1, A3, A4, A5, A6). Units: m, rad, kg, s, N, Nm.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from anycontact.common.compat import tomllib

ROBOTS_DIR = Path(__file__).resolve().parent / "robots"


def _ro(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _arr(x: object, shape: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != shape:
        raise ValueError(f"robot parameter has shape {a.shape}, expected {shape}")
    return _ro(a)


def rot_x(deg: float) -> np.ndarray:
    """Rotation matrix about x by ``deg`` degrees."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@dataclass(frozen=True)
class Capsule:
    """A link-surface capsule: the segment a->b (link frame, m) swept by a sphere of ``radius``."""

    link: int  # 0 = base, 1..7 = link after joint 1..7
    a: np.ndarray
    b: np.ndarray
    radius: float


@dataclass(frozen=True)
class RobotParams:
    """Everything the project knows about one robot, in URDF link frames.

    Link i (1..7) is the body moved by joint i; its frame sits at joint i's axis origin.
    ``com`` and ``inertia`` are the link's centre of mass and inertia about the centre of mass,
    both in link frame i, already converted from the DH frames of the identification.
    """

    name: str
    gravity: float
    joint_names: tuple[str, ...]
    z_offset: np.ndarray  # (7,) [m] parent link frame -> joint i origin, along parent z
    flange_z_offset: float  # [m]
    axis: np.ndarray  # (7, 3) unit joint axes in link frame i
    q_min: np.ndarray  # (7,) [rad]
    q_max: np.ndarray  # (7,) [rad]
    qd_max: np.ndarray  # (7,) [rad/s]
    tau_max: np.ndarray  # (7,) [Nm]
    tau_rate_max: np.ndarray  # (7,) [Nm/s]
    fri_stiffness_max: float
    fri_damping_max: float
    mass: np.ndarray  # (7,) [kg]
    com: np.ndarray  # (7, 3) [m] link frame
    inertia: np.ndarray  # (7, 3, 3) [kg m^2] about the CoM, link frame
    rotor_inertia: np.ndarray  # (7,) B [kg m^2]
    joint_stiffness: np.ndarray  # (7,) K [Nm/rad]
    joint_damping: np.ndarray  # (7,) D [Nm s/rad]
    damping_ratio: float
    home_q: np.ndarray  # (7,) [rad] the home configuration (also the spring damping's reference)
    fallback_damping: np.ndarray  # (7,) [Nm s/rad] the robot service's level-1 fallback damping
    hold_stiffness: np.ndarray  # (7,) [Nm/rad] its level-2 joint-impedance hold
    friction_coulomb: np.ndarray  # (7,) [Nm] motor side
    friction_viscous: np.ndarray  # (7,) [Nm s/rad] motor side
    inertia_shaping: float  # B / B_theta
    torque_derivative_gain: float  # K_S [s]
    torque_loop_rate_hz: float
    encoder_resolution: float
    encoder_noise_std: float
    torque_noise_std: float
    torque_bias: np.ndarray
    temperature_ambient: float
    capsules: tuple[Capsule, ...] = field(default_factory=tuple)
    #: FRI strategy 20 command ranges, FRI layout [X, Y, Z, A(Rz), B(Ry), C(Rx)] [N/m, Nm/rad]
    fri_cart_stiffness_max: np.ndarray = field(default_factory=lambda: _ro(np.array([5000.0] * 3 + [300.0] * 3)))
    fri_cart_damping_max: float = 1.0
    cart_velocity_max: tuple[float, float] = (2.0, 4.0)  # [m/s, rad/s] largest Cartesian command step / period
    tcp_wrench_max: tuple[float, float] = (150.0, 30.0)  # [N, Nm] largest addTcpFT force / torque
    #: ``[experiments] contact_s``: where the section V experiments put a hand on a link of this robot
    #: ((link, s) pairs, s along its capsule as in hal/sim/human.py), overriding the experiments' own
    #: values; () = the experiments' values (chosen on the LWR 4)
    experiment_contact_s: tuple[tuple[int, float], ...] = ()
    #: ``[experiments.<mode>]`` (mode "impedance" or "force"): gains of the section V experiments that differ on
    #: this robot from the paper's (LWR 4) values, as (mode, gain, value) triples; () = the paper's
    experiment_gains: tuple[tuple[str, str, float], ...] = ()
    #: [Hz] ``[torque_loop] friction_observer_hz``: bandwidth of the emulated torque loop's friction observer
    #: (hal/sim/torque_loop.py; 0 = none), 10 when the file gives none
    friction_observer_hz: float = 10.0

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def with_mass_scale(self, scale: np.ndarray) -> RobotParams:
        """A copy whose link masses are multiplied by ``scale`` (7,), e.g. for a model mismatch."""
        return replace(self, mass=_ro(self.mass * np.asarray(scale, dtype=float)))


def _link_inertias(raw: dict, n: int) -> tuple[np.ndarray, np.ndarray]:
    com = np.zeros((n, 3))
    inertia = np.zeros((n, 3, 3))
    for i in range(n):
        rot = rot_x(raw["dh_to_link_rot_x_deg"][i])
        pos = np.asarray(raw["dh_to_link_pos"][i], dtype=float)
        xx, yy, zz, xy, xz, yz = raw["inertia_dh"][i]
        i_dh = np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])
        com[i] = rot @ np.asarray(raw["com_dh"][i], dtype=float) + pos
        inertia[i] = rot @ i_dh @ rot.T
    return _ro(com), _ro(inertia)


def _spring_damping(mass_matrix_diag: np.ndarray, rotor: np.ndarray, k: np.ndarray, zeta: float) -> np.ndarray:
    j_eff = 1.0 / (1.0 / rotor + 1.0 / mass_matrix_diag)
    return 2.0 * zeta * np.sqrt(k * j_eff)


def parse_robot_params(raw: dict) -> RobotParams:
    """Build :class:`RobotParams` from the parsed TOML document (validates every shape)."""
    kin, lim, dyn = raw["kinematics"], raw["limits"], raw["dynamics"]
    ela, fri, loop, sens = raw["elasticity"], raw["friction"], raw["torque_loop"], raw["sensing"]
    n = len(kin["joint_names"])  # the number of joints comes from the file
    q_lim = np.radians(_arr(lim["position_deg"], (n,)))
    axis = _arr(kin["axis"], (n, 3))
    com, inertia = _link_inertias(dyn, n)
    capsules = tuple(
        Capsule(int(c["link"]), _arr(c["a"], (3,)), _arr(c["b"], (3,)), float(c["radius"]))
        for c in raw["surface"]["capsules"]
    )
    params = RobotParams(
        name=raw["robot"]["name"],
        gravity=float(raw["robot"]["gravity"]),
        joint_names=tuple(kin["joint_names"]),
        z_offset=_arr(kin["z_offset"], (n,)),
        flange_z_offset=float(kin["flange_z_offset"]),
        axis=axis,
        q_min=_ro(-q_lim),
        q_max=_ro(q_lim.copy()),
        qd_max=_ro(np.radians(_arr(lim["velocity_deg_s"], (n,)))),
        tau_max=_arr(lim["torque"], (n,)),
        tau_rate_max=_arr(lim["torque_rate"], (n,)),
        fri_stiffness_max=float(lim["fri_stiffness_max"]),
        fri_damping_max=float(lim["fri_damping_max"]),
        mass=_arr(dyn["mass"], (n,)),
        com=com,
        inertia=inertia,
        rotor_inertia=_arr(ela["rotor_inertia"], (n,)),
        joint_stiffness=_arr(ela["stiffness"], (n,)),
        joint_damping=_ro(np.zeros(n)),  # filled below from the link inertia at the reference pose
        damping_ratio=float(ela["damping_ratio"]),
        home_q=_ro(np.radians(_arr(raw["poses"]["home_deg"], (n,)))),
        fallback_damping=_arr(raw["fallback"]["damping"], (n,)),
        hold_stiffness=_arr(raw["fallback"]["hold_stiffness"], (n,)),
        friction_coulomb=_arr(fri["coulomb"], (n,)),
        friction_viscous=_arr(fri["viscous"], (n,)),
        inertia_shaping=float(loop["inertia_shaping"]),
        torque_derivative_gain=float(loop["torque_derivative_gain"]),
        torque_loop_rate_hz=float(loop["rate_hz"]),
        friction_observer_hz=float(loop.get("friction_observer_hz", 10.0)),
        encoder_resolution=float(sens["encoder_resolution"]),
        encoder_noise_std=float(sens["encoder_noise_std"]),
        torque_noise_std=float(sens["torque_noise_std"]),
        torque_bias=_arr(sens["torque_bias"], (n,)),
        temperature_ambient=float(sens["temperature_ambient"]),
        capsules=capsules,
        fri_cart_stiffness_max=_arr(lim["fri_cart_stiffness_max"], (6,)),
        fri_cart_damping_max=float(lim["fri_cart_damping_max"]),
        cart_velocity_max=tuple(float(x) for x in _arr(lim["cart_velocity_max"], (2,))),
        tcp_wrench_max=tuple(float(x) for x in _arr(lim["tcp_wrench_max"], (2,))),
        experiment_contact_s=_contact_s(raw.get("experiments", {}).get("contact_s", {}), n),
        experiment_gains=_experiment_gains(raw.get("experiments", {})),
    )
    # Spring damping needs the link inertia seen by each joint: computed with the rigid model.
    from anycontact.common.lwr_model import LwrModel  # local import: the model is built from these params

    m_diag = np.diag(LwrModel(params).mass_matrix(params.home_q))
    d = _spring_damping(m_diag, params.rotor_inertia, params.joint_stiffness, params.damping_ratio)
    return replace(params, joint_damping=_ro(d))


def _contact_s(table: dict, n: int) -> tuple[tuple[int, float], ...]:
    """``[experiments] contact_s = {"6" = 0.8, ...}`` as sorted (link, s) pairs, checked."""
    out = []
    for link, s in table.items():
        k, v = int(link), float(s)
        if not 1 <= k <= n or not 0.0 <= v <= 1.0:
            raise ValueError(f"[experiments] contact_s: link 1..{n} and s 0..1, got {link} = {s}")
        out.append((k, v))
    return tuple(sorted(out))


def _experiment_gains(table: dict) -> tuple[tuple[str, str, float], ...]:
    """``[experiments.impedance]`` / ``[experiments.force]`` gain tables as sorted (mode, gain, value) triples."""
    out = []
    for mode in ("impedance", "force"):
        for k, v in table.get(mode, {}).items():
            out.append((mode, str(k), float(v)))
    unknown = set(table) - {"contact_s", "impedance", "force"}
    if unknown:
        raise ValueError(f"[experiments]: unknown keys {sorted(unknown)}")
    return tuple(sorted(out))


def load_robot_params_file(path: str | Path) -> RobotParams:
    with open(path, "rb") as f:
        return parse_robot_params(tomllib.load(f))


@lru_cache(maxsize=8)
def load_robot_params(name: str = "lwr4") -> RobotParams:
    """The parameters of a shipped robot (``common/robots/<name>.toml``), cached."""
    return load_robot_params_file(ROBOTS_DIR / f"{name}.toml")
