"""The camera (kinect-sim) and perception services as real processes on a real Zenoh fabric.

The test process plays the hub (a Zenoh router on a free loopback port), the robot (RobotState at
200 Hz) and the simulator (GroundTruth with q and the hand pose). kinect-sim renders what the
ground truth says, perception localises from the depth frames and the robot states only. The
hand is first away, then touches link 4 at a known point, then leaves; perception's status says
when it is ready (able to locate) and when it no longer is.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from repo import REPO_ROOT

from anycontact.common import fabric_auth
from anycontact.common import messages as m
from anycontact.common.perception.geometry import RobotSurface
from anycontact.common.profile import parse_profile
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, router_settings
from anycontact.evaluation import localisation as ev
from anycontact.launcher.supervisor import free_tcp_port
from anycontact.services.cameras.kinect_sim import HIDDEN_POS, KinectSim, KinectSimConfig, pose7
from anycontact.services.cameras.replay import DepthRecorder
from anycontact.services.cameras.service import frame_message
from anycontact.services.perception.service import PerceptionCore

pytestmark = pytest.mark.integration

Q_HOME = np.radians([0, 30, 0, -60, 0, 60, 0])


def test_perception_core_pairs_frames_with_the_nearest_state(params) -> None:
    core = PerceptionCore(params, "r", background_frames=0, max_state_offset_s=0.01)
    frame = m.DepthFrame(seq=1, stamp=1_000_000_000, width=4, height=2, depth=bytes(16), fx=2, fy=2, cx=1.5, cy=0.5)
    assert core.on_frame(frame) is None and core.counters["no_state"] == 1  # no state yet
    for k in range(10):
        st = m.RobotState(seq=k + 1, q=(Q_HOME + 0.01 * k).tolist())
        st.stamps.meas_recv = 1_000_000_000 + (k - 5) * 5_000_000
        core.on_state(st)
    out = core.on_frame(frame)
    assert out is not None and out.robot_seq == 6 and out.contacts == []
    frame.stamp = 2_000_000_000  # far from every state
    assert core.on_frame(frame) is None and core.counters["no_state"] == 2
    bad = m.DepthFrame(seq=2, stamp=1_000_000_000, width=4, height=2, depth=bytes(10))
    assert core.on_frame(bad) is None and core.counters["bad_frames"] == 1


def test_perception_locates_from_its_first_frame(params) -> None:
    """No learning pause: the first frame paired with a state is located (and starts the background),
    the second one already finds a touch; the core reports ready from then on."""
    core = PerceptionCore(params, "r")
    touch = touch_link4(params)
    assert core.readiness(10**9) == (False, "not ready: no depth frame yet")
    with KinectSim(KinectSimConfig(seed=6), params) as sim:
        for k, (hand, forearm) in enumerate([(None, None), (touch.hand, touch.forearm)]):
            stamp = 1_000_000_000 + k * 33_333_333
            st = m.RobotState(seq=k + 1, q=Q_HOME.tolist())
            st.stamps.meas_recv = stamp
            core.on_state(st)
            out = core.on_frame(_wire(sim.render(Q_HOME, hand, forearm, stamp_ns=stamp)))
            assert out is not None, core.counters
            assert out.pub_seq == k and out.frame_seq == k + 1
            assert [c.link for c in out.contacts] == ([] if k == 0 else [4])
            if k == 0:
                assert core.readiness(10**9)[0]
                assert core.readiness_counters(10**9)["ready"] == 1
    assert core.counters["processed"] == 2 and core.counters["background_frames"] == 2
    err = np.linalg.norm(np.asarray(out.contacts[0].point_world) - touch.contact_world)
    assert err < 0.03
    ready, why = core.readiness(10**9, now_ns=core.last_located_ns + 2 * 10**9)
    assert not ready and why.startswith("not ready: nothing located")


def _wire(frame) -> m.DepthFrame:
    """A DepthFrame through the wire format, as the service receives it."""
    return m.Decoder(m.DepthFrame).decode(m.encode(frame_message(frame)))


@contextlib.contextmanager
def services_running(tmp_path: Path, camera_config: dict, background_frames: int = 5):
    """A router in this process and the camera + perception services as real processes."""
    robot = f"perc-{uuid.uuid4().hex[:8]}"
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    raw = {
        "profile": {"name": "perc-test", "robot": robot, "run_dir": str(tmp_path)},
        "zenoh": {"router": endpoint},
        "services": {
            "camera": {"module": "anycontact.services.cameras", "config": camera_config},
            "perception": {"module": "anycontact.services.perception",
                           "config": {"background_frames": background_frames}},
        },
    }
    parse_profile(raw)  # validate
    path = tmp_path / "profile.json"
    path.write_text(json.dumps(raw))
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), MUJOCO_GL="egl", PYTHONUNBUFFERED="1")
    procs: list[subprocess.Popen] = []
    logs = []
    # the test plays the robot: its states carry the run's tag (common/fabric_auth.py)
    with ZenohSession(router_settings(endpoint), handle_signals=False, auth=fabric_auth.for_run_dir(tmp_path)) as zs:
        try:
            for name in ("camera", "perception"):
                logs.append(open(tmp_path / f"{name}.log", "wb"))  # noqa: SIM115 - closed below
                procs.append(
                    subprocess.Popen(
                        [sys.executable, "-m", "anycontact.services.run_service", name, "--config", str(path)],
                        cwd=str(REPO_ROOT),
                        env=env,
                        stdout=logs[-1],
                        stderr=subprocess.STDOUT,
                        stdin=subprocess.DEVNULL,
                    )
                )
            yield zs, Topics(robot), procs, tmp_path
        finally:
            for p in procs:
                if p.poll() is None:
                    p.terminate()
            for p in procs:
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            for f in logs:
                f.close()


@pytest.fixture()
def fabric(tmp_path: Path):
    with services_running(tmp_path, {"driver": "kinect_sim", "seed": 4}) as f:
        yield f


class Collector:
    """Collects ContactLocation messages from the fabric; checks the services stay up meanwhile."""

    def __init__(self, zs: ZenohSession, topics: Topics, procs: list[subprocess.Popen], tmp: Path) -> None:
        self.results: list[m.ContactLocation] = []
        self.lock = threading.Lock()
        self.dec = m.Decoder(m.ContactLocation)
        self.procs, self.tmp = procs, tmp
        self.sub = zs.subscriber(topics.contacts, self._on)

    def _on(self, sample) -> None:
        msg = self.dec.decode_sample(sample)
        if msg is not None:
            with self.lock:
                self.results.append(msg)

    def clear(self) -> None:
        with self.lock:
            self.results.clear()

    def logs(self) -> str:
        return "".join((self.tmp / f"{n}.log").read_text()[-3000:] for n in ("camera", "perception"))

    def wait_for(self, pred, timeout: float) -> list[m.ContactLocation]:
        t_end = time.monotonic() + timeout
        got: list[m.ContactLocation] = []
        while time.monotonic() < t_end:
            for p in self.procs:
                assert p.poll() is None, self.logs()
            with self.lock:
                got = list(self.results)
            if pred(got):
                return got
            time.sleep(0.05)
        raise AssertionError(f"timed out; {len(got)} results\n{self.logs()}")


def publish_robot_state(zs: ZenohSession, topics: Topics, q: np.ndarray, stop: threading.Event, gt=None) -> None:
    """The robot (200 Hz RobotState at q) and, when ``gt`` gives poses, the simulator's ground truth."""
    pub_state = zs.publisher(topics.state)
    pub_gt = zs.publisher(topics.ground_truth) if gt is not None else None
    seq = 0
    next_t = time.monotonic()
    while not stop.is_set():
        seq += 1
        st = m.RobotState(robot=topics.robot, seq=seq, fri_seq=seq % 65536, q=q.tolist())
        st.stamps.meas_recv = time.monotonic_ns()
        pub_state.put(m.encode(st))
        if pub_gt is not None:
            hand, forearm = gt()
            msg = m.GroundTruth(
                robot=topics.robot,
                seq=seq,
                time=seq * 0.005,
                stamp=time.monotonic_ns(),
                q=q.tolist(),
                hand_pose=hand.tolist(),
                forearm_pose=forearm.tolist(),
            )
            pub_gt.put(m.encode(msg))
        next_t += 0.005
        time.sleep(max(0.0, next_t - time.monotonic()))


