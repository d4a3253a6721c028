"""``anycontact replay RUN``: publish a recording back onto Zenoh, at recorded or faster speed.

Substitute one service, keep the rest: replay everything except the stream the service under test
produces (``--exclude estimate``), run that service live against the replayed inputs, record or
compare its output. Each message is rebuilt exactly from the file (same fields, bit-identical
floats, same sequence numbers and the *recorded* monotonic stamps) and re-encoded in the wire
format. Messages go out in log-time order (the recorder's arrival order across streams), paced by
their recorded arrival times divided by ``--speed``; ``--speed 0`` sends as fast as the receivers
take them. Congestion control is BLOCK on every stream (an offline re-run must not lose input;
a stall delays the replay, reported as ``max_late_s``); ``--qos fabric`` uses the live QoS
(control streams DROP) to reproduce live conditions instead.

Stream selectors (``--only`` / ``--exclude``, comma-separated) match the stream segment
(``state``), ``service/stream`` (``estimator/estimate``) or a glob of either (``robot/*``).
``--robot NAME`` republishes under another robot instance name, so a replay never collides with a
live robot of the recorded name. Services that check the run key (``[zenoh] auth = "mac"``, every
profile's default) accept the replayed control streams only when they carry that run's tag:
``--run-dir DIR`` (the services' run directory) or ``--auth-key FILE`` tags them.
"""

from __future__ import annotations

import fnmatch
import json
import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from anycontact.common import messages as msgs
from anycontact.common import topics as tp
from anycontact.common.cli_help import parser as cli_parser
from anycontact.common.fabric_auth import FabricAuth, FabricKeyError, for_run_dir
from anycontact.common.recording.mcap_log import LogContents, LoggedMessage, read_log
from anycontact.common.recording.streams import decode_record
from anycontact.common.zenoh_session import StreamQoS, ZenohSession, ZenohSettings, qos_for


def matches(key: str, selectors: Iterable[str]) -> bool:
    """Does ``key`` (``anycontact/<robot>/<service>/<stream>``) match any selector?"""
    service, stream = tp.service_of(key), tp.stream_of(key)
    names = (stream, f"{service}/{stream}", key)
    return any(fnmatch.fnmatchcase(n, sel) for sel in selectors for n in names)


def select(messages: Iterable[LoggedMessage], only: list[str], exclude: list[str]) -> Iterator[LoggedMessage]:
    for msg in messages:
        if only and not matches(msg.topic, only):
            continue
        if exclude and matches(msg.topic, exclude):
            continue
        yield msg


def rename_robot(key: str, robot: str | None) -> str:
    if not robot:
        return key
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == tp.ROOT:
        return tp.key(robot, parts[2], parts[3])
    return key


@dataclass
class ReplayReport:
    published: dict[str, int] = field(default_factory=dict)
    skipped_undecodable: int = 0
    max_late_s: float = 0.0  # worst lateness of a publication against its schedule
    duration_s: float = 0.0
    recording_span_s: float = 0.0
    file_complete: bool = False
    truncated_reason: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dict(vars(self))


class Replayer:
    """Publishes the messages of one MCAP file on an open :class:`ZenohSession`."""

    def __init__(self, zs: ZenohSession, path: str | Path, *, speed: float = 1.0, robot: str | None = None,
                 only: list[str] | None = None, exclude: list[str] | None = None,
                 start_s: float = 0.0, end_s: float | None = None, live_qos: bool = False) -> None:
        if speed < 0:
            raise ValueError("speed must be >= 0 (0 = as fast as possible)")
        self.zs = zs
        self.path = Path(path)
        self.speed = speed
        self.robot = robot
        self.only = only or []
        # the recorder's own channels are never replayed: its status (a live recorder publishes
        # its own) and what it derived for viewing (the 3D scene)
        self.exclude = [*(exclude or []), f"{tp.RECORDER}/*"]
        self.start_s = start_s
        self.end_s = end_s
        self.live_qos = live_qos
        self._pubs: dict[str, Any] = {}

    def keys(self) -> list[str]:
        """The (renamed) keys this replay will publish, in order of first appearance."""
        seen: dict[str, None] = {}
        for msg in select(read_log(self.path), self.only, self.exclude):
            seen.setdefault(rename_robot(msg.topic, self.robot))
        return list(seen)

    def _publisher(self, key: str) -> Any:
        pub = self._pubs.get(key)
        if pub is None:
            qos = qos_for(key)
            if not self.live_qos:  # offline: let the receivers set the pace, drop nothing
                qos = StreamQoS(zenoh.CongestionControl.BLOCK, qos.priority, qos.express)
            pub = self._pubs[key] = self.zs.publisher(key, qos)
        return pub

    def declare(self, keys: Iterable[str]) -> None:
        for k in keys:
            self._publisher(k)

    def wait_for_subscribers(self, streams: list[str], timeout_s: float) -> bool:
        """Wait until the publishers of the selected streams each have a matching subscriber."""
        wanted = [k for k in self._pubs if matches(k, streams)]
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self.zs.stop.is_set():
            if wanted and all(self._pubs[k].matching_status.matching for k in wanted):
                time.sleep(0.2)  # let the routes settle
                return True
            time.sleep(0.02)
        return False

    def run(self) -> ReplayReport:
        report = ReplayReport()
        contents = LogContents()
        t_wall0: int | None = None
        t_log0: int | None = None
        t_first_sel: int | None = None
        started = time.monotonic()
        for msg in select(read_log(self.path, contents), self.only, self.exclude):
            if self.zs.stop.is_set():
                break
            if t_log0 is None:
                t_log0 = msg.log_time_ns
            rel_s = (msg.log_time_ns - t_log0) / 1e9
            if rel_s < self.start_s:
                continue
            if self.end_s is not None and rel_s > self.end_s:
                break
            try:
                wire = msgs.encode(decode_record(msg.schema_name, msg.data, msg.encoding))
            except Exception:
                report.skipped_undecodable += 1
                continue
            if self.speed > 0:
                if t_wall0 is None:
                    t_wall0, t_first_sel = time.monotonic_ns(), msg.log_time_ns
                target = t_wall0 + int((msg.log_time_ns - t_first_sel) / self.speed)
                while (now := time.monotonic_ns()) < target:
                    time.sleep(min(0.002, (target - now) / 1e9))
                report.max_late_s = max(report.max_late_s, (time.monotonic_ns() - target) / 1e9)
            key = rename_robot(msg.topic, self.robot)
            self._publisher(key).put(wire)
            report.published[key] = report.published.get(key, 0) + 1
            report.recording_span_s = rel_s - self.start_s
        report.duration_s = time.monotonic() - started
        report.file_complete = contents.complete
        report.truncated_reason = contents.truncated_reason
        return report


