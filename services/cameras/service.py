"""The camera service: one depth source published on ``camera/depth`` (bulk QoS: DROP, DATA_LOW).

``driver`` selects the source (``[services.camera.config]``):

* ``kinect_sim`` — :class:`anycontact.services.cameras.kinect_sim.KinectSim` rendering the emulator's state:
  it subscribes to ``sim/ground_truth`` (q and the hand/forearm poses) and ``robot/state`` and
  renders at ``rate_hz`` (30). The frame's capture stamp is the robot's measurement stamp of the
  rendered state, so perception pairs the frame with the configuration it shows. ``sync``:

  - ``"state"`` (default): each frame slot waits for the next robot state (at most
    ``fresh_state_wait_s``, default 1.2 robot periods) and renders the ground truth of that very
    state (the one whose KRC time is the state's) at once, stamped with the state's measurement
    stamp: the frame is taken when the robot measured what it shows. The emulator publishes a
    state's ground truth right after the physics step that computed it, ~3.5 ms before it sends
    that state's measurement (FRI period 5 ms), so it is already here. Falls back to the
    ``"ground_truth"`` rule when it is not (counter ``unsynced``).
  - ``"ground_truth"``: each frame slot waits for the next ground truth and renders it at once,
    stamped with the measurement stamp of the robot state it is labelled with (looked up on
    ``robot/state`` by seq or FRI seq; the ground truth's own stamp otherwise). The sim bridge
    labels a ground truth with the FRI seq of the measurement before the one that carries it, so
    such a frame shows the state one period after its stamp, rendered ~1.5-2 ms after that stamp
    (once the control cycle it starts has computed the next state).

  Settings: ``sync``, ``fresh_state_wait_s`` and any field of
  :class:`~anycontact.services.cameras.kinect_sim.KinectSimConfig` (``position``, ``lookat``, ``seed``,
  ``backend`` ...).
* ``openni2`` — :class:`anycontact.services.cameras.openni.OpenNISource` (``lib_dir``, ``uri``, ``width``,
  ``height``, ``fps``);
* ``realsense`` — :class:`anycontact.services.cameras.realsense.RealSenseSource` (``serial``, ``width``, ...);
* ``replay`` — :class:`anycontact.services.cameras.replay.ReplaySource` (``path``, ``realtime``, ``loop``).

Real cameras need their pose in the world: ``calibration`` names a TOML file with ``[camera]``
``T_world_cam`` (16 numbers, row-major, optical frame) or ``position`` + ``lookat`` [m].
``nice`` (default ``DEFAULT_NICE``): added to the nice value of every thread of the service (see
:func:`anycontact.services.cameras.common.lower_priority`): the camera yields the CPU to the control processes
and to perception, which needs its frames processed promptly more than it needs more of them.
``capture_latency_s`` (default 0) is subtracted from a real frame's arrival stamp to estimate its
capture instant (a Kinect v1 delivers a frame some 30-60 ms after exposure; measure yours).
Frames never wait for anyone: a frame that cannot be sent is dropped by Zenoh (DROP), and the
control streams have priority over it.

Status counters: ``frames`` published, ``late`` (a frame overran its 1/rate slot), ``no_ground_truth``,
``unsynced`` (kinect-sim, ``sync = "state"``: frames without the ground truth of the last robot state),
``repeated`` (kinect-sim: frame slots left empty because no ground truth arrived since the last
frame, e.g. in ``sim-inproc`` once the robot service, which publishes it there, has stopped at the
demo's end; see :meth:`FrameSync.pick`);
with kinect-sim also, over the last 256 frames, ``state_age_us_p50/p99`` (the rendered state's
capture stamp → render start: how old the newest ground truth was) and ``render_us_p50/p99``
(render start → published: render, noise model, encoding, the Zenoh put; wall time) and its parts
``cast_us`` (scene update + ideal depth), ``noise_us`` (the noise model), ``encode_us`` (the wire
message) and ``put_us`` (the Zenoh put).
"""

from __future__ import annotations

