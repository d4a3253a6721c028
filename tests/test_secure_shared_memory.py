"""Integration: depth frames over the secure fabric's shape (mTLS to a router with the generated
access control) still arrive whole, through shared memory between processes of one host, and over
the TLS link when the camera has shared memory off (:data:`anycontact.common.zenoh_session.SHARED_MEMORY`).

Real Zenoh sessions opened the way services open theirs (:class:`ZenohSettings` with a per-identity
JSON5 file, the fabric's fields on top), certificates from the project's own CA tooling.
"""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import pytest
from shm_frames import send_frames

from anycontact.common.zenoh_session import ZenohSession, ZenohSettings
from anycontact.launcher.supervisor import free_tcp_port
from anycontact.security import zenoh_config as zc
from anycontact.security.lab import make_certs

pytestmark = pytest.mark.integration


@pytest.fixture(scope="module")
def secure_files(tmp_path_factory: pytest.TempPathFactory) -> dict:
    tmp = tmp_path_factory.mktemp("secure-shm")
    certs_dir = make_certs(tmp / "certs", ("router", "camera", "recorder"))
    robot = f"shm-{uuid.uuid4().hex[:6]}"
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    configs = {"router": zc.router_config([endpoint], certs_dir, robot, ["camera", "recorder"], acl=True),
               "camera": zc.client_config("camera", [endpoint], certs_dir),
               "recorder": zc.client_config("recorder", [endpoint], certs_dir)}
    files = {}
    for name, cfg in configs.items():
        files[name] = tmp / f"{name}.json5"
        files[name].write_text(json.dumps(cfg))
    return {"files": files, "robot": robot, "endpoint": endpoint}


def _settings(files: dict[str, Path], name: str, endpoint: str, shm: bool = True) -> ZenohSettings:
    router = name == "router"
    return ZenohSettings(mode="router" if router else "client", connect=[] if router else [endpoint],
                         listen=[endpoint] if router else [], config_file=str(files[name]), gossip=False,
                         extra={} if shm else {"transport/shared_memory/enabled": False})


def _send_frames(secure_files: dict, camera_shm: bool) -> tuple[int, int, int]:
    """(received, intact, arrived in shared memory) of 12 frames camera -> recorder (shm_frames.py)."""
    files, ep, robot = secure_files["files"], secure_files["endpoint"], secure_files["robot"]
    with ZenohSession(_settings(files, "router", ep), handle_signals=False), \
            ZenohSession(_settings(files, "camera", ep, camera_shm), handle_signals=False) as cam, \
            ZenohSession(_settings(files, "recorder", ep), handle_signals=False) as rec:
        return send_frames(cam, rec, f"anycontact/{robot}/camera/depth", settle_s=1.0)


def test_depth_frames_through_the_secure_router_in_shared_memory(secure_files: dict) -> None:
    n, intact, in_shm = _send_frames(secure_files, camera_shm=True)
    assert (n, intact) == (12, 12)
    assert in_shm >= 10  # the first frame may take the link while the pool is set up


def test_depth_frames_over_tls_when_the_camera_has_no_shared_memory(secure_files: dict) -> None:
    assert _send_frames(secure_files, camera_shm=False) == (12, 12, 0)
