"""Depth-sized frames from one open session to another: how many arrived, whole, and through shared
memory (used by the fabric's and the secure fabric's shared-memory tests)."""

from __future__ import annotations

import time

import zenoh

from anycontact.common.zenoh_session import ZenohSession

FRAME_BYTES = 614_520  # a 640x480 DepthFrame on the wire


def send_frames(cam: ZenohSession, rec: ZenohSession, key: str, n: int = 12,
                settle_s: float = 0.5) -> tuple[int, int, int]:
    """Publish ``n`` distinct frames on ``key`` from ``cam`` (the fabric's QoS for the key) to a
    channel subscriber of ``rec``; (received, intact and in order, arrived in shared memory)."""
    frames = [bytes([i]) * FRAME_BYTES for i in range(n)]
    sub = rec.session.declare_subscriber(key, zenoh.handlers.FifoChannel(64))
    got: list[tuple[bool, bytes]] = []
    try:
        pub = cam.publisher(key)
        time.sleep(settle_s)
        for f in frames:
            pub.put(f)
            time.sleep(0.02)
        end = time.monotonic() + 5.0
        while len(got) < n and time.monotonic() < end:
            sample = sub.handler.try_recv()
            if sample is None:
                time.sleep(0.01)
                continue
            got.append((sample.payload.as_shm() is not None, sample.payload.to_bytes()))
    finally:
        sub.undeclare()
    intact = sum(data == frames[i] for i, (_, data) in enumerate(got))
    return len(got), intact, sum(in_shm for in_shm, _ in got)
