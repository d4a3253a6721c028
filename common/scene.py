"""What the 3D view shows, as plain numpy (no Foxglove types): shared by the live viewer and by
the recorder's derived channels (so a recording shows the robot in Foxglove's 3D panel).

World = robot base frame, z up (Foxglove frame ``world``); positions [m], forces [N] drawn at
:data:`FORCE_SCALE_M_PER_N`. Frames: ``world``, the URDF link frames ``base``, ``link1`` ..
``link7``, ``flange`` (:mod:`anycontact.common.urdf`), and the camera's optical frame.

:class:`ChainKinematics` computes link poses straight from the parameter file's joint chain (a z
offset in the parent frame, then a rotation about the joint axis), the same chain the URDF and the
Pinocchio model of :mod:`anycontact.common.lwr_model` are built from (a test checks them against
each other); it needs no Pinocchio, so the recorder can draw the robot without loading it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from anycontact.common import messages as m
from anycontact.common.robot_params import RobotParams
from anycontact.common.urdf import BASE, FLANGE, capsule_shapes, link_name

FORCE_SCALE_M_PER_N = 0.01
WORLD = "world"
Quat = tuple[float, float, float, float]  # (x, y, z, w), Foxglove's order


def quat_x_to(direction: np.ndarray) -> Quat:
    """Unit quaternion (x, y, z, w) rotating the +x axis onto ``direction`` (Foxglove arrows point +x).

    Half-angle form with x = (1, 0, 0): the axis x × d = (0, −d_z, d_y) and w = 1 + x·d = 1 + d_x for
    the unit d, then normalised; plain float arithmetic (it runs for every force arrow a recorder or
    viewer writes: numpy's small-array calls cost ~100x more here)."""
    dx, dy, dz = (float(v) for v in direction)
    n = math.sqrt(dx * dx + dy * dy + dz * dz)
    if n < 1e-12:
        return 0.0, 0.0, 0.0, 1.0
    qy, qz, qw = -dz / n, dy / n, 1.0 + dx / n
    norm = math.sqrt(qy * qy + qz * qz + qw * qw)
    if norm < 1e-12:  # exactly opposite: 180° about z
        return 0.0, 0.0, 1.0, 0.0
    return 0.0, qy / norm, qz / norm, qw / norm


def quat_axis_angle(axis: np.ndarray, angle: float) -> Quat:
    """Unit quaternion (x, y, z, w) of a rotation by ``angle`` [rad] about the unit ``axis``."""
    s = math.sin(0.5 * angle)
    return float(axis[0]) * s, float(axis[1]) * s, float(axis[2]) * s, math.cos(0.5 * angle)


def quat_of_matrix(R: np.ndarray) -> Quat:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method, w >= 0)."""
    t = float(np.trace(R))
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = ((R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        w = (R[k, j] - R[j, k]) / s
        q = (v[0], v[1], v[2], w)
    qa = np.asarray(q, float)
    if qa[3] < 0:
        qa = -qa
    qa /= np.linalg.norm(qa)
    return float(qa[0]), float(qa[1]), float(qa[2]), float(qa[3])


@dataclass(frozen=True)
class Transform:
    """``child`` frame's pose in ``parent``: p_parent = R(rotation) p_child + translation [m]."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: Quat


