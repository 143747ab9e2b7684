"""``sinref demo``: the headless end-to-end job (teach every object, grasp them all) on the simulated cell."""

from __future__ import annotations

import argparse
import sys

from sinref_app.cli.common import add_estimator_option, check_output_path, print_json


def register(sub: argparse._SubParsersAction) -> None:
    from sinref_app.bench.demo import DEFAULT_CELL

    p = sub.add_parser("demo", help="teach objects from one annotated view each, then grasp them all (simulated cell)")
    p.add_argument("--out", default="demo_out", help="folder for references, overlay and report")
    p.add_argument("--cell", default=DEFAULT_CELL, help="sim:// cell URL (objects=..., board=1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the re-arrangement between teaching and grasping")
    p.add_argument("--planner", choices=("paper", "pose"), default="pose",
                   help="grasp planner (default pose: it did better in the sim trials; paper = the paper's strategy)")
    add_estimator_option(p)
    p.add_argument("--handeye", default=None, help="hand-eye calibration file (default: the sim camera mount, a stand-in)")
    p.add_argument("--confirm", action="store_true", help="allow robot motion without asking (required: headless)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sinref_app.app.estimators import check_estimator_name
    from sinref_app.bench.demo import run_demo
    from sinref_app.errors import SafetyViolation

    if not args.cell.startswith("sim://"):
        raise SafetyViolation("the demo runs on the simulated cell only; use `sinref grasp-all --camera ... --robot ...` at a real cell")
    if not args.confirm:
        raise SafetyViolation("headless robot motion needs --confirm (the safety layer asks before every move)")
    check_output_path(args.out, folder=True, what="--out")
    check_estimator_name(args.estimator)
    report = run_demo(args.out, args.cell, seed=args.seed, planner=args.planner, estimator=args.estimator,
                      assume_yes=True, handeye=args.handeye,
                      progress=lambda f, m: print(f"[{f:4.0%}] {m}", file=sys.stderr))
    print_json(report.to_json())
    return 0 if report.placed == report.total else 1
