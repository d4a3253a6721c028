#!/usr/bin/env bash
# Set up (or refresh) the project's environment: system packages for headless rendering, a local
# virtual environment in .venv, and the project installed in it with its dev extras.
# Idempotent and quick when nothing changed (the install is skipped while pyproject.toml and setup.py are unchanged).
# --no-compile: leave out the numba compilation (deploy/test.sh runs it side by side with the other Pythons).
set -euo pipefail
compile=1
[ "${1:-}" = "--no-compile" ] && compile=0
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)'; then
    echo "setup: Python 3.11 is required (found $("$PY" --version 2>&1)); set PYTHON=..." >&2
    exit 1
fi

# Headless MuJoCo rendering (kinect-sim) needs Mesa's EGL; install it when missing and allowed.
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1'; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "setup: installing Mesa EGL (libegl1, libegl-mesa0, libgl1-mesa-dri)"
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
            libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 >/dev/null
    else
        echo "setup: libEGL missing and cannot install it; only the GL reference renderer needs it" >&2
    fi
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv"
    "$PY" -m venv .venv
fi
stamp=.venv/.anycontact-installed
want=$(cat pyproject.toml setup.py | sha256sum | cut -d" " -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "setup: installing anycontact and its dependencies into .venv"
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[dev]"
    echo "$want" > "$stamp"
fi

# The project's modules as bytecode once: every service, launcher and CLI process imports them, and
# where PYTHONDONTWRITEBYTECODE is set Python would otherwise compile them from source in each process
# (~0.1 s of CPU per service start; Python recompiles any file edited since).
.venv/bin/python -m compileall -q -j 0 common hal services anycontact deploy tests > /dev/null

# Compile the numba kernels once (cached in __pycache__ next to their sources): the hot path of the
# services, the emulator's integrator and the depth pipeline. Services then load them in well under
# a second instead of compiling for ~20-60 s at their first start, while a peer waits for them.
if [ "$compile" = 1 ]; then
    MUJOCO_GL=${MUJOCO_GL:-egl} .venv/bin/anycontact compile
fi
