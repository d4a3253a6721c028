#!/usr/bin/env bash
# The other supported Pythons (3.10 and 3.12; deploy/test.sh runs 3.11): each gets its own venv
# (.venv-py3.X), the project installed in it with its dev extras, and the unit tests (no processes,
# no timing: -m "not integration and not slow"). The interpreter is found under pyenv's versions or
# as python3.X on PATH; a missing one fails the run (it would otherwise go untested).
# --wheel-on 3.X also runs the wheel test there (tests/test_wheel_install.py: the built wheel in a
# fresh venv of that Python runs the sim-inproc demo).
# --parallel: the venvs are installed one after the other (the editable installs write the same
# egg-info), then every unit run and the wheel test run side by side, one log each, printed when it
# ends. Once the wheel test runs, everything else here (the later venv installs, the unit runs) runs
# at nice 19: the wheel test's demo (real processes, judged on its rules: perception must keep its
# points fresh) needs about 1.5 of the 2 cores, and at nice 10 a pip install beside it at nice 0 and
# the niced runs left perception's points up to 1.9 s old (a failed F_hat-valid rule in CI).
# Usage: deploy/test-pythons.sh [--parallel] [--wheel-on 3.X] [3.10 3.12 ...] [-- extra pytest args]
set -euo pipefail
cd "$(dirname "$0")/.."

versions=()
parallel=0
wheel_on=""
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
    case "$1" in
        --parallel) parallel=1 ;;
        --wheel-on) shift; wheel_on=$1 ;;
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

if [ "$parallel" = 1 ] && { [ ${#versions[@]} -gt 1 ] || [ -n "$wheel_on" ]; }; then
    # the wheel test's Python first: it is the longest run; each run starts once its venv is ready
    order=()
    [ -n "$wheel_on" ] && order+=("$wheel_on")
    for v in "${versions[@]}"; do [ "$v" = "$wheel_on" ] || order+=("$v"); done
    names=() pids=() logs=()
    rc=0
    background=0  # 1 once the wheel test runs: the later installs at nice 19
    for v in "${order[@]}"; do  # a failed install: the runs already started still end and report
        ( [ "$background" = 0 ] || renice -n 19 -p "$BASHPID" > /dev/null; prepare "$v" ) > ".venv-py$v.log" 2>&1 \
            || { cat ".venv-py$v.log"; rc=1; break; }
        if [ "$v" = "$wheel_on" ]; then
            ( wheel "$v" > ".venv-py$v-wheel.log" 2>&1 ) &
            names+=("Python $v wheel test") pids+=($!) logs+=(".venv-py$v-wheel.log")
            background=1
        fi
        for u in "${versions[@]}"; do
            [ "$u" = "$v" ] || continue
            ( renice -n 19 -p "$BASHPID" > /dev/null; units "$v" "$@" ) >> ".venv-py$v.log" 2>&1 &
            names+=("Python $v unit tests") pids+=($!) logs+=(".venv-py$v.log")
        done
    done
    for i in "${!pids[@]}"; do
        if wait "${pids[$i]}"; then status=passed; else status=FAILED; rc=1; fi
        echo "---- ${names[$i]}: $status"
        tail -n 40 "${logs[$i]}"
    done
    exit $rc
fi
for v in "${versions[@]}"; do
    prepare "$v"
    units "$v" "$@"
    if [ "$v" = "$wheel_on" ]; then wheel "$v"; fi
done