class ChainKinematics:
    """Link poses from the parameter file's joint chain (see the module docstring).

    Same duck-typed calls as :class:`~anycontact.common.lwr_model.LwrModel` for what the view
    needs: ``link_poses(q)``, ``flange_pose(q)``, ``update(q, qd)`` then ``point_world(link, p)``.
    """

    def __init__(self, params: RobotParams) -> None:
        self.params = params
        self.n = params.n
        self.axis = np.asarray(params.axis, float) / np.linalg.norm(params.axis, axis=1)[:, None]
        self.z = np.asarray(params.z_offset, float)
        self._axis_f = [tuple(float(v) for v in a) for a in self.axis]
        self._z_f = [float(v) for v in self.z]
        self._q = [0.0] * self.n

    def joint_transforms(self, q: np.ndarray) -> list[Transform]:
        """The TF chain: ``base`` → ``link1`` … ``link7`` (joint k at q[k-1]) → ``flange``."""
        out = []
        for i in range(self.n):
            out.append(Transform(link_name(i), link_name(i + 1), (0.0, 0.0, self._z_f[i]),
                                 quat_axis_angle(self._axis_f[i], float(q[i]))))
        out.append(Transform(link_name(self.n), FLANGE, (0.0, 0.0, float(self.params.flange_z_offset)),
                             (0.0, 0.0, 0.0, 1.0)))
        return out

    def link_poses(self, q: np.ndarray) -> list[np.ndarray]:
        """4x4 world poses of links 1..n (index 0 = link 1)."""
        T = np.eye(4)
        out = []
        for i in range(self.n):
            a = self.axis[i]
            c, s = np.cos(q[i]), np.sin(q[i])
            K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
            J = np.eye(4)
            J[:3, :3] = np.eye(3) + s * K + (1 - c) * (K @ K)  # Rodrigues
            J[2, 3] = self.z[i]
            T = T @ J
            out.append(T.copy())
        return out

    def flange_pose(self, q: np.ndarray) -> np.ndarray:
        T = self.link_poses(q)[-1].copy()
        T[:3, 3] += T[:3, 2] * self.params.flange_z_offset
        return T

    def update(self, q: np.ndarray, qd: np.ndarray | None = None) -> None:
        self._q = [float(x) for x in q]

    def point_world(self, link: int, p_link: np.ndarray) -> np.ndarray:
        """World position [m] of ``p_link`` (link frame) on ``link`` (1..n) at the last update.

        Composes the chain up to ``link`` as quaternions in plain floats (~10 µs, no matrices)."""
        x = y = z = 0.0  # origin of the current frame in the world
        qw, qx, qy, qz = 1.0, 0.0, 0.0, 0.0  # its orientation
        for i in range(link):
            # origin moves by z_offset along the current frame's z axis
            d = self._z_f[i]
            x += d * 2.0 * (qx * qz + qw * qy)
            y += d * 2.0 * (qy * qz - qw * qx)
            z += d * (1.0 - 2.0 * (qx * qx + qy * qy))
            ax, ay, az = self._axis_f[i]
            h = 0.5 * self._q[i]
            s, c = math.sin(h), math.cos(h)
            bx, by, bz = ax * s, ay * s, az * s
            qw, qx, qy, qz = (qw * c - qx * bx - qy * by - qz * bz, qw * bx + qx * c + qy * bz - qz * by,
                              qw * by - qx * bz + qy * c + qz * bx, qw * bz + qx * by - qy * bx + qz * c)
        px, py, pz = (float(v) for v in p_link)
        # rotate p by (qw, qx, qy, qz): p + 2 w (u × p) + 2 u × (u × p)
        tx, ty, tz = 2.0 * (qy * pz - qz * py), 2.0 * (qz * px - qx * pz), 2.0 * (qx * py - qy * px)
        return np.array([x + px + qw * tx + (qy * tz - qz * ty), y + py + qw * ty + (qz * tx - qx * tz),
                         z + pz + qw * tz + (qx * ty - qy * tx)])


def robot_points(model: Any, q: list[float]) -> list[np.ndarray]:
    """Base origin followed by the world origins of links 1..7 and the flange [m]."""
    poses = model.link_poses(np.asarray(q))
    return [np.zeros(3), *(p[:3, 3] for p in poses), model.flange_pose(np.asarray(q))[:3, 3]]


@dataclass(frozen=True)
class Shape:
    """One primitive of the robot's surface in a link frame: a ``sphere`` (diameter ``size[0]``)
    or a ``cylinder`` along its local z (diameter ``size[0]``, length ``size[2]``)."""

    frame: str
    kind: str
    position: tuple[float, float, float]
    rotation: Quat
    size: tuple[float, float, float]


