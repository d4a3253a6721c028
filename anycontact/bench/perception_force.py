"""``anycontact bench perception_force``: the estimator's force table with perception's contact point.

Selects the pushes (links 4-7 x ten world directions at the estimator table's pose) that the
estimator can observe (rank 3, σ_min of J_c at least twice its threshold), the camera can see and
attribute to one link (see :mod:`anycontact.evaluation.force_check`), runs the emulator through them
once with two estimators — one fed the ground-truth point, one fed kinect-sim + the perception
localiser's point (2 cycles late, capture-stamped) — and prints and writes (``.bench/perception_force.json``
or ``--out``) per push |F̂ − F| for both, perception's point error, right-link rate and point age,
plus every rejected candidate with its reason.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from anycontact.bench import add_robot, bench_parser, write_report
from anycontact.common.robot_params import load_robot_params
from anycontact.evaluation import force_check as fc
from anycontact.services.cameras.kinect_sim import KinectSim, KinectSimConfig


def main(argv: list[str]) -> int:
    ap = bench_parser("perception_force", __doc__.splitlines()[0])
    ap.add_argument("--max-pushes", type=int, default=0, help="0 = every selected push")
    ap.add_argument("--seed", type=int, default=5, help="kinect-sim noise seed")
    add_robot(ap)
    args = ap.parse_args(argv)
    params = load_robot_params(args.robot)
    with KinectSim(KinectSimConfig(seed=args.seed), params) as sim:
        cands = fc.select_pushes(params, sim)
        pushes = fc.pushes_of(cands, args.max_pushes or None)
        table = fc.run_force_table(params, pushes, sim)
    table.candidates = cands
    for c in cands:
        if not c.kept:
            print(f"rejected link {c.link} {fc.format_direction(c.direction)}: {c.reason}")
    print(fc.format_table(table))
    result = {"benchmark": "perception_force", "robot": args.robot, **table.to_json()}
    sm = result["summary"]
    print(f"{sm['pushes']} pushes: max |F̂-F| with the true point {sm['truth_force_error_max_n']:.3f} N, "
          f"with perception's point {sm['perception_force_error_max_n']:.3f} N "
          f"(median {sm['perception_force_error_median_n']:.3f} N); localiser p50 {sm['localise_ms_p50']:.1f} ms")
    out = write_report(args.out, result)
    print(f"wrote {out}")
    return 0
