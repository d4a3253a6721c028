"""A subscriber callback that raises: counted and reported while the service runs, counted but not
reported as an error once the service is in its stop sequence (a last callback then meets publishers
and a session being closed under it, which is expected, e.g. a composed process's stop)."""

from __future__ import annotations

import logging
import socket
import threading
import time
import uuid
from pathlib import Path

import pytest

from anycontact.common import messages as m
from anycontact.common.profile import parse_profile
from anycontact.common.topics import Topics
from anycontact.common.zenoh_session import ZenohSession, peer_settings, router_settings
from anycontact.services.runtime import Service, ServiceContext

pytestmark = pytest.mark.integration


class _Failing(Service):
    """Every command it receives makes its callback raise; its finish waits for the test."""

    def setup(self) -> None:
        self.calls = 0
        self.release = threading.Event()
        self.subscribe(self.topics.command(), m.TorqueCommand, self._on_command)

    def _on_command(self, cmd: m.TorqueCommand) -> None:
        self.calls += 1
        raise RuntimeError(f"failing on purpose (seq {cmd.seq})")

    def finish(self) -> int:
        self.release.wait(10)  # its subscribers still declared: the test delivers one more sample
        return super().finish()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _until(pred, timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        time.sleep(0.02)


def _errors(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.levelno >= logging.ERROR and "callback on" in r.getMessage()]


def _stop_notes(caplog: pytest.LogCaptureFixture) -> list[logging.LogRecord]:
    return [r for r in caplog.records if r.levelno == logging.DEBUG and "during the stop" in r.getMessage()
            and "seq 2" in r.getMessage()]


def test_a_failing_callback_is_reported_while_running_and_only_counted_during_the_stop(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    ep = f"tcp/127.0.0.1:{_free_port()}"
    robot = f"cb-{uuid.uuid4().hex[:8]}"
    prof = parse_profile({"profile": {"name": "t", "robot": robot, "run_dir": str(tmp_path)},
                          "zenoh": {"router": ep, "auth": "off"},
                          "services": {"sink": {"module": "anycontact.services.monitor"}}})
    topics = Topics(robot)
    caplog.set_level(logging.DEBUG, logger="anycontact")
    with ZenohSession(router_settings(ep), handle_signals=False):
        svc = _Failing(ServiceContext(prof, prof.service("sink")))
        th = threading.Thread(target=svc.run, daemon=True)
        th.start()
        try:
            with ZenohSession(peer_settings(ep), handle_signals=False) as zs:
                _until(lambda: zs.alive(topics.alive("sink"), 0.2), 20, "the service's token")
                pub = zs.publisher(topics.command())
                time.sleep(0.3)
                pub.put(m.encode(m.TorqueCommand(seq=1, producer="controller")))
                _until(lambda: _errors(caplog), 5, "the first failure's report")
                errors = _errors(caplog)
                assert len(errors) == 1 and "failing on purpose (seq 1)" in errors[0].getMessage()
                assert svc.counters["callback_errors"] == 1

                svc.stop.set()  # the loop ends; finish() holds with the subscriber still declared
                time.sleep(0.2)
                pub.put(m.encode(m.TorqueCommand(seq=2, producer="controller")))
                _until(lambda: _stop_notes(caplog), 5, "the failure during the stop")
                assert svc.counters["callback_errors"] == 2
                assert len(_errors(caplog)) == 1  # counted, not reported as an error
                assert svc.calls == 2
        finally:
            svc.stop.set()
            svc.release.set()
            th.join(timeout=10)
    assert not th.is_alive()
