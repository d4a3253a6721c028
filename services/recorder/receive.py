"""Taking samples out of a Zenoh ``FifoChannel`` in batches, on one Python thread.

Iterating a channel (``for sample in sub``) wakes the thread for every sample: ~1 060 times/s in the
sim profile, each a futex wake-up, a GIL hand-over and a context switch, which cost more CPU than
taking the payload. Here the thread sleeps ``pause_s`` and then empties the channel with
``try_recv`` in one go; Zenoh's own threads keep filling the channel meanwhile (Rust side, no GIL),
so the pause costs no message as long as the channel holds ``pause_s`` of the worst burst (the
recorder's holds ~20 s of the sim profile's traffic; a full channel makes Zenoh's receiving wait,
it never drops). What a pause costs: the arrival time of each sample is only known to lie between
the previous look at the channel (found empty) and this one; the drain hands both over, and the
recorder spreads a batch's stamps evenly across that window (order exact, each stamp within
``pause_s`` of the true arrival; stamping the whole batch at the drain made replayed streams arrive
in bursts, and a replayed estimator saw the contact points interleave differently with the states).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

#: [s] the receive thread's pause between two drains: 100 wake-ups/s instead of one per sample,
#: and arrival stamps at most this late
RECEIVE_PAUSE_S = 0.01


def drain_until_closed(handler: Any, on_batch: Callable[[list[tuple[str, bytes]], int, int], None],
                       pause_s: float = RECEIVE_PAUSE_S, max_batch: int = 4096) -> int:
    """Empty ``handler`` (a subscriber's ``FifoChannel`` handler) every ``pause_s`` into
    ``on_batch([(key, payload), ...], since_ns, until_ns)`` until the subscriber is undeclared and its
    channel empty (what it still held is delivered first). Every sample of a batch arrived after
    ``since_ns`` (``time.monotonic_ns()`` of the previous look that found the channel empty) and before
    ``until_ns`` (this drain's end). A drain that reaches ``max_batch`` samples hands them over and
    goes on without pausing. Returns the number of samples delivered."""
    import zenoh

    try_recv, closed, total = handler.try_recv, zenoh.ZError, 0
    clock = time.monotonic_ns
    since_ns = clock()
    while True:
        batch: list[tuple[str, bytes]] = []
        append = batch.append
        ended = False
        try:
            while len(batch) < max_batch:
                sample = try_recv()
                if sample is None:
                    break
                append((str(sample.key_expr), sample.payload.to_bytes()))
        except closed:  # "channel is empty and closed": the subscriber was undeclared
            ended = True
        until_ns = clock()
        if batch:
            total += len(batch)
            on_batch(batch, since_ns, until_ns)
        if ended:
            return total
        since_ns = until_ns
        if len(batch) < max_batch:
            time.sleep(pause_s)
