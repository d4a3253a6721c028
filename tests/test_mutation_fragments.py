"""The mutation check's fragments stay valid: each occurs exactly once in its file and names tests
that exist. ``tests/mutation_check.py`` edits sources, so it is not run in the suite; without this
a refactor that duplicates or rewrites a fragment breaks the check silently, until someone runs it
(as happened when the FRI remote's handshake answer repeated the command path's encode line)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _mutations():
    spec = importlib.util.spec_from_file_location("mutation_check", REPO / "tests" / "mutation_check.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("mutation_check", module)
    spec.loader.exec_module(module)
    return module.MUTATIONS


MUTATIONS = _mutations()


def test_five_core_rules_are_covered() -> None:
    assert {m.rule for m in MUTATIONS} == {"late command never sent", "fallback on a missing command", "guard clamp",
                                           "residual sign", "FRI reflSeqCount"}
    assert len({m.name for m in MUTATIONS}) == len(MUTATIONS)


@pytest.mark.parametrize("mut", MUTATIONS, ids=lambda m: m.name)
def test_fragment_occurs_once_and_its_tests_exist(mut) -> None:
    source = (REPO / mut.path).read_text(encoding="utf-8")
    assert source.count(mut.original) == 1, f"{mut.path}: the fragment must occur exactly once: {mut.original!r}"
    assert mut.broken != mut.original
    for node in mut.tests:
        path, _, name = node.partition("::")
        test_source = (REPO / path).read_text(encoding="utf-8")
        assert f"def {name.split('[')[0]}(" in test_source, f"{node}: no such test"
