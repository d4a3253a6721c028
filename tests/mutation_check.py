"""Mutation check: break each of the core safety/estimation rules on purpose and show a test fails.

Usage (from the repository root)::

    .venv/bin/python tests/mutation_check.py            # every mutation
    .venv/bin/python tests/mutation_check.py --only late_take --only refl_seq
    .venv/bin/python tests/mutation_check.py --list

Not a pytest module (no ``test_`` prefix): it edits source files, so it must never run inside the
suite. For each entry of :data:`MUTATIONS` it replaces one exact source fragment (which must occur
exactly once) with its broken version, runs the named tests in a fresh
``python -m pytest -x -q -p no:cacheprovider`` and expects them to **fail** (KILLED). A mutation
the tests still pass is SURVIVED: the rule is not protected and the script exits 1.

Before any mutation the same tests run on the unmutated tree and must pass (a test that already
fails would "kill" every mutation). Every edited file is restored in a ``finally`` (also on Ctrl-C
and SIGTERM) with its original bytes and mtime; at the end ``git diff --quiet`` must hold for every
file that was touched.

Numba: the kernels are ``@njit(cache=True)``; numba keys its on-disk cache (``__pycache__/
<module>.<function>-<line>.py311.nbi/.nbc``) on the source file's mtime and size, so the edited
file is recompiled in the child process (the script makes sure the mtime changes). Those cache
files are backed up before the edit and put back afterwards, together with the source's original
mtime, so the warmed cache of ``anycontact compile`` stays valid. That a kernel mutation is KILLED
is itself the check that the mutated source, not a stale cache, ran.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PYTEST = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider"]
#: a wedged child (a hang is not a kill) is stopped after this long [s]
TIMEOUT_S = 600


@dataclass(frozen=True)
class Mutation:
    name: str  # short id for --only
    rule: str  # the rule the mutation breaks
    path: str  # file, relative to the repository root
    original: str  # exact source fragment (must occur exactly once)
    broken: str  # its broken replacement
    tests: tuple[str, ...]  # pytest node ids of which at least one must fail
    what: str  # one line: what the broken code does


FABRIC = "tests/test_fabric_units.py"
PIECES = "tests/test_robot_pieces.py"
RESIDUAL = "tests/test_estimator_residual.py"

MUTATIONS: tuple[Mutation, ...] = (
    Mutation(
        "late_take", "late command never sent", "services/robot/command_slot.py",
        "if cmd is not None and not sent and deadline_ns and recv > deadline_ns:",
        "if False:",
        (f"{FABRIC}::test_direct_slot_never_sends_late_invalid_or_unarmed_commands",
         f"{FABRIC}::test_slot_hands_over_only_this_cycles_valid_command"),
        "take() hands over a command that arrived after the deadline",
    ),
    Mutation(
        "late_open_slot", "late command never sent", "services/robot/command_slot.py",
        "            self._seq = -1\n            self._cmd = None\n            self._sent_ns = 0\n"
        "            self._direct = False\n",
        "            self._cmd = None\n            self._sent_ns = 0\n            self._direct = False\n",
        (f"{FABRIC}::test_direct_slot_never_sends_late_invalid_or_unarmed_commands",),
        "take() leaves the slot open: a command after the deadline is still accepted",
    ),
    Mutation(
        "late_direct", "late command never sent", "services/robot/command_slot.py",
        "if self._direct and recv_ns <= self._deadline_ns:",
        "if self._direct:",
        (f"{FABRIC}::test_direct_slot_never_sends_late_invalid_or_unarmed_commands",),
        "the Zenoh callback sends a command that arrived after the deadline",
    ),
    Mutation(
        "fallback_missing", "fallback on a missing command", "services/robot/outgoing.py",
        'return "missing" if producer_alive else "producer_gone"',
        'return ""',
        (f"{PIECES}::test_fallback_reason",),
        "a cycle without a command is treated as answered (no fallback)",
    ),
    Mutation(
        "fallback_brake", "fallback on a missing command", "common/control/command_guard.py",
        "        np.multiply(self.d, qd, out=tau_out)\n        np.negative(tau_out, out=tau_out)\n",
        "        np.multiply(self.d, qd, out=tau_out)\n",
        (f"{FABRIC}::test_fallback_damps_then_ramps_to_an_impedance_hold",
         f"{PIECES}::test_outgoing_fallback_levels_and_mirror"),
        "the fallback's damping torque pushes along q̇ instead of braking",
    ),
    Mutation(
        "clamp_tau_max", "guard clamp", "common/control/kernels.py",
        "        t = min(max(t, -tau_max[i]), tau_max[i])\n        tau[i] = t\n",
        "        tau[i] = t\n",
        (f"{FABRIC}::test_clamp_stops_at_tau_max_when_the_last_torque_is_at_the_limit",
         f"{FABRIC}::test_clamp_always_finite_and_within_every_limit"),
        "numba clamp_command: no |τ| <= τ_max limit after the rate step",
    ),
    Mutation(
        "clamp_rate", "guard clamp", "common/control/kernels.py",
        "d = min(max(t - last_tau[i], -rate_step[i]), rate_step[i])",
        "d = t - last_tau[i]",
        (f"{PIECES}::test_outgoing_command_is_clamped_into_every_limit",
         f"{FABRIC}::test_clamp_always_finite_and_within_every_limit"),
        "numba clamp_command: no torque-rate limit against the last sent torque",
    ),
    Mutation(
        "residual_sign", "residual sign", "common/estimation/kernels.py",
        "r[i] = r[i] * a + (1.0 - a) * th",
        "r[i] = r[i] * a - (1.0 - a) * th",
        (f"{RESIDUAL}::test_exponential_step_response_is_the_continuous_filter[50.0]",
         f"{RESIDUAL}::test_stable_and_unbiased_for_any_gain[0.25-exponential]"),
        "numba residual_step: r converges to -τ_ext",
    ),
    Mutation(
        "residual_torque_sign", "residual sign", "common/estimation/kernels.py",
        "th -= 0.5 * (tau_now[i] + tau_prev[i])",
        "th += 0.5 * (tau_now[i] + tau_prev[i])",
        (f"{RESIDUAL}::test_stable_and_unbiased_for_any_gain[0.25-exponential]",),
        "numba residual_step: the joint torque enters the momentum balance with the wrong sign",
    ),
    Mutation(
        "refl_seq", "FRI reflSeqCount", "hal/fri/remote.py",
        "refl_seq=msr.send_seq)\n        try:\n            self._sock.sendto(wire, self.krc_address)",
        "refl_seq=msr.refl_seq)\n        try:\n            self._sock.sendto(wire, self.krc_address)",
        ("tests/test_fri_remote.py::test_answers_every_msr_once_with_head_set",),
        "the CMD reflects the MSR's reflSeqCount instead of its sendSeqCount",
    ),
)


class _TerminatedError(Exception):
    pass


def _on_sigterm(signum, frame) -> None:
    raise _TerminatedError()


def _cache_files(source: Path) -> list[Path]:
    """The numba cache files of ``source`` (index .nbi and data .nbc in its __pycache__)."""
    cache = source.parent / "__pycache__"
    return sorted(cache.glob(f"{source.stem}.*.nbi")) + sorted(cache.glob(f"{source.stem}.*.nbc"))


def _run_pytest(tests: tuple[str, ...]) -> tuple[int, str, float]:
    # no .pyc of mutated sources; and the suite's start must not delete every kernel cache because a
    # kernel source differs from the fingerprint (anycontact.compile.clear_stale_caches): this script
    # keeps the caches itself, and a KILLED kernel mutation shows the mutated source ran
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", ANYCONTACT_KEEP_KERNEL_CACHES="1")
    env.setdefault("MUJOCO_GL", "egl")
    t0 = time.perf_counter()
    try:
        p = subprocess.run([*PYTEST, *tests], cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
        rc, out = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out = -1, f"timed out after {TIMEOUT_S} s\n{exc.stdout or ''}"
    return rc, out, time.perf_counter() - t0


def _apply_and_run(mut: Mutation) -> tuple[str, float, str]:
    """Apply ``mut``, run its tests, restore everything; returns (result, seconds, pytest output)."""
    path = REPO / mut.path
    original = path.read_bytes()
    text = original.decode()
    count = text.count(mut.original)
    if count != 1:
        raise SystemExit(f"{mut.name}: fragment occurs {count} times in {mut.path} (must be once): {mut.original!r}")
    st = path.stat()
    with tempfile.TemporaryDirectory(prefix="mutation-cache-") as backup:
        saved = []
        for f in _cache_files(path):
            shutil.copy2(f, Path(backup) / f.name)
            saved.append(f.name)
        try:
            path.write_bytes(text.replace(mut.original, mut.broken).encode())
            if path.stat().st_mtime_ns == st.st_mtime_ns:  # same clock tick: make the change visible
                os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
            rc, out, seconds = _run_pytest(mut.tests)
        finally:
            path.write_bytes(original)
            os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
            for f in _cache_files(path):  # what the mutated run compiled
                if f.name not in saved:
                    f.unlink()
            for name in saved:
                shutil.copy2(Path(backup) / name, path.parent / "__pycache__" / name)
    result = {0: "SURVIVED", 1: "KILLED"}.get(rc, f"ERROR rc={rc}")
    return result, seconds, out


def _git_clean(paths: list[str]) -> bool:
    return subprocess.run(["git", "diff", "--quiet", "--", *paths], cwd=REPO).returncode == 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", action="append", metavar="NAME", help="run only this mutation (repeatable)")
    ap.add_argument("--list", action="store_true", help="list the mutations and exit")
    ap.add_argument("-v", "--verbose", action="store_true", help="print pytest's output of every run")
    args = ap.parse_args(argv)
    if args.list:
        for mut in MUTATIONS:
            print(f"{mut.name:22} {mut.rule:30} {mut.path}: {mut.what}")
        return 0
    names = {mut.name for mut in MUTATIONS}
    unknown = set(args.only or ()) - names
    if unknown:
        ap.error(f"unknown mutation(s) {sorted(unknown)}; known: {sorted(names)}")
    selected = [mut for mut in MUTATIONS if not args.only or mut.name in args.only]
    paths = sorted({mut.path for mut in selected})
    if not _git_clean(paths):
        print(f"refusing: uncommitted changes in {paths} (the check restores them from the committed state)")
        return 2

    signal.signal(signal.SIGTERM, _on_sigterm)  # like Ctrl-C: stop the child, restore, report
    rows = []
    try:
        baseline = tuple(dict.fromkeys(t for mut in selected for t in mut.tests))
        print(f"baseline: {len(baseline)} test(s) on the unmutated tree ...", flush=True)
        rc, out, seconds = _run_pytest(baseline)
        if rc != 0:
            print(out)
            print(f"baseline FAILED (rc {rc}, {seconds:.1f} s): the tests must pass before a mutation means anything")
            return 2
        print(f"baseline passed in {seconds:.1f} s", flush=True)
        for mut in selected:
            print(f"  {mut.name} ...", end=" ", flush=True)
            result, seconds, out = _apply_and_run(mut)
            print(f"{result} ({seconds:.1f} s)", flush=True)
            if args.verbose or result != "KILLED":
                print(out)
            rows.append((mut, result, seconds))
    except (KeyboardInterrupt, _TerminatedError):
        print("\ninterrupted (every file restored)")
        return 130 if _git_clean(paths) else 3
    finally:
        clean = _git_clean(paths)

    print()
    header = f"{'rule':30} {'mutation':22} {'result':9} {'time':>7}  file: what it breaks / tests (-x)"
    print(header)
    print("-" * len(header))
    for mut, result, seconds in rows:
        print(f"{mut.rule:30} {mut.name:22} {result:9} {seconds:6.1f}s  {mut.path}: {mut.what}")
        for t in mut.tests:
            print(f"{'':30} {'':22} {'':9} {'':7}    {t}")
    survived = [mut.name for mut, result, _ in rows if result != "KILLED"]
    print()
    print(f"{len(rows) - len(survived)}/{len(rows)} killed; git diff --quiet on the mutated files: "
          f"{'clean' if clean else 'NOT CLEAN'}")
    if not clean:
        return 3
    return 1 if survived else 0


if __name__ == "__main__":
    sys.exit(main())
