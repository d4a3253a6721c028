"""The estimator service: one :class:`anycontact.common.messages.ContactEstimate` for every robot state.

Inputs (Zenoh, :class:`anycontact.common.topics.Topics`):

- ``robot/state`` (:class:`RobotState`, every FRI cycle): q, q̇ (the robot service's filtered
  differences), τ_J, the KRC clock ``krc_time`` and the cycle's stamps.
- ``perception/contacts`` (:class:`ContactLocation`, ~30 Hz): contact link and point in the link
  frame; its age is counted from the depth frame's capture stamp ``frame_stamp`` (monotonic ns)
  to the state's ``stamps.meas_recv`` (same host clock).
- optionally (``torque_source = "commanded"``) ``<producer>/command`` (:class:`TorqueCommand`).

Output: ``estimator/estimate`` — published from the state callback, at once, for every state
received: the state itself (so the controller reads one stream), r, detected, link, point,
F̂_c, the observable directions with their singular values ``sigma`` (the conditioning of F̂_c),
the point's age and status (``point_status``: 0 ok, 1 missing, 2 stale, 3 invalid),
``force_valid``, the detector's ``isolated_link``, ``detection_ratio`` and per-joint
``threshold``, the cross-checks ``link_consistent`` / ``fit_consistent`` with
``fit_error`` [Nm], ``n_contacts``, and the stamps with
``est_recv``/``est_pub`` added. The algorithm is :class:`anycontact.common.estimation.estimator.ContactEstimator`.

Configuration: :class:`anycontact.services.estimator.config.EstimatorServiceConfig`. With
``torque_source = "commanded"`` a cycle whose previous command is unknown reuses the last one and
is counted (``commanded_missing``).

Counters (in the ServiceStatus): states, estimates, resets, out_of_order, contact_msgs,
point_missing / point_stale / point_invalid (cycles), link_inconsistent / fit_inconsistent (cycles
with a contact where perception's link or point contradicts the residual; per cycle in the
message's ``link_consistent`` / ``fit_consistent``), commanded_missing, residual_gaps, detections (onsets).

Resets: the residual restarts (p(0) again, no transient) when a new robot session begins (a newer
``RobotState.epoch``: the robot service restarted) or the KRC clock goes backwards within a session
(a new emulator or KRC session); after a pause longer than the residual's ``max_gap_s`` it holds and
re-anchors. Malformed, oversized and unauthenticated messages are dropped by the runtime before
decoding; a duplicate or older state of the session is dropped and counted (``out_of_order``), a
state of an older session (a replay) too (``stale_epoch``), see :meth:`EstimatorService._admit`.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import msgspec
import numpy as np

from anycontact.common import messages as m
from anycontact.common import topics
from anycontact.common.estimation.estimator import N_MAX_CONTACTS, ContactEstimator, ContactPoint, PointStatus
from anycontact.common.estimation.wire import EstimateWriter
from anycontact.common.pipeline import warm_up
from anycontact.services.estimator.config import EstimatorServiceConfig
from anycontact.services.runtime import Service, ServiceContext

log = logging.getLogger("anycontact.estimator")


_ZERO3 = [0.0, 0.0, 0.0]
#: states of one older robot epoch in a row (and none of the current) after which it is adopted
ADOPT_OLDER_EPOCH_STATES = 200


def estimate_message(
    state: m.RobotStateView | m.RobotState, est_out: Any, stamps: m.Stamps, observable_rows: np.ndarray
) -> m.ContactEstimate:
    """Fill a :class:`ContactEstimate` from the algorithm's output (first contact reported); the
    state's echo carries the state's own (already validated) lists, no copy. The service publishes
    the same bytes written by :class:`~anycontact.common.estimation.wire.EstimateWriter` (this is
    its reference: tests/test_estimator_wire.py)."""
    ok = est_out.point_status == PointStatus.OK
    known = est_out.n_contacts > 0
    rank = min(int(est_out.rank), 3) if ok else 0
    observable_rows[:] = 0.0
    if rank:
        observable_rows[:rank] = est_out.basis[:3, :rank].T
    age = est_out.point_age_s
    echo = m.StateEcho.of(state)
    return m.ContactEstimate(
        seq=state.seq,
        stamps=stamps,
        state=echo,
        r=est_out.r.tolist(),
        detected=bool(est_out.detected),
        link=int(est_out.link[0]) if known else 0,
        point_link=est_out.point_link[0].tolist() if known else _ZERO3,
        point_world=est_out.point_world[0].tolist() if known else _ZERO3,
        F_hat=est_out.force[0].tolist(),
        observable=observable_rows.ravel().tolist(),
        rank=rank,
        point_age=float(age) if age < 1e300 else 0.0,
        point_stale=not ok,
        point_status=int(est_out.point_status),
        force_valid=bool(est_out.force_valid),
        isolated_link=int(est_out.isolated_link),
        link_consistent=bool(est_out.link_consistent),
        fit_error=_finite(est_out.fit_error_norm),
        fit_consistent=bool(est_out.fit_consistent),
        detection_ratio=_finite(est_out.detection_ratio),
        threshold=est_out.threshold_on.tolist(),
        n_contacts=int(est_out.n_contacts),
        sigma=est_out.sigma[:3].tolist() if ok else _ZERO3,
    )


def _finite(x: float) -> float:
    """A diagnostic scalar for the wire: non-finite (e.g. a ratio over a zero threshold) -> 0."""
    x = float(x)
    return x if -1e300 < x < 1e300 else 0.0


class EstimatorService(Service):
    def __init__(self, ctx: ServiceContext) -> None:
        super().__init__(ctx)
        self.params = ctx.robot_params()
        cfg: EstimatorServiceConfig = ctx.typed_config(self.params)
        self.torque_source = cfg.torque_source
        self.producer = cfg.producer
        self.estimator = ContactEstimator(self.params, cfg.algorithm(), period_s=ctx.period_s)
        warm_up(self.params, ctx.period_s)  # no cycle waits for a kernel compilation

        self._lock = threading.Lock()  # one state at a time through the estimator
        self._q = np.zeros(self.params.n)
        self._qd = np.zeros(self.params.n)
        self._tau = np.zeros(self.params.n)
        self._tau_cmd = np.zeros(self.params.n)
        self._cmd_seq = -1
        self._writer = EstimateWriter(self.estimator)
        self._observable = np.zeros((3, 3))  # estimate_message's scratch (integers beyond int64)
        self._last_seq = -1
        self._last_time = -np.inf
        self._epoch = 0  # the newest robot session (RobotState.epoch) seen
        self._older_run = 0  # consecutive states of one older epoch (and none of the current one)
        self.counters.update(
            {"states": 0, "estimates": 0, "resets": 0, "point_missing": 0, "point_stale": 0,
             "point_invalid": 0, "contact_msgs": 0, "commanded_missing": 0, "out_of_order": 0,
             "link_inconsistent": 0, "fit_inconsistent": 0, "stale_epoch": 0}
        )

    def setup(self) -> None:
        self.pub = self.publisher(self.topics.estimate)
        self.subscribe(self.topics.contacts, m.ContactLocation, self.on_contacts)
        if self.torque_source == "commanded":
            self.subscribe(self.topics.command(self.producer), m.TorqueCommand, self.on_command)
        # the view decodes only what the estimator reads of the state (same wire format, half the cost)
        self.subscribe(self.topics.state, m.RobotStateView, self.on_state, span="estimator",
                       control_from=topics.ROBOT)

    def extra_counters(self) -> dict[str, int]:
        return {"residual_gaps": self.estimator.residual.gaps, "detections": self.estimator.detector.onsets}

    # ------------------------------------------------------------------ inputs
    def on_contacts(self, loc: m.ContactLocation) -> None:
        """Perception's latest report replaces the previous one (links 0 = base are ignored)."""
        self.counters["contact_msgs"] += 1
        stamp = int(loc.frame_stamp or loc.pub_stamp)
        points = [
            ContactPoint(int(c.link), np.asarray(c.point_link, dtype=float), stamp) for c in loc.contacts if c.link > 0
        ]
        self.estimator.set_contact_points(points[:N_MAX_CONTACTS])

    def on_command(self, cmd: m.TorqueCommand) -> None:
        if cmd.seq > self._cmd_seq:
            self._tau_cmd[:] = cmd.tau
            self._cmd_seq = int(cmd.seq)

    def on_state(self, st: m.RobotStateView) -> None:
        t_recv = time.monotonic_ns()
        with self._lock:
            self._cycle(st, t_recv)

    # ------------------------------------------------------------------ the cycle
    def _admit(self, st: m.RobotStateView) -> bool:
        """Whether ``st`` is the next state to act on; resets the residual where a new session begins.

        - another epoch (RobotState.epoch): a newer one is a restarted robot service (reset); an
          older one is a replay and dropped (``stale_epoch``) -- unless for
          :data:`ADOPT_OLDER_EPOCH_STATES` states nothing but that session speaks (a robot restarted
          while the wall clock went back);
        - same epoch: a seq not above the last is a duplicate or reordered (``out_of_order``,
          dropped, whatever its clock); a KRC clock that went back is a new KRC session (reset);
        - no epoch (an older sender): a clock that went back, or the seq restarting while the clock
          goes on (a robot restart), resets; an older seq on the same clock is out of order.
        """
        c = self.counters
        if st.epoch and st.epoch != self._epoch:
            older = st.epoch < self._epoch
            self._older_run = self._older_run + 1 if older else 0
            if older and self._older_run < ADOPT_OLDER_EPOCH_STATES:
                c["stale_epoch"] += 1
                return False
            self._older_run = 0
            if self._epoch:
                self.estimator.reset()
                c["resets"] += 1
            self._epoch = int(st.epoch)
            return True
        self._older_run = 0
        if st.epoch:
            if st.seq <= self._last_seq:
                c["out_of_order"] += 1
                return False
            restarted = st.krc_time < self._last_time
        else:
            restarted = st.krc_time < self._last_time or (st.seq <= self._last_seq and st.krc_time > self._last_time)
            if not restarted and st.seq <= self._last_seq:
                c["out_of_order"] += 1
                return False
        if restarted:
            self.estimator.reset()
            c["resets"] += 1
        return True

    def _cycle(self, st: m.RobotStateView, t_recv: int) -> None:
        c = self.counters
        c["states"] += 1
        if not self._admit(st):
            return
        self._last_seq, self._last_time = int(st.seq), float(st.krc_time)
        self._q[:] = st.q
        self._qd[:] = st.qd
        if self.torque_source == "commanded":
            if self._cmd_seq != st.seq - 1:
                c["commanded_missing"] += 1
            np.add(self._tau_cmd, st.gravity, out=self._tau)
        else:
            self._tau[:] = st.tau_J
        now = st.stamps.meas_recv or t_recv
        out = self.estimator.step(float(st.krc_time), int(now), self._q, self._qd, self._tau)
        status = out.point_status
        if status == PointStatus.MISSING:
            c["point_missing"] += 1
        elif status == PointStatus.STALE:
            c["point_stale"] += 1
        elif status == PointStatus.INVALID:
            c["point_invalid"] += 1
        elif out.detected:  # cross-checks of perception's point against the residual
            c["link_inconsistent"] += not out.link_consistent
            c["fit_inconsistent"] += not out.fit_consistent
        stamps = st.stamps
        stamps.est_recv = t_recv
        stamps.est_pub = time.monotonic_ns()
        self.pub.put(self._encode(st))
        c["estimates"] += 1

    def _encode(self, st: m.RobotStateView) -> bytes:
        """The estimate's payload: written by one compiled call (:class:`EstimateWriter`), the bytes
        of ``messages.encode(estimate_message(...))``, which encodes it instead when an integer of
        the state is beyond int64."""
        w = self._writer
        stamps = msgspec.structs.astuple(st.stamps)
        if max(stamps) < 2**63:  # int64 (a monotonic clock in ns always is)
            w.stamps[:] = stamps
            payload = w.encode(st, self._q, self._qd)
            if payload is not None:
                return payload
        return m.encode(estimate_message(st, self.estimator.out, st.stamps, self._observable))


def run(ctx: ServiceContext) -> int:
    return EstimatorService(ctx).run()
