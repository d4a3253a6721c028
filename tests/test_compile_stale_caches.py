"""Stale numba caches: an edited kernel source makes this interpreter's cache files of every kernel module go
(a caller's cache holds its callees' code, which numba alone does not notice), other interpreters' stay.

Runs on a small tree of real files in a temporary folder shaped like the installed layers."""

from __future__ import annotations

from pathlib import Path

from anycontact import compile as ac_compile
from anycontact.compile import PY_TAG, caches_are_stale, clear_stale_caches, kernel_fingerprint, numba_sources


def _tree(root: Path) -> dict[str, Path]:
    (root / "common" / "__pycache__").mkdir(parents=True)
    (root / "hal" / "sim" / "__pycache__").mkdir(parents=True)
    (root / "services").mkdir()
    callee = root / "hal" / "sim" / "period_kernel.py"
    callee.write_text("import numba as nb\n\n@nb.njit(cache=True)\ndef step(x):\n    return x + 1\n")
    caller = root / "common" / "kernels.py"
    caller.write_text("import numba as nb\nfrom hal.sim.period_kernel import step\n")
    (root / "common" / "plain.py").write_text("import numpy as np\n")
    files = {
        "caller_nbi": root / "common" / "__pycache__" / f"kernels.run-3.{PY_TAG}.nbi",
        "caller_nbc": root / "common" / "__pycache__" / f"kernels.run-3.{PY_TAG}.1.nbc",
        "callee_nbi": root / "hal" / "sim" / "__pycache__" / f"period_kernel.step-3.{PY_TAG}.nbi",
        "other_python": root / "common" / "__pycache__" / "kernels.run-3.py39.nbi",
        "pyc": root / "common" / "__pycache__" / "kernels.cpython-311.pyc",
    }
    for f in files.values():
        f.write_bytes(b"x")
    files["callee"] = callee
    return files


def test_an_edited_kernel_source_clears_this_interpreters_caches_once(tmp_path: Path) -> None:
    files = _tree(tmp_path)
    assert [f.name for f in numba_sources(tmp_path)] == ["kernels.py", "period_kernel.py"]
    # no fingerprint kept: what the caches were built from is unknown, so they go
    assert caches_are_stale(tmp_path)
    assert clear_stale_caches(tmp_path) == 3
    for name in ("caller_nbi", "caller_nbc", "callee_nbi"):
        assert not files[name].exists(), name
    assert files["other_python"].exists() and files["pyc"].exists()
    # caches built now match the fingerprint kept: left alone
    files["caller_nbi"].write_bytes(b"x")
    assert not caches_are_stale(tmp_path)
    assert clear_stale_caches(tmp_path) == 0
    assert files["caller_nbi"].exists()
    # a module without numba changes nothing; editing the callee clears the caller's cache too
    before = kernel_fingerprint(tmp_path)
    (tmp_path / "common" / "plain.py").write_text("import numpy as np  # edited\n")
    assert kernel_fingerprint(tmp_path) == before and not caches_are_stale(tmp_path)
    files["callee"].write_text(files["callee"].read_text().replace("x + 1", "x + 2"))
    assert caches_are_stale(tmp_path)
    assert clear_stale_caches(tmp_path) == 1
    assert not files["caller_nbi"].exists()
    assert not caches_are_stale(tmp_path)


def test_the_installed_tree_is_fingerprinted_over_every_kernel_module() -> None:
    sources = {f.relative_to(ac_compile._layers()).as_posix() for f in numba_sources()}
    assert set(ac_compile.KERNEL_MODULES) <= sources
    assert "hal/sim/command_period.py" in sources and "common/array_table.py" in sources
