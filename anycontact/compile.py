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
)


def _module_files() -> list[Path]:
    from anycontact.common.paths import DEPLOY_DIR

    layers = DEPLOY_DIR.parent
    return [layers / m for m in KERNEL_MODULES]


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

    steps = (("control path", pipeline.warm_up), ("emulator", compile_kernels), ("perception", perception_warm_up),
             ("kinect-sim", lambda: KinectSim().render(np.zeros(7))), ("sunrise codec", sunrise_warm_up),
             ("depth codec", depth_codec_warm_up))
    for name, step in steps:
        t = time.perf_counter()
        step()
        if report:
            print(f"anycontact compile: {name:<13} {time.perf_counter() - t:6.1f} s", flush=True)
    return time.perf_counter() - t0


def ensure_compiled(log: object = print) -> None:
    """Compile in a child process when a kernel cache is missing (what ``anycontact up`` calls)."""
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
        return 1 if missing else 0
    total = compile_all()
    print(f"anycontact compile: every kernel compiled or loaded from the cache in {total:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
