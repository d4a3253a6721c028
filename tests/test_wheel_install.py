"""The wheel works outside the checkout: built from the project's files, installed into a fresh
venv, it reports its version, finds its profiles and data as package data, and runs the
``sim-inproc`` demo from an unrelated directory, writing only under ``$ANYCONTACT_HOME``."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from repo import REPO_ROOT

import anycontact

# "wheel": run by deploy/test-pythons.sh --wheel-on (on another Python than deploy/test.sh's 3.11,
# side by side with the other Python's unit tests), not by deploy/test.sh's own pytest run
pytestmark = [pytest.mark.integration, pytest.mark.slow, pytest.mark.wheel, pytest.mark.timeout(1500)]


def _tracked_tree(dst: Path) -> Path:
    """The project's own files (tracked or new, not ignored) copied to ``dst``: the build must not
    depend on, nor write into (setuptools' build/), the developer's checkout."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO_ROOT, check=True,
                           capture_output=True, text=True).stdout.split()
    for rel in files:
        src = REPO_ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


def test_the_wheel_runs_the_demo_from_a_fresh_venv(tmp_path: Path) -> None:
    src = _tracked_tree(tmp_path / "src")
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(src)],
                   check=True, timeout=600)
    wheels = list(dist.glob("anycontact-*.whl"))
    assert len(wheels) == 1, wheels
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=600)  # a hang guard
    py, exe = venv / "bin" / "python", venv / "bin" / "anycontact"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheels[0])], check=True, timeout=900)

    user, home = tmp_path / "elsewhere", tmp_path / "home"
    user.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(ANYCONTACT_HOME=str(home), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))

    def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
        return subprocess.run([str(exe), *args], cwd=user, env=env, capture_output=True, text=True, timeout=timeout)

    version = run("--version")
    assert version.returncode == 0 and version.stdout.startswith(f"anycontact {anycontact.__version__} "), version
    # the installed package, not the checkout: every shipped file resolves inside site-packages
    where = subprocess.run([str(py), "-c", "from anycontact.common import paths; import anycontact; "
                            "print(anycontact.__file__); print(paths.PROFILES_DIR); print(paths.WORK_ROOT)"],
                           cwd=user, env=env, capture_output=True, text=True, check=True).stdout.split()
    assert all(str(venv) in p for p in where[:2]) and where[2] == str(home), where
    compiled = run("compile", timeout=900)
    assert compiled.returncode == 0, compiled.stdout[-2000:] + compiled.stderr[-2000:]
    report = tmp_path / "demo.json"
    demo = run("up", "sim-inproc", "--demo", "--json", str(report), timeout=900)
    out = demo.stdout + demo.stderr
    assert report.exists(), out[-4000:]
    summary = json.loads(report.read_text())["demo"]
    # the whole main job ran from the wheel: barrier, the held scenario, every push recorded and judged
    assert summary["readiness"]["ok"] and summary["scenario"]["held"], (summary["readiness"], out[-3000:])
    assert summary["pushes"] and all(row["recorded"] for row in summary["pushes"]), summary["pushes"]
    failed = summary["failed_rules"]
    assert demo.returncode == (1 if failed else 0), out[-3000:]
    # on this shared machine only the timing rule may fail (the accuracy of F̂ does not depend on load)
    assert set(failed) <= ({"misses"} if os.environ.get("ANYCONTACT_STRICT_TIMING") != "1" else set()), \
        summary["rules"]
    # run-time files went under ANYCONTACT_HOME, nothing into the user's working directory
    assert Path(summary["recording"]).is_relative_to(home) and Path(summary["recording"]).exists()
    assert list(user.iterdir()) == []