def robot_shapes(params: RobotParams) -> list[Shape]:
    """The link surface capsules of the parameter file as spheres and cylinders, per link frame
    (the URDF's geometry: :func:`anycontact.common.urdf.capsule_shapes`)."""
    out = []
    for c in params.capsules:
        for kind, _, p, R in capsule_shapes(c):
            d = 2.0 * float(c.radius)
            length = float(np.linalg.norm(np.asarray(c.b) - np.asarray(c.a))) if kind == "cylinder" else d
            out.append(Shape(BASE if c.link == 0 else link_name(c.link), kind, (float(p[0]), float(p[1]), float(p[2])),
                             quat_of_matrix(R), (d, d, length)))
    return out


@dataclass
class SceneGeometry:
    """What the 3D view shows, in the world frame [m, N]; plain numpy, no Foxglove types."""

    robot: list[np.ndarray] = field(default_factory=list)  # base, link 1..7 origins, flange
    contact: np.ndarray | None = None  # contact point x_c (current q) or None
    detected: bool = False
    link: int = 0  # the contact's link (0: none)
    force: np.ndarray | None = None  # estimated force at ``contact`` when detected
    true_forces: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (point, force)


def scene_geometry(model: Any, state: m.RobotState | None, est: m.ContactEstimate | None,
                   truth: m.GroundTruth | None = None, *, robot: bool = True) -> SceneGeometry:
    """The robot from the newest q (the estimate's state if newer), contact point, force vectors.

    ``model``: a :class:`ChainKinematics` or an :class:`~anycontact.common.lwr_model.LwrModel`;
    ``robot=False`` skips the robot's points (a view that draws the links from frame transforms)."""
    g = SceneGeometry()
    newest = state
    if est is not None and (state is None or est.state.seq >= state.seq):
        newest = est.state
    if newest is not None and robot:
        g.robot = robot_points(model, newest.q)
    if est is not None and est.link:
        model.update(np.asarray(est.state.q), np.asarray(est.state.qd))
        g.contact = model.point_world(est.link, np.asarray(est.point_link)).copy()
        g.detected = bool(est.detected)
        g.link = int(est.link)
        if est.detected:
            g.force = np.asarray(est.F_hat, dtype=float)
    if truth is not None:
        g.true_forces = [(np.asarray(c.point_world), np.asarray(c.force_world)) for c in truth.contacts]
    return g


def arrow_dims(force: np.ndarray) -> tuple[float, float]:
    """(shaft length, head length) [m] of the arrow drawing ``force`` at FORCE_SCALE_M_PER_N."""
    length = float(np.linalg.norm(force)) * FORCE_SCALE_M_PER_N
    head = min(0.04, 0.3 * length)
    return max(length - head, 0.0), head


def camera_transform(T_world_camera: list[float] | np.ndarray, frame_id: str) -> Transform:
    """The camera's optical frame in the world, from a DepthFrame's row-major ``T_world_camera``."""
    T = np.asarray(T_world_camera, float).reshape(4, 4)
    return Transform(WORLD, frame_id, (float(T[0, 3]), float(T[1, 3]), float(T[2, 3])), quat_of_matrix(T[:3, :3]))


def depth_points(frame: m.DepthFrame, stride: int = 8) -> np.ndarray:
    """(N, 3) float32 points [m] in the camera's optical frame from every ``stride``-th pixel of a
    depth frame with a measurement (z = depth; x = (u - cx) z / fx; y = (v - cy) z / fy)."""
    img = frame.image()[::stride, ::stride]
    v, u = np.mgrid[0:frame.height:stride, 0:frame.width:stride]
    z = img.astype(np.float32) * np.float32(1e-3)
    ok = z > 0
    z = z[ok]
    x = (u[ok].astype(np.float32) - np.float32(frame.cx)) * z / np.float32(frame.fx)
    y = (v[ok].astype(np.float32) - np.float32(frame.cy)) * z / np.float32(frame.fy)
    return np.stack([x, y, z], axis=1).astype(np.float32)