import collections
import dataclasses
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from anycontact.common import messages as m
from anycontact.common.compat import tomllib
from anycontact.common.paths import data_path
from anycontact.services.cameras.common import DepthFrame, LatencyWindow, look_at_pose, lower_priority
from anycontact.services.runtime import Service, ServiceContext, log

DRIVERS = ("kinect_sim", "openni2", "realsense", "replay")
#: kinect-sim's ``sync`` settings (see the module docstring)
SYNC_MODES = ("state", "ground_truth")
DEFAULT_NICE = 3


def frame_message(frame: DepthFrame) -> m.DepthFrame:
    """The wire message of a depth frame (uint16 little-endian mm, row-major).

    Its ``depth`` is a view on the frame's image when that is already contiguous little-endian
    uint16 (what every source produces; msgpack encodes a view as the same bytes), else a copy.
    """
    intr = frame.intrinsics
    img = np.ascontiguousarray(frame.depth_mm, dtype="<u2")
    return m.DepthFrame(
        source=frame.source,
        seq=int(frame.seq),
        stamp=int(frame.stamp_ns),
        width=intr.width,
        height=intr.height,
        depth=memoryview(img).cast("B"),  # type: ignore[arg-type]  # encoded like bytes
        fx=intr.fx,
        fy=intr.fy,
        cx=intr.cx,
        cy=intr.cy,
        T_world_camera=np.asarray(frame.T_world_cam, float).ravel().tolist(),
    )


