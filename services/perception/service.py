"""The perception service: depth frames + robot states in, contact locations out (over Zenoh).

Inputs: ``camera/depth`` (:class:`anycontact.common.messages.DepthFrame`, from kinect-sim or a real camera;
the service cannot tell them apart) and ``robot/state`` (:class:`anycontact.common.messages.RobotState`).
Output: ``perception/contacts`` (:class:`anycontact.common.messages.ContactLocation`), one per processed
frame, ``contacts == []`` meaning "no contact seen".

Each frame is localised with the robot configuration nearest in time to its capture stamp (robot
state stamp = ``stamps.meas_recv``, when the robot measured q). Frames arrive in a Zenoh thread and
are processed in the main thread; if a frame arrives before the previous one was processed, the
older one is dropped (counted) — the newest frame is always the one worth processing.

Start-up: no pause. Every frame is located from the first one on; the first
``background_frames`` frames (default ``DEFAULT_BACKGROUND_FRAMES`` = 5, ~0.17 s at 30 Hz; 0 = no
background model, the workspace box and the self-filter alone) are also folded into the static
background model (robot pixels left out; the human should be out of view meanwhile), so the
model is complete within a fraction of a second, whatever the frame rate.

Readiness (for the launcher's readiness barrier): the service is **ready** while it locates,
i.e. it published a ContactLocation for a frame (a frame with a robot state within
``max_state_offset_s``) less than ``ready_timeout_s`` (default 1 s) ago. Its ServiceStatus says so
in two places: the counter ``ready`` (1 = able to locate now, 0 = not: no frame, or no robot state
to pair them with) and the message, ``"ready: locating"`` or ``"not ready: <why>"``; the status is
published at once whenever readiness changes, besides the regular once a second. Counter
``ready_after_ms`` is the time from the first frame received to the first located one (-1: none yet).

Other counters: ``frames`` (handed to the localiser), ``processed`` (located and published),
``dropped_frames`` (replaced by a newer frame before the main thread took them), ``no_state``,
``bad_frames``, ``background_frames`` (folded into the background model), ``contacts``, and over the
last 256 located frames ``delivery_us_p50/p99`` (capture stamp → arrival here),
``locate_us_p50/p99`` (arrival → result, waiting for the main thread included) and its parts
``queue_us_p50/p99`` (arrival → the main thread takes the frame) and ``localise_us_p50/p99`` (the
localiser's own time, :attr:`PerceptionResult.elapsed_ns`); the same four over the last 256 frames
that carried a contact as ``contact_<name>_us_p50/p99``.

Configuration (``[services.perception.config]``): ``camera`` (the camera service name, default
``camera``), ``background_frames``, ``max_state_offset_s`` (frames with no robot state within this
of their stamp are skipped, default 0.05 s), ``ready_timeout_s``, ``nice`` (added to every
thread's nice value, default ``DEFAULT_NICE``: below the control processes should they run
without SCHED_FIFO, above the camera) and any field of
:class:`anycontact.common.perception.localizer.PerceptionConfig`.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

import numpy as np

from anycontact.common import messages as m
from anycontact.common.perception import kernels
from anycontact.common.perception.geometry import RobotSurface
from anycontact.common.perception.localizer import (
    DEFAULT_BACKGROUND_FRAMES,
    ContactLocalizer,
    PerceptionConfig,
    PerceptionResult,
)
from anycontact.common.perception.state_buffer import StateBuffer
from anycontact.common.robot_params import RobotParams
from anycontact.services.cameras.common import Intrinsics, LatencyWindow, lower_priority
from anycontact.services.runtime import Service, ServiceContext, log

_CORE_KEYS = {"camera", "background_frames", "max_state_offset_s", "ready_timeout_s", "nice"}
DEFAULT_NICE = 1


def perception_config(config: dict[str, Any]) -> PerceptionConfig:
    """The localiser settings of a service config (unknown keys are an error, lists → tuples)."""
    fields = {f.name for f in dataclasses.fields(PerceptionConfig)}
    unknown = set(config) - fields - _CORE_KEYS
    if unknown:
        raise ValueError(f"unknown perception config keys: {sorted(unknown)}")
    kw = {k: tuple(v) if isinstance(v, list) else v for k, v in config.items() if k in fields}
    return PerceptionConfig(**kw)


def frame_intrinsics(msg: m.DepthFrame) -> Intrinsics:
    return Intrinsics(int(msg.width), int(msg.height), float(msg.fx), float(msg.fy), float(msg.cx), float(msg.cy))


class PerceptionCore:
    """Frame + state bookkeeping around :class:`ContactLocalizer` (no I/O; testable without Zenoh)."""

    def __init__(
        self,
        params: RobotParams,
        robot: str,
        cfg: PerceptionConfig | None = None,
        *,
        background_frames: int = DEFAULT_BACKGROUND_FRAMES,
        max_state_offset_s: float = 0.05,
    ) -> None:
        if background_frames < 0:
            raise ValueError(f"background_frames must be >= 0, got {background_frames}")
        self.params = params
        self.robot = robot
        self.cfg = cfg or PerceptionConfig()
        self.background_frames = background_frames
        self.max_state_offset_ns = int(max_state_offset_s * 1e9)
        self.states = StateBuffer()
        self.localizer: ContactLocalizer | None = None
        # everything the first frame would otherwise wait for: the kinematic model, the compiled pass
        self.surface = RobotSurface(params)
        kernels.warm_up()
        self.counters = {
            "frames": 0, "processed": 0, "background_frames": 0, "no_state": 0, "bad_frames": 0, "contacts": 0,
        }
        self.last_result: PerceptionResult | None = None
        self._pub_seq = 0  # one per published ContactLocation: lets the recorder count real losses
        #: per located frame: delivery = capture → arrival, locate = arrival → result (waiting included),
        #: queue = arrival → taken by the main thread, localise = the localiser alone
        self.latency = LatencyWindow(("delivery", "locate", "queue", "localise"))
        #: the same over the last 256 frames that carried a contact (the frames that cost the most:
        #: clustering, the sphere fit, the surface point), counters ``contact_<name>_us_p50/p99``
        self.latency_contact = LatencyWindow(
            ("contact_delivery", "contact_locate", "contact_queue", "contact_localise")
        )
        self.first_frame_ns = 0  # host monotonic time the first frame arrived (0 = none yet)
        self.first_located_ns = 0  # ... and the first one was located
        self.last_located_ns = 0

    def on_state(self, st: m.RobotStateView | m.RobotState) -> None:
        self.states.push(int(st.stamps.meas_recv or st.stamps.state_pub), int(st.seq), st.q)

    def on_frame(self, msg: m.DepthFrame, arrival_ns: int | None = None) -> m.ContactLocation | None:
        """The contact location of one frame, or None (no matching robot state, bad frame).

        ``arrival_ns``: when the frame arrived (host monotonic), for the latency figures; default now.
        """
        now = time.monotonic_ns()
        arrival = now if arrival_ns is None else arrival_ns
        if not self.first_frame_ns:
            self.first_frame_ns = now
        self.counters["frames"] += 1
        try:
            intr = frame_intrinsics(msg)
            depth = msg.image()
            T = np.asarray(msg.T_world_camera, float).reshape(4, 4)
        except ValueError:
            self.counters["bad_frames"] += 1
            return None
        state = self.states.nearest(int(msg.stamp))
        if state is None or abs(state[0] - int(msg.stamp)) > self.max_state_offset_ns:
            self.counters["no_state"] += 1
            return None
        _, robot_seq, q = state
        if self.localizer is None:
            self.localizer = ContactLocalizer(self.params, intr, T, self.cfg, surface=self.surface)
        self.localizer.ensure_camera(intr, T)  # a new camera (size or pose) starts a new background
        learn = self.localizer.background.frames < self.background_frames
        try:
            res = self.localizer.process(depth, q, learn_background=learn)
        except ValueError:
            self.counters["bad_frames"] += 1
            return None
        self.last_result = res
        self.counters["processed"] += 1
        self.counters["background_frames"] = self.localizer.background.frames
        self.counters["contacts"] += len(res.contacts)
        self._pub_seq += 1
        self.last_located_ns = time.monotonic_ns()
        if not self.first_located_ns:
            self.first_located_ns = self.last_located_ns
        spans = (arrival - int(msg.stamp), self.last_located_ns - arrival, now - arrival, res.elapsed_ns)
        self.latency.add(*spans)
        if res.contacts:
            self.latency_contact.add(*spans)
        return m.ContactLocation(
            robot=self.robot,
            pub_seq=self._pub_seq - 1,
            frame_seq=int(msg.seq),
            frame_stamp=int(msg.stamp),
            pub_stamp=time.monotonic_ns(),
            robot_seq=robot_seq,
            contacts=[
                m.ContactPoint(
                    link=c.link,
                    point_link=c.point_link.tolist(),
                    point_world=c.point_world.tolist(),
                    distance=float(c.distance_m),
                    confidence=float(c.confidence),
                    n_points=int(c.n_points),
                )
                for c in res.contacts
            ],
        )


    def readiness(self, timeout_ns: int, now_ns: int | None = None) -> tuple[bool, str]:
        """(ready, why): ready while a frame was located less than ``timeout_ns`` ago (see the module docstring)."""
        now = time.monotonic_ns() if now_ns is None else now_ns
        if self.last_located_ns and now - self.last_located_ns <= timeout_ns:
            return True, "ready: locating"
        if not self.counters["frames"]:
            return False, "not ready: no depth frame yet"
        if self.last_located_ns:
            return False, f"not ready: nothing located for over {timeout_ns / 1e9:g} s"
        if self.counters["no_state"]:
            return False, "not ready: no robot state near the frames' stamps"
        return False, "not ready: no frame located yet"

    def readiness_counters(self, timeout_ns: int) -> dict[str, int]:
        ready, _ = self.readiness(timeout_ns)
        after = (self.first_located_ns - self.first_frame_ns) // 1_000_000 if self.first_located_ns else -1
        return {"ready": int(ready), "ready_after_ms": int(after), **self.latency.counters(),
                **self.latency_contact.counters()}


class PerceptionService(Service):
    """Wires :class:`PerceptionCore` to the fabric (see the module docstring)."""

    def setup(self) -> None:
        cfg = dict(self.config)
        log.info(lower_priority(int(cfg.get("nice", DEFAULT_NICE))))
        self.core = PerceptionCore(
            self.ctx.robot_params(),
            self.ctx.robot,
            perception_config(cfg),
            background_frames=int(cfg.get("background_frames", DEFAULT_BACKGROUND_FRAMES)),
            max_state_offset_s=float(cfg.get("max_state_offset_s", 0.05)),
        )
        self.ready_timeout_ns = int(float(cfg.get("ready_timeout_s", 1.0)) * 1e9)
        self._ready = False
        self.message = "not ready: no depth frame yet"
        self._slot: tuple[m.DepthFrame, int] | None = None
        self._slot_lock = threading.Lock()
        self._new = threading.Event()
        self.counters["dropped_frames"] = 0
        self.pub = self.publisher(self.topics.contacts)
        # the view skips what perception does not read of the state (mass matrix, torques, Cartesian pose)
        self.subscribe(self.topics.state, m.RobotStateView, self.core.on_state)
        # the image stays a view into the received payload (not copied into a bytes object)
        self.subscribe(self.topics.depth(str(cfg.get("camera", "camera"))), m.DepthFrameView, self._on_depth)

    def _on_depth(self, msg: m.DepthFrame) -> None:
        with self._slot_lock:
            if self._slot is not None:
                self.counters["dropped_frames"] += 1
            self._slot = (msg, time.monotonic_ns())
        self._new.set()

    def _update_readiness(self) -> None:
        """Publish the status at once when readiness changes (the launcher's barrier waits for it)."""
        ready, why = self.core.readiness(self.ready_timeout_ns)
        if ready != self._ready or (not ready and why != self.message):
            self._ready = ready
            self.set_state(self.state, why)
            if ready:
                after = self.core.readiness_counters(self.ready_timeout_ns)["ready_after_ms"]
                log.info("perception ready %d ms after its first frame", after)

    def loop(self) -> None:
        while not self.stop.is_set():
            if self._new.wait(0.2):
                with self._slot_lock:
                    msg, self._slot = self._slot, None
                    self._new.clear()
                if msg is not None:
                    out = self.core.on_frame(*msg)
                    if out is not None:
                        self.pub.put(m.encode(out))
            self._update_readiness()

    def extra_counters(self) -> dict[str, int]:
        if not hasattr(self, "core"):
            return {}
        return {**self.core.counters, **self.core.readiness_counters(self.ready_timeout_ns)}


def run(ctx: ServiceContext) -> int:
    return PerceptionService(ctx).run()
