"""Perception stand-in service for the stack experiments: the emulator's true contact point as the
contact location, in its own process.

Input ``sim/ground_truth`` (:class:`anycontact.common.messages.GroundTruth`), output ``perception/contacts``
(:class:`anycontact.common.messages.ContactLocation`): every ``every``-th ground-truth sample (config, default
3) becomes one location message with the true contacts (link, point in the link frame and in the
world, confidence 1), stamped now (capture = publish: the truth has no camera latency); no contact
→ ``contacts == []``, which the estimator applies at once (contact ended).

Why a service and not a callback in the experiment's process: that process is a SCHED_OTHER
Python program doing other work; in one run it relayed nothing for 0.85 s, the estimator marked
the point stale mid-hold and the force law released. As a service it gets its own process and
the profile's ``rt_priority``. Only the experiments use it (``anycontact.experiments.stack``).
"""

from __future__ import annotations

import time

from anycontact.common import messages as m
from anycontact.services.runtime import Service, ServiceContext


class ContactRelayService(Service):
    def __init__(self, ctx: ServiceContext) -> None:
        super().__init__(ctx)
        self.every = self.ctx.typed_config().every
        self._n = 0
        self.counters.update({"ground_truth": 0, "locations_sent": 0})

    def setup(self) -> None:
        self.pub = self.publisher(self.topics.contacts)
        self.subscribe(self.topics.ground_truth, m.GroundTruth, self.on_ground_truth)

    def on_ground_truth(self, g: m.GroundTruth) -> None:
        self._n += 1
        self.counters["ground_truth"] += 1
        if self._n % self.every:
            return
        now = time.monotonic_ns()
        pts = [m.ContactPoint(link=c.link, point_link=list(c.point_link), point_world=list(c.point_world),
                              confidence=1.0) for c in g.contacts]
        # pub_seq: this relay's own contiguous counter (the recorder's gap accounting; frame_seq, the
        # ground-truth count, advances by ``every`` per message and read as every-1 losses per message)
        self.pub.put(m.encode(m.ContactLocation(robot=self.ctx.robot, frame_seq=self._n, frame_stamp=now,
                                                pub_stamp=now, contacts=pts,
                                                pub_seq=self.counters["locations_sent"])))
        self.counters["locations_sent"] += 1


def run(ctx: ServiceContext) -> int:
    return ContactRelayService(ctx).run()
