"""``anycontact compile [--check]``: compile every numba kernel once, into numba's cache.

The services' hot path (robot model, residual, control laws, safety layer), the emulator's
integrator, the depth pipeline (kinect-sim's ray cast and noise, perception's per-pixel pass) and
the Sunrise FRI monitoring decoder are numba kernels cached next to their sources
(``__pycache__/*.nbi``). A first compilation takes about a minute on a 2-core machine; loaded from
the cache, well under a second per process. The checkout's ``deploy/setup.sh`` runs this once;
``anycontact up`` runs it when the cache is missing (a fresh wheel install), so no service spends
its start-up timeout compiling.

``--check``: exit 0 when every kernel module has a cache, 1 when one has none (nothing compiled).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import time
from pathlib import Path

from anycontact.common.cli_help import parser

#: modules holding cached kernels, relative to the installed layers (anycontact.common.paths)
KERNEL_MODULES = (
    "common/kernels.py",
    "common/estimation/kernels.py",
    "common/estimation/wire.py",
    "common/control/kernels.py",
    "common/perception/kernels.py",
    "common/recording/depth_codec_kernels.py",
    "hal/sim/cartesian.py",
    "hal/sim/command_check.py",
    "hal/sim/command_period.py",
    "hal/sim/fri_timing.py",
    "hal/sim/krc_measurement.py",
    "hal/sim/period_kernel.py",
    "hal/sim/rigid_body.py",
    "hal/sim/safety.py",
    "hal/sim/torque_loop.py",
    "hal/sunrise/kernel.py",
    "services/cameras/depth_kernels.py",
    "services/robot/state_wire.py",
)


def _module_files() -> list[Path]:
    layers = _layers()
    return [layers / m for m in KERNEL_MODULES]


#: the interpreter tag numba puts in its cache file names (``<module>.<function>-<line>.py311.nbi``)
PY_TAG = f"py{sys.version_info.major}{sys.version_info.minor}"
_NUMBA_IMPORTS = (b"import numba", b"from numba")


def _layers() -> Path:
    from anycontact.common.paths import DEPLOY_DIR

    return DEPLOY_DIR.parent


def numba_sources(root: Path | None = None) -> list[Path]:
    """Every module under ``common/``, ``hal/`` and ``services/`` of ``root`` (the installed layers)
    that imports numba, sorted: the sources a kernel cache can depend on."""
    root = _layers() if root is None else root
    out = []
    for layer in ("common", "hal", "services"):
        for f in (root / layer).rglob("*.py"):
            text = f.read_bytes()
            if any(i in text for i in _NUMBA_IMPORTS):
                out.append(f)
    return sorted(out)


def kernel_fingerprint(root: Path | None = None) -> str:
    """SHA-256 over the relative paths and contents of :func:`numba_sources`."""
    root = _layers() if root is None else root
    h = hashlib.sha256()
    for f in numba_sources(root):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _stamp(root: Path) -> Path:
    return root / "common" / "__pycache__" / f"numba-kernels.{PY_TAG}.sha256"


def caches_are_stale(root: Path | None = None) -> bool:
    """Whether this interpreter's kernel caches were built from other sources than today's (or it is not
    known what from: no fingerprint kept). Reads only."""
    root = _layers() if root is None else root
    try:
        return _stamp(root).read_text().strip() != kernel_fingerprint(root)
    except OSError:
        return True


def clear_stale_caches(root: Path | None = None) -> int:
    """When :func:`caches_are_stale`, delete this interpreter's numba cache files of every kernel source
    and keep today's fingerprint; the number of files deleted (0 when nothing was stale). A read-only
    install (nothing can be deleted or written) is left as it is."""
    root = _layers() if root is None else root
    if not caches_are_stale(root):
        return 0
    deleted = 0
    try:
        for f in numba_sources(root):
            cache = f.parent / "__pycache__"
            for c in [*cache.glob(f"{f.stem}.*.{PY_TAG}.nbi"), *cache.glob(f"{f.stem}.*.{PY_TAG}.*nbc")]:
                c.unlink(missing_ok=True)
                deleted += 1
        stamp = _stamp(root)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(kernel_fingerprint(root) + "\n")
        tmp.replace(stamp)
    except OSError:
        pass
    return deleted


def missing_caches() -> list[str]:
    """Kernel modules without any numba cache index next to them (in-tree cache)."""
    out = []
    for f in _module_files():
        cache = f.parent / "__pycache__"
        if not any(cache.glob(f"{f.stem}.*.nbi")):
            out.append(str(f))
    return out


def compile_all(report: bool = True) -> float:
    """Compile or load every kernel; the seconds it took."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    t0 = time.perf_counter()
    import numpy as np

    from anycontact.common import pipeline
    from anycontact.common.perception.kernels import warm_up as perception_warm_up
    from anycontact.common.recording.depth_codec import warm_up as depth_codec_warm_up
    from anycontact.hal.sim.emulator import compile_kernels
    from anycontact.hal.sunrise.kernel import warm_up as sunrise_warm_up
    from anycontact.services.cameras.kinect_sim import KinectSim
    from anycontact.services.robot.state_wire import warm_up as state_writer_warm_up

    steps = (("control path", pipeline.warm_up), ("emulator", compile_kernels), ("perception", perception_warm_up),
             ("kinect-sim", lambda: KinectSim().render(np.zeros(7))), ("sunrise codec", sunrise_warm_up),
             ("state writer", state_writer_warm_up),
             ("depth codec", depth_codec_warm_up))
    for name, step in steps:
        t = time.perf_counter()
        step()
        if report:
            print(f"anycontact compile: {name:<13} {time.perf_counter() - t:6.1f} s", flush=True)
    return time.perf_counter() - t0


def ensure_compiled(log: object = print) -> None:
    """Compile in a child process when a kernel cache is missing or stale (what ``anycontact up`` calls)."""
    cleared = clear_stale_caches()
    if cleared:
        log(f"kernel sources changed since their numba caches were built: {cleared} cache files deleted")  # type: ignore[operator]
    missing = missing_caches()
    if not missing:
        return
    log(f"compiling the numba kernels once ({len(missing)} modules without a cache; about a minute "  # type: ignore[operator]
        "on a 2-core machine, then cached)")
    subprocess.run([sys.executable, "-m", "anycontact", "compile"], check=True)


def main(argv: list[str] | None = None) -> int:
    ap = parser("anycontact compile", __doc__)
    ap.add_argument("--check", action="store_true", help="only report whether every kernel module is cached")
    args = ap.parse_args(argv)
    if args.check:
        missing = missing_caches()
        for f in missing:
            print(f"no numba cache: {f}")
        stale = caches_are_stale()
        if stale:
            print(f"numba caches not known to match today's kernel sources ({_stamp(_layers())})")
        return 1 if missing or stale else 0
    cleared = clear_stale_caches()
    if cleared:
        print(f"anycontact compile: kernel sources changed, {cleared} stale cache files deleted", flush=True)
    total = compile_all()
    print(f"anycontact compile: every kernel compiled or loaded from the cache in {total:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
