#!/usr/bin/env bash
# The other supported Pythons (3.10 and 3.12; deploy/test.sh runs 3.11): each gets its own venv
# (.venv-py3.X), the project installed in it with its dev extras, and the unit tests (no processes,
# no timing: -m "not integration and not slow"). The interpreter is found under pyenv's versions or
# as python3.X on PATH; a missing one fails the run (it would otherwise go untested).
# --wheel-on 3.X also runs the wheel test there (tests/test_wheel_install.py: the built wheel in a
# fresh venv of that Python runs the sim-inproc demo).
# --parallel: the venvs are installed one after the other (the editable installs write the same
# egg-info), each unit run starts once its venv is ready (nice 10), one log each, printed when it
# ends; the wheel test, if any, runs after every unit run has ended, alone: its demo (real processes,
# judged on its rules: perception must keep its points fresh) needs about 1.5 of the 2 cores, and
# beside the unit runs, even at nice 19, perception's points aged to 0.5-1.9 s (F_hat valid 73-81 %).
# --wheel-only: no unit runs, only the wheel test (deploy/test.sh runs it once phase 1 has ended).
# Usage: deploy/test-pythons.sh [--parallel] [--wheel-on 3.X] [--wheel-only] [3.10 3.12 ...] [-- extra pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."

versions=()
parallel=0
wheel_on=""
wheel_only=0
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
    case "$1" in
        --parallel) parallel=1 ;;
        --wheel-on) shift; wheel_on=$1 ;;
        --wheel-only) wheel_only=1 ;;
        *) versions+=("$1") ;;
    esac
    shift
done
[ "${1:-}" = "--" ] && shift
[ ${#versions[@]} -eq 0 ] && versions=(3.10 3.12)

find_python() {  # pyenv's installed versions first (its shims may exist for versions not selected)
    local v=$1 p
    for p in "${PYENV_ROOT:-$HOME/.pyenv}"/versions/"$v".*/bin/python "$(command -v "python$v" || true)"; do
        [ -n "$p" ] && [ -x "$p" ] && "$p" -c 'import sys' 2>/dev/null && { echo "$p"; return; }
    done
    return 1
}

export MUJOCO_GL=${MUJOCO_GL:-egl}

prepare() {  # version: the venv with the project installed (editable) and its dev extras
    local v=$1 py venv
    py=$(find_python "$v") || { echo "test-pythons: no Python $v found (pyenv versions/$v.* or python$v)" >&2; return 1; }
    venv=.venv-py$v
    echo "test-pythons: Python $v ($py) in $venv"
    [ -x "$venv/bin/python" ] || "$py" -m venv "$venv"
    "$venv/bin/python" -m pip install -q --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
    "$venv/bin/python" -m pip install -q -e ".[dev]" 2>&1 | grep -v "^WARNING: Location" || true
    "$venv/bin/anycontact" --version
}

units() {  # version, pytest args...
    local v=$1
    shift
    ".venv-py$v/bin/python" -m pytest -q -m "not integration and not slow" -p no:cacheprovider "$@"
}

wheel() {  # version
    ".venv-py$1/bin/python" -m pytest -q -m wheel -p no:cacheprovider tests/test_wheel_install.py
}

if [ "$wheel_only" = 1 ]; then
    [ -n "$wheel_on" ] || { echo "test-pythons: --wheel-only needs --wheel-on 3.X" >&2; exit 2; }
    prepare "$wheel_on" > ".venv-py$wheel_on-wheel.log" 2>&1 || { cat ".venv-py$wheel_on-wheel.log"; exit 1; }
    if wheel "$wheel_on" >> ".venv-py$wheel_on-wheel.log" 2>&1; then status=passed; rc=0; else status=FAILED; rc=1; fi
    echo "---- Python $wheel_on wheel test: $status"
    tail -n 40 ".venv-py$wheel_on-wheel.log"
    exit $rc
fi
if [ "$parallel" = 1 ] && [ ${#versions[@]} -gt 1 ]; then
    names=() pids=() logs=()
    rc=0
    for v in "${versions[@]}"; do  # a failed install: the runs already started still end and report
        prepare "$v" > ".venv-py$v.log" 2>&1 || { cat ".venv-py$v.log"; rc=1; break; }
        ( renice -n 10 -p "$BASHPID" > /dev/null; units "$v" "$@" ) >> ".venv-py$v.log" 2>&1 &
        names+=("Python $v unit tests") pids+=($!) logs+=(".venv-py$v.log")
    done
    for i in "${!pids[@]}"; do
        if wait "${pids[$i]}"; then status=passed; else status=FAILED; rc=1; fi
        echo "---- ${names[$i]}: $status"
        tail -n 40 "${logs[$i]}"
    done
    if [ -n "$wheel_on" ]; then  # alone, now that the unit runs have ended
        if wheel "$wheel_on" > ".venv-py$wheel_on-wheel.log" 2>&1; then status=passed; else status=FAILED; rc=1; fi
        echo "---- Python $wheel_on wheel test: $status"
        tail -n 40 ".venv-py$wheel_on-wheel.log"
    fi
    exit $rc
fi
for v in "${versions[@]}"; do
    prepare "$v"
    units "$v" "$@"
    if [ "$v" = "$wheel_on" ]; then wheel "$v"; fi
done
