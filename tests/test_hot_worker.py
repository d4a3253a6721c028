"""The hot worker (``wait = "hot"`` of the estimator and the controller, common/rt.py) and the
shadow steps it pre-warms with: every input is handled once, in order, whenever it comes (early,
on time, after the spin window); a failing step never stops it; a dry run changes no output."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from anycontact.common import messages as m
from anycontact.common.config import ConfigError, convert_config
from anycontact.common.estimation.estimator import ContactEstimator
from anycontact.common.rt import HotWorker
from anycontact.services.controller.config import ControllerServiceConfig
from anycontact.services.estimator.config import EstimatorServiceConfig
from anycontact.services.estimator.service import ShadowStep

PERIOD = 0.02  # long enough that a loaded CI host's thread wake-ups stay well inside the windows


def test_every_input_once_in_order_early_on_time_and_late() -> None:
    handled: list[tuple[int, str]] = []
    dry_calls = []
    cond = threading.Condition()

    def handle(item, t_ns):
        with cond:
            handled.append((item, threading.current_thread().name))
            cond.notify_all()

    worker = HotWorker(handle, PERIOD, lead_us=3000, spin_us=6000, dry=lambda: dry_calls.append(1),
                       name="hot-test").start()
    try:
        t0 = time.monotonic()
        offsets = [0.0]
        for k in range(1, 11):  # on time: one period apart
            offsets.append(k * PERIOD)
        offsets.append(offsets[-1] + 0.004)  # early: long before the next is due
        offsets.append(offsets[-1] + 3 * PERIOD)  # late: after the spin window (the worker blocked)
        offsets.append(offsets[-1] + PERIOD)
        for i, off in enumerate(offsets):
            time.sleep(max(0.0, t0 + off - time.monotonic()))
            worker.submit(i, time.monotonic_ns())
        worker.submit(len(offsets), time.monotonic_ns())  # two back to back: both handled, in order
        with cond:
            assert cond.wait_for(lambda: len(handled) == len(offsets) + 1, timeout=5.0)
    finally:
        worker.stop()
    assert [i for i, _ in handled] == list(range(len(offsets) + 1))
    assert {name for _, name in handled} == {"hot-test"}  # the worker's thread, never the submitter's
    assert worker.handled == len(offsets) + 1 and worker.errors == 0
    assert worker.blocked >= 1  # the late one came from the blocking wait
    assert worker.in_spin >= 1 and worker.dry_runs >= 1 and dry_calls  # the on-time ones found it spinning


def test_failing_step_is_counted_and_the_worker_goes_on() -> None:
    seen = []

    def handle(item, t_ns):
        if item == 1:
            raise RuntimeError("law failed")
        seen.append(item)

    def dry():
        raise RuntimeError("dry failed")

    worker = HotWorker(handle, PERIOD, lead_us=2000, spin_us=2000, dry=dry).start()
    try:
        for i in range(4):
            worker.submit(i, time.monotonic_ns())
            time.sleep(PERIOD)
        end = time.monotonic() + 5.0
        while len(seen) < 3 and time.monotonic() < end:
            time.sleep(0.01)
    finally:
        worker.stop()
    assert seen == [0, 2, 3]
    assert worker.errors >= 1 and worker.dry_runs == 0 and worker.handled == 4


def test_lead_and_spin_must_fit_the_period() -> None:
    with pytest.raises(ValueError, match="below the period"):
        HotWorker(lambda i, t: None, 0.005, lead_us=3000, spin_us=2000)
    for cls in (EstimatorServiceConfig, ControllerServiceConfig):
        with pytest.raises(ConfigError, match='need wait = "hot"'):
            convert_config(cls, {"prewarm_us": 450}, "[services.x.config]")
        assert convert_config(cls, {"wait": "hot", "prewarm_us": 450, "spin_us": 200}, "[x]").wait == "hot"


def test_dry_runs_on_the_shadow_change_no_estimate(params) -> None:
    """The real estimator's outputs are bit for bit the same with shadow steps interleaved (no
    state shared through the model, the kernels' scratch or the writer)."""
    rng = np.random.default_rng(3)
    q0 = np.radians([10, 45, 10, -80, 20, 60, 10])
    states = []
    for k in range(1, 61):
        q = q0 + 0.01 * np.sin(0.1 * k + np.arange(7))
        tau = 5.0 * np.cos(0.05 * k + np.arange(7)) + rng.normal(0, 0.01, 7)
        st = m.RobotState(robot="t", seq=k, krc_time=k * 0.005, period=0.005, q=q.tolist(),
                          qd=(0.02 * np.cos(0.1 * k + np.arange(7))).tolist(), tau_J=tau.tolist(),
                          stamps=m.Stamps(meas_recv=k * 5_000_000), in_torque_mode=True)
        states.append(m.Decoder(m.RobotStateView).decode(m.encode(st)))

    def run(with_shadow: bool) -> list[np.ndarray]:
        est = ContactEstimator(params, period_s=0.005)
        shadow = ShadowStep(ContactEstimator(params, period_s=0.005))
        out = []
        for st in states:
            if with_shadow:
                shadow.run()
            out.append(est.step(st.krc_time, st.stamps.meas_recv, np.asarray(st.q), np.asarray(st.qd),
                                np.asarray(st.tau_J)).r.copy())
            shadow.state = st
        assert not with_shadow or shadow.estimator.residual is not est.residual
        return out

    plain, warmed = run(False), run(True)
    assert any(np.abs(r).max() > 0 for r in plain)
    for a, b in zip(plain, warmed, strict=True):
        np.testing.assert_array_equal(a, b)
