"""The recorder's batch receive: Zenoh's channel emptied every few ms by one thread, nothing lost,
order kept, what the channel held at the undeclare still delivered; batches enqueued in one go."""

from __future__ import annotations

import itertools
import threading
import time

import zenoh

from anycontact.services.recorder.core import Recorder
from anycontact.services.recorder.receive import drain_until_closed


def test_a_drained_channel_delivers_every_sample_in_order_in_few_batches_and_ends_with_the_undeclare():
    session = zenoh.open(zenoh.Config())
    try:
        sub = session.declare_subscriber("rec5test/**", zenoh.handlers.FifoChannel(5000))
        pub = session.declare_publisher("rec5test/a")
        batches: list[list[tuple[str, bytes]]] = []
        windows: list[tuple[int, int]] = []
        total: list[int] = []

        def on_batch(batch: list[tuple[str, bytes]], since_ns: int, until_ns: int) -> None:
            batches.append(batch)
            windows.append((since_ns, until_ns))

        t = threading.Thread(target=lambda: total.append(drain_until_closed(sub.handler, on_batch, 0.02)))
        t.start()
        n = 2000
        for i in range(n):
            pub.put(i.to_bytes(4, "little"))
            if i % 200 == 0:
                time.sleep(0.005)
        time.sleep(0.1)
        sub.undeclare()  # what the channel still holds is delivered, then the drain returns
        t.join(5.0)
        assert not t.is_alive()
        got = [int.from_bytes(p, "little") for b in batches for _, p in b]
        assert got == list(range(n))
        assert total == [n]
        assert {k for b in batches for k, _ in b} == {"rec5test/a"}
        # one wake-up per sample would give 2 000 batches; 20 ms pauses over < 1 s give far fewer
        assert len(batches) < n / 10
        # the windows follow each other: each batch's samples arrived after the previous look
        assert all(a < b for a, b in windows) and all(w1[1] <= w2[0] for w1, w2 in itertools.pairwise(windows))
    finally:
        session.close()


def test_a_batch_is_stamped_across_its_window_counted_and_cut_at_the_queue_limit():
    rec = Recorder(max_queue_bytes=250)
    rec.on_samples([("a", b"x" * 100), ("b", b"y" * 100), ("c", b"z" * 100)], until_ns=5)
    assert rec.received == 3 and rec.dropped_overflow == 1 and rec.batch_high_water == 3
    assert rec.status()["queue_bytes"] == 200
    items = [rec._queue.get_nowait() for _ in range(2)]
    assert items == [("a", b"x" * 100, 5), ("b", b"y" * 100, 5)]
    rec.on_samples([("d", b"")], until_ns=1)  # a stamp never goes back: file order = time order
    assert rec._queue.get_nowait() == ("d", b"", 5)
    rec.on_samples([("e", b""), ("f", b""), ("g", b"")], since_ns=100, until_ns=400)  # spread, in order
    assert [rec._queue.get_nowait()[2] for _ in range(3)] == [200, 300, 400]
    rec.on_samples([("h", b""), ("i", b"")], since_ns=300, until_ns=600)  # a window reaching back starts at 400
    assert [rec._queue.get_nowait()[2] for _ in range(2)] == [500, 600]