def touch_link4(params) -> ev.Placement:
    surface = RobotSurface(params)
    surface.update(Q_HOME)
    cap = next(c for c in range(surface.n) if surface.link[c] == 4)
    options = [ev.place_hand(surface, cap, 0.5, a) for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)]
    return max(
        (p for p in options if ev.unambiguous(surface, p)), key=lambda p: ev.visible_from(KinectSimConfig().position, p)
    )


class StatusWatch:
    """The perception service's ServiceStatus messages."""

    def __init__(self, zs: ZenohSession, topics: Topics) -> None:
        self.dec = m.Decoder(m.ServiceStatus)
        self.seen: list[m.ServiceStatus] = []
        self.lock = threading.Lock()
        self.sub = zs.subscriber(topics.status("perception"), self._on)

    def _on(self, sample) -> None:
        msg = self.dec.decode_sample(sample)
        if msg is not None:
            with self.lock:
                self.seen.append(msg)

    def first(self, pred) -> m.ServiceStatus | None:
        with self.lock:
            return next((s for s in self.seen if pred(s)), None)

    def wait(self, pred, timeout_s: float) -> m.ServiceStatus | None:
        t_end = time.monotonic() + timeout_s
        while (found := self.first(pred)) is None and time.monotonic() < t_end:
            time.sleep(0.1)
        return found


