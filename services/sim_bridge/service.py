"""The emulator process of the ``sim`` profiles: a KRC on UDP (FRI 1.x) or a Sunrise cabinet, and the ground truth.

It runs :class:`anycontact.hal.sim.krc_udp.KrcUdpLink` around :class:`anycontact.hal.sim.emulator.LwrEmulator`
(``protocol = "sunrise"``: :class:`anycontact.hal.sim.sunrise_udp.SunriseUdpLink` around a
:class:`anycontact.hal.sim.sunrise_cabinet.SunriseCabinet`), for the profile's ``robot_params``, sending
measurements to the robot service's backend (``fri_port`` on loopback) exactly as the controller would,
so the deployed UDP path is the one exercised. hal/ knows nothing of Zenoh: after every period's
physics step (``on_period``, outside the part that must meet the send deadline) this service
converts the emulator's ground truth to a :class:`GroundTruth` message and hands it to a publisher
thread (record QoS: BLOCK, so a recorder loses nothing; a bounded queue between them means a slow
subscriber can never delay the emulated KRC — overflow is counted as ``ground_truth_dropped``).

Configuration: :class:`anycontact.services.sim_bridge.config.SimBridgeConfig` (the ``[emulator]``
table = :class:`EmulatorConfig` fields; ``period_s`` defaults to the profile's). With
``scenario_start = "on_request"`` the virtual human's scenario waits for a start query on
``anycontact/<robot>/sim/scenario`` (:mod:`.scenario_clock`); the queryable answers its status in
either mode.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
from typing import Any

from anycontact.common import messages as m
from anycontact.common.zenoh_session import QOS_RECORD
from anycontact.services.robot.messages import ground_truth_message
from anycontact.services.runtime import Service, ServiceContext

log = logging.getLogger("anycontact.sim_bridge")


class SimBridgeService(Service):
    def __init__(self, ctx: ServiceContext) -> None:
        super().__init__(ctx)
        from anycontact.hal.sim.emulator import EmulatorConfig, LwrEmulator
        from anycontact.hal.sim.krc_udp import KrcLinkConfig, KrcUdpLink
        from anycontact.hal.sim.scenario_clock import ScenarioClock

        c = ctx.typed_config()
        table = c.emulator_table(ctx.period_s, ctx.profile.robot_params)
        held_name = table.pop("scenario", None) if c.scenario_start == "on_request" else None
        self.emulator = LwrEmulator(EmulatorConfig.from_dict(table))
        self.cabinet = None
        self.scenario_clock = ScenarioClock.for_emulator(self.emulator, held_name)
        self._queryable: Any = None
        link_cfg = KrcLinkConfig(remote=(c.fri_host, c.fri_port), bind=("127.0.0.1", c.krc_port), pacing=c.pacing,
                                 answer_window=c.answer_window)
        link_cfg.validate()
        self.gt_every = c.ground_truth_stride(ctx.period_s)
        if c.protocol == "sunrise":
            from anycontact.hal.sim.sunrise_cabinet import SunriseAppConfig, SunriseCabinet
            from anycontact.hal.sim.sunrise_udp import SunriseUdpLink

            self.cabinet = SunriseCabinet(self.emulator, SunriseAppConfig.from_dict(c.sunrise))
            emu = self.emulator
            self.link = SunriseUdpLink(self.cabinet, link_cfg, on_period=lambda _cab: self._on_period(emu))
        else:
            self.link = KrcUdpLink(self.emulator, link_cfg, on_period=self._on_period)
        self._queue: collections.deque[m.GroundTruth] = collections.deque()
        self._queue_max = 2000
        self._wake = threading.Event()
        self._periods = 0
        self.counters.update({"ground_truth": 0, "ground_truth_dropped": 0})

    def setup(self) -> None:
        assert self.zs is not None
        self.pub_gt = self.zs.publisher(self.topics.ground_truth, QOS_RECORD)
        self._worker = threading.Thread(target=self._publish_loop, name="gt-publisher", daemon=True)
        self._worker.start()
        self._queryable = self.zs.session.declare_queryable(self.topics.scenario, self.scenario_clock.on_query)
        self.link.open()
        host, port = self.link.local_address
        log.info("KRC at %s:%d -> robot at %s:%d", host, port, *self.link.config.remote)

    def _on_period(self, emulator: Any) -> None:
        self.scenario_clock.on_period()
        self._periods += 1
        if self._periods % self.gt_every:
            return
        if len(self._queue) >= self._queue_max:
            self.counters["ground_truth_dropped"] += 1
            return
        msg = ground_truth_message(emulator.ground_truth(), self.ctx.robot, 0)
        # the measurement this ground truth belongs to: its FRI sendSeqCount (uint16) is what the
        # recorder's gap accounting and the robot's seq are matched on
        msg.fri_seq = int(emulator.measurement.send_seq) & 0xFFFF
        msg.every = self.gt_every  # one message per gt_every periods: the recorder's gap accounting divides by it
        self._queue.append(msg)
        self._wake.set()

    def _publish_loop(self) -> None:
        while not self.stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            while self._queue:
                msg = self._queue.popleft()
                try:
                    self.pub_gt.put(m.encode(msg))
                    self.counters["ground_truth"] += 1
                except Exception:
                    self.counters["ground_truth_dropped"] += 1

    def extra_counters(self) -> dict[str, int]:
        out = {f"link_{k}": int(v) for k, v in self.link.counters.items()}
        out.update({f"emu_{k}": int(v) for k, v in getattr(self.emulator, "counters", {}).items()})
        if self.cabinet is not None:
            out.update({f"sunrise_{k}": int(v) for k, v in self.cabinet.counters.items()})
            out["sunrise_session_state"] = int(self.cabinet.state)
        out["scenario_running"] = int(self.scenario_clock.running is not None)
        return out

    def loop(self) -> None:
        watcher = threading.Thread(target=lambda: (self.stop.wait(), self.link.stop()), daemon=True)
        watcher.start()
        report = self.link.run()
        c = report.get("counters", {})
        log.info("emulator stopped after %s cycles: %s", report.get("cycles"), c)

    def teardown(self) -> None:
        if self._queryable is not None:
            with contextlib.suppress(Exception):
                self._queryable.undeclare()
            self._queryable = None
        self.link.stop()
        self.link.close()
        self._wake.set()
        if self._worker.is_alive():
            self._worker.join(timeout=2.0)


def run(ctx: ServiceContext) -> int:
    return SimBridgeService(ctx).run()
