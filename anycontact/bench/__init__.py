"""``anycontact bench <name>``: each benchmark is a module ``services/bench/<name>.py`` with ``main(argv)``.

Every benchmark prints its figures and writes them as JSON (default ``.bench/<name>.json``).
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from pathlib import Path
from typing import Any


def bench_parser(name: str, description: str) -> argparse.ArgumentParser:
    """The argument parser of ``anycontact bench <name>``: the project's help conventions
    (:func:`anycontact.common.cli_help.parser`) and ``--out``, the JSON report (default
    ``.bench/<name>.json``) that every benchmark writes with :func:`write_report`."""
    from anycontact.common.cli_help import parser
    from anycontact.common.paths import BENCH_DIR

    ap = parser(f"anycontact bench {name}", description)
    ap.add_argument("--out", default=str(BENCH_DIR / f"{name}.json"), help="where the JSON report goes")
    return ap


def add_rt_priority(ap: argparse.ArgumentParser, default: int,
                    help: str = "SCHED_FIFO priority as the service (0: unchanged)") -> None:
    """``--rt-priority``: the SCHED_FIFO priority the measured code runs at (0: the scheduling is left alone)."""
    ap.add_argument("--rt-priority", type=int, default=default, help=help)


def add_period(ap: argparse.ArgumentParser) -> None:
    """``--period``: the sample period [s] of the replayed robot cycle."""
    ap.add_argument("--period", type=float, default=0.005, help="sample period [s]")


def add_robot(ap: argparse.ArgumentParser) -> None:
    """``--robot``: which robot parameter file the benchmark builds its model from."""
    ap.add_argument("--robot", default="lwr4", help="robot parameter file common/robots/<name>.toml")


def write_report(path: str | Path, report: Any) -> Path:
    """Write a benchmark's figures as JSON (parent folders created); returns the path."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1))
    return out


def available() -> list[str]:
    return sorted(m.name for m in pkgutil.iter_modules(__path__) if not m.name.startswith("_"))


def main(argv: list[str]) -> int:
    names = available()
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: anycontact bench <name> [options]\n\nbenchmarks: " + ", ".join(names))
        return 0
    if argv[0] not in names:
        print(f"anycontact bench: unknown benchmark {argv[0]!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    return int(importlib.import_module(f"anycontact.bench.{argv[0]}").main(argv[1:]) or 0)
