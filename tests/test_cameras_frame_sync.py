"""kinect-sim's choice of the state to render and its capture stamp (services/cameras/service.py FrameSync)."""

from __future__ import annotations

import pytest

from anycontact.common import messages as m
from anycontact.services.cameras.service import FrameSync

T = 0.005


def _gt(k: int, fri_seq: int) -> m.GroundTruth:
    # the emulator's ground truth after the physics step that computed the state of KRC time k T,
    # labelled (as the sim bridge does) with the FRI seq of the measurement before the one carrying it
    return m.GroundTruth(seq=0, fri_seq=fri_seq, time=k * T, stamp=1_000 + k, q=[0.1 * k] * 7)


def _state(k: int, fri_seq: int, meas_recv: int) -> m.RobotState:
    st = m.RobotState(seq=k, fri_seq=fri_seq, krc_time=k * T, q=[0.1 * k] * 7)
    st.stamps.meas_recv = meas_recv
    return st


def test_state_sync_renders_the_ground_truth_of_the_last_robot_state() -> None:
    sync = FrameSync("state", T)
    assert sync.pick() is None
    sync.on_state(_state(10, 11, 50_000))
    sync.on_ground_truth(_gt(10, 10))  # state 10's ground truth, computed before its measurement left
    sync.on_ground_truth(_gt(11, 11))  # the next state's, already published
    gt, stamp = sync.pick()
    assert gt.time == pytest.approx(10 * T) and stamp == 50_000  # the state measured at that stamp
    assert sync.unsynced == 0
    sync.on_state(_state(11, 12, 55_000))
    gt, stamp = sync.pick()
    assert gt.time == pytest.approx(11 * T) and stamp == 55_000


def test_state_sync_falls_back_to_the_newest_ground_truth() -> None:
    sync = FrameSync("state", T)
    sync.on_state(_state(10, 11, 50_000))
    sync.on_state(_state(9, 10, 45_000))
    sync.on_ground_truth(_gt(12, 12))  # no ground truth of the last state (KRC time 9 T)
    gt, stamp = sync.pick()
    assert gt.time == pytest.approx(12 * T)
    assert stamp == 1_012  # neither its seq nor its FRI seq is known: its own stamp
    assert sync.unsynced == 1


def test_ground_truth_sync_stamps_by_the_label() -> None:
    sync = FrameSync("ground_truth", T)
    sync.on_state(_state(10, 11, 50_000))
    sync.on_state(_state(11, 12, 55_000))
    sync.on_ground_truth(_gt(12, 11))
    gt, stamp = sync.pick()
    assert gt.time == pytest.approx(12 * T) and stamp == 50_000  # the state labelled fri_seq 11
    assert sync.unsynced == 0


def test_unknown_sync_is_refused() -> None:
    with pytest.raises(ValueError, match="sync"):
        FrameSync("nearest", T)


def test_a_ground_truth_is_never_picked_twice() -> None:
    # sim-inproc's end: the robot service (which publishes the ground truth there) has stopped, so
    # neither a new state nor a new ground truth arrives; the last frame's state again, with its
    # old capture stamp, would only be an ever older duplicate
    sync = FrameSync("state", T)
    sync.on_state(_state(10, 11, 50_000))
    sync.on_ground_truth(_gt(10, 10))
    gt, stamp = sync.pick()
    assert gt.time == pytest.approx(10 * T) and stamp == 50_000
    assert sync.pick() is None and sync.pick() is None
    assert sync.repeated == 2 and sync.unsynced == 0 and sync.has_ground_truth
    sync.on_ground_truth(_gt(11, 11))
    sync.on_state(_state(11, 12, 55_000))  # the stream resumes: rendered at once
    gt, stamp = sync.pick()
    assert gt.time == pytest.approx(11 * T) and stamp == 55_000
    assert sync.repeated == 2


def test_fallback_repeats_are_refused_too() -> None:
    for rule in ("state", "ground_truth"):
        sync = FrameSync(rule, T)
        assert not sync.has_ground_truth
        sync.on_ground_truth(_gt(12, 12))
        assert sync.pick()[0].time == pytest.approx(12 * T)
        assert sync.pick() is None
        assert sync.repeated == 1 and sync.unsynced == (1 if rule == "state" else 0)
        sync.on_ground_truth(_gt(13, 13))  # a new ground truth (the state stream has stopped): rendered
        assert sync.pick()[0].time == pytest.approx(13 * T)
