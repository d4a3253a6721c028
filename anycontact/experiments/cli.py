"""``anycontact experiment <name> | all | list``: the experiments of section V.

    anycontact experiment natural-inertia        # V-A, Fig. 5
    anycontact experiment modified-inertia       # V-B, Fig. 6
    anycontact experiment force-drift            # V-C, Fig. 8
    anycontact experiment force-compatible       # V-D, Fig. 9
    anycontact experiment all --backend rigid --out .run/experiments
    anycontact experiment all --robot iiwa7       # LBR iiwa 7 (stack: the sim-iiwa profile, Sunrise FRI)
    anycontact experiment natural-inertia --contact-point perception   # Kinect + perception in the loop

Exit code 0 when every check of every experiment run passed, 1 otherwise.
"""

from __future__ import annotations

import json
from pathlib import Path

from anycontact.common.cli_help import parser
from anycontact.experiments.definitions import EXPERIMENTS
from anycontact.experiments.runner import BACKENDS, run_experiment


def main(argv: list[str]) -> int:
    ap = parser("anycontact experiment", __doc__)
    ap.add_argument("name", choices=[*EXPERIMENTS, "all", "list"],
                    help="the experiment, 'all' of them, or 'list' to print them")
    ap.add_argument("--backend", choices=BACKENDS, default="stack",
                    help="stack (default): every service its own process over Zenoh, the emulator as the KRC "
                         "over UDP FRI, its virtual human pushing (summary.json 'timing': the pipeline's "
                         "deadline misses, see anycontact/experiments/stack.py); emulator: elastic emulator + "
                         "estimator algorithm in process, lock-step; rigid: rigid reference plant + ideal estimate")
    ap.add_argument("--out", default=None, help="output directory (per experiment a subdirectory with 'all')")
    ap.add_argument("--no-plot", action="store_true", help="skip the figures")
    ap.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep",
                    help="stack backend: the emulated KRC's pacing over UDP (lockstep: reproducible under load)")
    ap.add_argument("--contact-point", choices=("perception", "ground-truth"), default="ground-truth",
                    help="stack backend: contact point from camera + perception, or the emulator's ground truth")
    ap.add_argument("--robot", default="lwr4",
                    help="robot parameter file common/robots/<name>.toml; the stack backend runs that robot's "
                         "simulated profile (lwr4: sim, FRI 1.x; iiwa7: sim-iiwa, Sunrise FRI)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    if a.name == "list":
        for e in EXPERIMENTS.values():
            print(f"{e.name:<18} {e.section}  {e.title}")
        return 0
    names = list(EXPERIMENTS) if a.name == "all" else [a.name]
    ok = True
    for n in names:
        out = None
        if a.out:
            out = Path(a.out) / f"{n}-{a.backend}" if a.name == "all" else Path(a.out)
        s = run_experiment(EXPERIMENTS[n], a.backend, out, progress=not a.quiet, plot=not a.no_plot,
                           perception=a.contact_point == "perception", pacing=a.pacing, robot=a.robot)
        ok = ok and s["passed"]
        how = a.backend + (f", {a.pacing} pacing" if a.backend == "stack" else "") + f", {a.robot}"
        print(f"{n}: {'PASSED' if s['passed'] else 'FAILED'} ({how})  -> {s['out_dir']}")
        print(json.dumps(s["checks"], indent=1))
    return 0 if ok else 1