def _csv(s: str | None) -> list[str]:
    return [x.strip() for x in s.split(",") if x.strip()] if s else []


def main(argv: list[str]) -> int:
    p = cli_parser("anycontact replay", __doc__.split("\n")[0])
    p.add_argument("run", help="MCAP file written by the recorder")
    p.add_argument("--speed", type=float, default=1.0, help="1 = recorded pace, 4 = 4x faster, 0 = as fast as possible")
    p.add_argument("--only", help="replay only these streams (comma-separated selectors)")
    p.add_argument("--exclude", help="do not replay these streams (e.g. estimate to re-run the estimator)")
    p.add_argument("--robot", help="publish under this robot instance name instead of the recorded one")
    p.add_argument("--start", type=float, default=0.0, help="skip the first S seconds of the recording")
    p.add_argument("--end", type=float, help="stop at S seconds into the recording")
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config file")
    p.add_argument("--wait-for", help="before starting, wait until these streams have a subscriber")
    p.add_argument("--wait-timeout", type=float, default=10.0, help="how long --wait-for may wait [s]")
    p.add_argument("--qos", choices=("block", "fabric"), default="block",
                   help="block (default): never drop; fabric: the live per-stream QoS (control streams DROP)")
    p.add_argument("--list", action="store_true", help="only list the streams in the file and their counts")
    p.add_argument("--run-dir", help="tag the control streams with this run directory's key (fabric.key)")
    p.add_argument("--auth-key", help="tag the control streams with this key file")
    a = p.parse_args(argv)
    if not Path(a.run).is_file():
        print(f"anycontact replay: no such file {a.run}", file=sys.stderr)
        return 2
    if a.list:
        counts: dict[str, int] = {}
        contents = LogContents()
        for msg in read_log(a.run, contents):
            counts[msg.topic] = counts.get(msg.topic, 0) + 1
        for k, n in sorted(counts.items()):
            print(f"{n:8d}  {k}")
        if not contents.complete:
            print(f"(file not closed by the recorder: {contents.truncated_reason})")
        return 0
    settings = ZenohSettings(mode="peer", connect=a.connect, listen=a.listen or ["tcp/127.0.0.1:0"],
                             config_file=a.zenoh_config)
    auth = None
    if a.run_dir or a.auth_key:
        try:
            auth = FabricAuth.from_file(a.auth_key) if a.auth_key else for_run_dir(a.run_dir)
        except FabricKeyError as exc:
            print(f"anycontact replay: {exc}", file=sys.stderr)
            return 2
    with ZenohSession(settings, auth=auth) as zs:
        rep = Replayer(zs, a.run, speed=a.speed, robot=a.robot, only=_csv(a.only), exclude=_csv(a.exclude),
                       start_s=a.start, end_s=a.end, live_qos=a.qos == "fabric")
        rep.declare(rep.keys())
        if a.wait_for and not rep.wait_for_subscribers(_csv(a.wait_for), a.wait_timeout):
            print(f"anycontact replay: no subscriber for {a.wait_for} within {a.wait_timeout} s", file=sys.stderr)
            return 3
        report = rep.run()
        time.sleep(0.3)  # let the last messages leave before the session closes
    print(json.dumps(report.as_dict()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