def test_services_localise_a_touch_end_to_end(params, fabric) -> None:
    zs, topics, procs, tmp = fabric
    touch = touch_link4(params)
    hidden = pose7(HIDDEN_POS)
    phase = {"hand": hidden, "forearm": hidden}
    status = StatusWatch(zs, topics)
    col = Collector(zs, topics, procs, tmp)
    stop = threading.Event()
    thread = threading.Thread(
        target=publish_robot_state,
        args=(zs, topics, Q_HOME, stop, lambda: (phase["hand"], phase["forearm"])),
        daemon=True,
    )
    thread.start()
    try:
        # 1. hand away: the services start and report "no contact" from the first frame on
        got = col.wait_for(lambda r: len(r) >= 10, 60.0)
        assert all(r.contacts == [] for r in got)
        assert all(r.robot_seq > 0 and r.pub_stamp >= r.frame_stamp for r in got)
        assert got[0].pub_seq == 0
        ready = status.first(lambda s: s.counters.get("ready") == 1)
        assert ready is not None, (status.seen, col.logs())
        assert ready.message == "ready: locating" and ready.state == "running", ready
        assert 0 <= ready.counters["ready_after_ms"] < 1000, ready  # the first frame is located: no learning pause
        # 2. the hand touches link 4
        col.clear()
        phase["hand"], phase["forearm"] = touch.hand, touch.forearm
        got = col.wait_for(lambda r: sum(bool(x.contacts) for x in r) >= 10, 30.0)
        for r in [r for r in got if r.contacts][-10:]:
            assert [c.link for c in r.contacts] == [4]
            err = np.linalg.norm(np.asarray(r.contacts[0].point_world) - touch.contact_world)
            assert err < 0.03, err
        # 3. the hand leaves: no contact again
        phase["hand"] = phase["forearm"] = hidden
        col.clear()
        got = col.wait_for(lambda r: len(r) >= 15, 30.0)
        assert all(r.contacts == [] for r in got[5:])  # frames in flight at the switch may still show it
        latency_ms = [(r.pub_stamp - r.frame_stamp) / 1e6 for r in got]
        last = status.wait(lambda s: s.counters.get("processed", 0) >= 20 and "locate_us_p50" in s.counters, 5.0)
        assert last is not None, status.seen[-1:]
        assert 0 < last.counters["locate_us_p50"] <= last.counters["locate_us_p99"] < 10**6, last.counters
        # the parts of locate: each at most the whole (medians of the same frames)
        assert 0 <= last.counters["queue_us_p50"] <= last.counters["locate_us_p50"], last.counters
        assert 0 < last.counters["localise_us_p50"] <= last.counters["locate_us_p50"], last.counters
        assert np.median(latency_ms) < 300.0  # sanity only (a loaded 2-core machine); figures: bench perception
        # 4. the camera goes away: nothing more to locate, readiness drops
        procs[0].terminate()
        dropped = status.wait(lambda s: s.counters.get("ready") == 0 and s.stamp > ready.stamp, 15.0)
        assert dropped is not None and dropped.message == "not ready: nothing located for over 1 s", col.logs()
    finally:
        stop.set()
        thread.join(timeout=2)
        col.sub.undeclare()
        status.sub.undeclare()


def test_a_replayed_recording_is_localised_like_a_live_camera(params, tmp_path) -> None:
    """Record kinect-sim frames to a file; the camera service replays it; perception cannot tell."""
    touch = touch_link4(params)
    path = tmp_path / "touch.depthrec"
    sim = KinectSim(KinectSimConfig(seed=9), params)
    with sim, DepthRecorder(path, sim.intrinsics, sim.T_world_cam, source="kinect-sim") as rec:
        for k in range(20):
            on = k >= 10  # hand away, then touching; the replay loops
            rec.write(
                sim.render(Q_HOME, touch.hand if on else None, touch.forearm if on else None, stamp_ns=k * 33_333_333)
            )
    with services_running(
        tmp_path, {"driver": "replay", "path": str(path), "realtime": True, "loop": True}, background_frames=0
    ) as (
        zs,
        topics,
        procs,
        tmp,
    ):
        col = Collector(zs, topics, procs, tmp)
        stop = threading.Event()
        thread = threading.Thread(target=publish_robot_state, args=(zs, topics, Q_HOME, stop), daemon=True)
        thread.start()
        try:
            got = col.wait_for(lambda r: sum(bool(x.contacts) for x in r) >= 8 and len(r) >= 25, 60.0)
            touching = [r for r in got if r.contacts]
            assert len(touching) < len(got)  # the hand-away half of the loop reports no contact
            for r in touching:
                assert [c.link for c in r.contacts] == [4]
                assert np.linalg.norm(np.asarray(r.contacts[0].point_world) - touch.contact_world) < 0.03
        finally:
            stop.set()
            thread.join(timeout=2)
            col.sub.undeclare()