def load_calibration(path: str | Path) -> np.ndarray:
    """T_world_cam (4x4) from a calibration TOML (``[camera] T_world_cam`` or ``position``/``lookat``)."""
    p = data_path(path)
    with open(p, "rb") as f:
        cam = tomllib.load(f).get("camera", {})
    if "T_world_cam" in cam:
        T = np.asarray(cam["T_world_cam"], float).reshape(4, 4)
        R = T[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or not np.allclose(T[3], [0, 0, 0, 1]):
            raise ValueError(f"{p}: T_world_cam is not a rigid transform")
        return T
    if "position" in cam and "lookat" in cam:
        return look_at_pose(np.asarray(cam["position"], float), np.asarray(cam["lookat"], float))
    raise ValueError(f"{p}: [camera] needs T_world_cam or position + lookat")


class _RecentStamps:
    """seq → measurement stamp of the last robot states (bounded)."""

    def __init__(self, size: int = 2000) -> None:
        self.size = size
        self.by_seq: collections.OrderedDict[int, int] = collections.OrderedDict()
        self.by_fri: collections.OrderedDict[int, int] = collections.OrderedDict()
        self.lock = threading.Lock()

    def add(self, seq: int, fri_seq: int, stamp: int) -> None:
        with self.lock:
            for d, k in ((self.by_seq, seq), (self.by_fri, fri_seq)):
                d[k] = stamp
                d.move_to_end(k)
                while len(d) > self.size:
                    d.popitem(last=False)

    def lookup(self, seq: int, fri_seq: int) -> int | None:
        with self.lock:
            if seq and seq in self.by_seq:
                return self.by_seq[seq]
            if fri_seq and fri_seq in self.by_fri:
                return self.by_fri[fri_seq]
        return None


class FrameSync:
    """Which ground truth kinect-sim renders next and its capture stamp (see ``sync`` in the module
    docstring); fed from the Zenoh callbacks, read by the render loop (thread-safe)."""

    def __init__(self, sync: str = "state", period_s: float = 0.005) -> None:
        if sync not in SYNC_MODES:
            raise ValueError(f"unknown kinect_sim sync {sync!r}; one of {SYNC_MODES}")
        self.sync = sync
        self.tol_s = 0.25 * period_s  # a ground truth and a robot state of one instant: KRC times this close [s]
        self._lock = threading.Lock()
        self._recent: collections.deque[m.GroundTruth] = collections.deque(maxlen=8)  # newest last
        self._state: tuple[float, int] | None = None  # the last robot state: KRC time [s], stamp [ns]
        self._stamps = _RecentStamps()
        self.unsynced = 0  # ``sync = "state"`` picks without the last state's ground truth
        self.repeated = 0  # picks refused: the ground truth to render was the last pick's
        self._last: m.GroundTruth | None = None  # the ground truth of the last pick

    def on_state(self, st: m.RobotStateClock | m.RobotState) -> None:
        stamp = int(st.stamps.meas_recv or st.stamps.state_pub)
        self._stamps.add(int(st.seq), int(st.fri_seq), stamp)
        with self._lock:
            self._state = (float(st.krc_time), stamp)

    def on_ground_truth(self, gt: m.GroundTruth) -> None:
        with self._lock:
            self._recent.append(gt)

    @property
    def has_ground_truth(self) -> bool:
        """Whether any ground truth has arrived."""
        return bool(self._recent)

    def pick(self) -> tuple[m.GroundTruth, int] | None:
        """The ground truth to render and its capture stamp [ns], or None: no ground truth yet, or
        the one to render is the one the last pick returned (counted in ``repeated``: nothing new
        arrived, e.g. the ground truth's publisher has stopped or is paused; rendering it again
        would publish the same state with its old capture stamp, an ever older duplicate).

        ``"state"``: the ground truth of the robot state that arrived last (the same KRC time,
        within a quarter period), stamped with that state's measurement stamp. Otherwise, and when
        that state's ground truth is not here (counted in ``unsynced``): the newest ground truth,
        stamped with the measurement stamp of the robot state it is labelled with when known, else
        its own stamp.
        """
        with self._lock:
            gt, state = (self._recent[-1] if self._recent else None), self._state
            if self.sync == "state" and state is not None:
                for g in reversed(self._recent):
                    if abs(float(g.time) - state[0]) <= self.tol_s:
                        return self._new(g, state[1])
        if gt is None:
            return None
        found = self._new(gt, self._stamps.lookup(int(gt.seq), int(gt.fri_seq)) or int(gt.stamp))
        if found is not None and self.sync == "state":
            self.unsynced += 1
        return found

    def _new(self, gt: m.GroundTruth, stamp: int) -> tuple[m.GroundTruth, int] | None:
        if gt is self._last:
            self.repeated += 1
            return None
        self._last = gt
        return gt, stamp


class CameraService(Service):
    """Publishes one depth source (see the module docstring)."""

    def setup(self) -> None:
        cfg = dict(self.config)
        log.info(lower_priority(int(cfg.pop("nice", DEFAULT_NICE))))
        self.driver = str(cfg.pop("driver", "kinect_sim"))
        if self.driver not in DRIVERS:
            raise ValueError(f"unknown camera driver {self.driver!r}; one of {DRIVERS}")
        self.pub = self.publisher(self.topics.depth(self.name))
        self.counters.update({"frames": 0, "late": 0, "no_ground_truth": 0})
        if self.driver == "kinect_sim":
            self._setup_kinect_sim(cfg)
        else:
            self._setup_device(cfg)

    # -- kinect-sim ------------------------------------------------------------------------------
    def _setup_kinect_sim(self, cfg: dict[str, Any]) -> None:
        from anycontact.services.cameras.kinect_sim import KinectSim, KinectSimConfig

        #: at each frame slot, wait up to this long for the next robot state (``sync = "state"``) or
        #: ground truth (``"ground_truth"``), so the frame shows a state that has just arrived
        self.fresh_state_wait_s = float(cfg.pop("fresh_state_wait_s", 1.2 * self.ctx.period_s))
        self.sync = str(cfg.pop("sync", "state"))
        self._period_s = float(self.ctx.period_s)
        names = {f.name for f in dataclasses.fields(KinectSimConfig)}
        unknown = set(cfg) - names
        if unknown:
            raise ValueError(f"unknown kinect_sim settings: {sorted(unknown)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}
        self.sim = KinectSim(KinectSimConfig(**kw), self.ctx.robot_params())
        #: per frame: state_age = the rendered state's capture stamp → render start, render = render
        #: start → published (render, noise, encoding, the Zenoh put), and its parts: cast (scene
        #: update + ideal depth), noise (the Kinect model), encode (the wire message), put (Zenoh)
        self.latency = LatencyWindow(("state_age", "render", "cast", "noise", "encode", "put"))
        self._render_start_ns = 0
        self._frames = FrameSync(self.sync, self._period_s)
        self._gt_arrived = threading.Event()
        self._state_arrived = threading.Event()
        self.counters["unsynced"] = 0
        self.counters["repeated"] = 0
        # the view decodes only the state's seq and stamps, all the camera reads of it (1 kHz at 1 ms)
        self.subscribe(self.topics.state, m.RobotStateClock, self._on_state)
        self.subscribe(self.topics.ground_truth, m.GroundTruth, self._on_ground_truth)

    def _on_state(self, st: m.RobotStateClock) -> None:
        self._frames.on_state(st)
        self._state_arrived.set()

    def _on_ground_truth(self, gt: m.GroundTruth) -> None:
        self._frames.on_ground_truth(gt)
        self._gt_arrived.set()

    def _render_latest(self) -> DepthFrame | None:
        found = self._frames.pick()
        self.counters["unsynced"] = self._frames.unsynced
        self.counters["repeated"] = self._frames.repeated
        if found is None:
            if not self._frames.has_ground_truth:
                self.counters["no_ground_truth"] += 1
            return None
        gt, stamp = found
        self._render_start_ns = time.monotonic_ns()
        return self.sim.render(
            np.asarray(gt.q, float),
            np.asarray(gt.hand_pose, float),
            np.asarray(gt.forearm_pose, float),
            robot_time_s=float(gt.time),
            stamp_ns=stamp,
        )

    # -- devices and replay ----------------------------------------------------------------------
    def _setup_device(self, cfg: dict[str, Any]) -> None:
        calibration = cfg.pop("calibration", None)
        self.capture_latency_ns = int(float(cfg.pop("capture_latency_s", 0.0)) * 1e9)
        if self.driver == "replay":
            from anycontact.services.cameras.replay import ReplaySource

            self.source = ReplaySource(cfg.pop("path"), **cfg)
        else:
            if calibration is None:
                raise ValueError(f"camera driver {self.driver!r} needs 'calibration' (the camera pose)")
            T = load_calibration(calibration)
            if self.driver == "openni2":
                from anycontact.services.cameras.openni import OpenNISource

                self.source = OpenNISource(T, **cfg)
            else:
                from anycontact.services.cameras.realsense import RealSenseSource

                self.source = RealSenseSource(T, **cfg)
        self.source.open()

    # -- main loop -------------------------------------------------------------------------------
    def _publish(self, frame: DepthFrame) -> None:
        t0 = time.monotonic_ns()
        payload = m.encode(frame_message(frame))
        t1 = time.monotonic_ns()
        self.pub.put(payload)
        self.counters["frames"] += 1
        if self.driver == "kinect_sim":
            now = time.monotonic_ns()
            self.latency.add(self._render_start_ns - frame.stamp_ns, now - self._render_start_ns,
                             self.sim.last_cast_ns, self.sim.last_noise_ns, t1 - t0, now - t1)

    def extra_counters(self) -> dict[str, int]:
        return self.latency.counters() if hasattr(self, "latency") else {}

    def loop(self) -> None:
        if self.driver != "kinect_sim":
            while not self.stop.is_set():
                frame = self.source.read(0.2)
                if frame is not None:
                    frame.stamp_ns -= self.capture_latency_ns
                    self._publish(frame)
            return
        period = 1.0 / float(self.sim.cfg.rate_hz)
        next_t = time.monotonic()
        arrived = self._state_arrived if self.sync == "state" else self._gt_arrived
        while not self.stop.is_set():
            next_t += period
            arrived.clear()
            if self.fresh_state_wait_s > 0:
                arrived.wait(self.fresh_state_wait_s)  # times out when the simulator is paused
            frame = self._render_latest()
            if frame is not None:
                self._publish(frame)
            delay = next_t - time.monotonic()
            if delay < 0:  # rendering overran the frame period: skip the missed slots
                self.counters["late"] += 1
                next_t = time.monotonic()
            elif self.stop.wait(delay):
                break

    def teardown(self) -> None:
        if getattr(self, "sim", None) is not None:
            self.sim.close()
        if getattr(self, "source", None) is not None:
            self.source.close()


def run(ctx: ServiceContext) -> int:
    return CameraService(ctx).run()
