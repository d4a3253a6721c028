#!/usr/bin/env bash
# Set up, then run the whole test suite: lint (ruff); deploy/test-pythons.sh (the unit tests on
# Python 3.10 and 3.12, and the wheel test on 3.12: the built wheel in a fresh venv runs the
# sim-inproc demo); pytest on Python 3.11 (unit and integration tests).
# Two phases, so that the timing-sensitive tests have the machine to themselves: first what only
# needs CPU (3.11's numba compilation, the other Pythons' venvs and unit tests) side by side on the
# cores, then the wheel test alone, then the 3.11 suite alone.
# Extra arguments go to the 3.11 pytest run only, and skip the other Pythons (e.g. deploy/test.sh -k codec).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl}
if [ $# -gt 0 ]; then
    deploy/setup.sh
    .venv/bin/ruff check .
    exec .venv/bin/python -m pytest "$@"
fi
deploy/setup.sh --no-compile
.venv/bin/ruff check .
# phase 1: the kernels of 3.11 compile (nice 19) while the other Pythons install and run their unit
# tests (nice 10); then the wheel test alone (its demo is judged on its rules and needs the cores)
echo "test: compiling 3.11's numba kernels (.venv-compile.log) beside deploy/test-pythons.sh"
nice -n 19 .venv/bin/anycontact compile > .venv-compile.log 2>&1 &
compile_pid=$!
others=0
deploy/test-pythons.sh --parallel 3.10 3.12 || others=1
compiled=0
wait "$compile_pid" || compiled=1
tail -n 7 .venv-compile.log
[ "$compiled" = 0 ] || { echo "test: anycontact compile FAILED" >&2; exit 1; }
deploy/test-pythons.sh --wheel-on 3.12 --wheel-only || others=1
# phase 2: the 3.11 suite alone (its integration tests check timing outcomes)
rc=0
.venv/bin/python -m pytest -m "not wheel" --durations=25 || rc=$?
[ "$others" = 0 ] || echo "test: deploy/test-pythons.sh FAILED (its logs are printed above: .venv-py3.X*.log)" >&2
[ "$rc" = 0 ] && [ "$others" = 0 ]
