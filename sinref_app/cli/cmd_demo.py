"""``sinref demo``: the headless end-to-end job on the simulated cell (teach, find, grasp all)."""

from __future__ import annotations

import argparse
import sys

from sinref_app.cli.common import print_json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="teach objects from one view, find them from another, grasp all (simulated cell)")
    p.add_argument("--out", default="demo_out", help="folder for references, overlay and report")
    p.add_argument("--cell", default="sim://demo?objects=ycb:009,ycb:010,lm:11&board=0", help="sim:// cell URL (objects=...)")
    p.add_argument("--seed", type=int, default=0, help="seed of the re-arrangement between teaching and finding")
    p.add_argument("--estimator", default="geometric")
    p.add_argument("--confirm", action="store_true", help="allow robot motion without asking (required: headless)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sinref_app.app.grasp_demo import run_grasp_demo
    from sinref_app.errors import SafetyViolation

    if not args.cell.startswith("sim://"):
        raise SafetyViolation("the demo runs on the simulated cell only; use `sinref device robot ...` at a real cell")
    if not args.confirm:
        raise SafetyViolation("headless robot motion needs --confirm (the safety layer asks before every move)")
    report = run_grasp_demo(args.out, args.cell, args.seed, args.estimator, assume_yes=True,
                            progress=lambda m: print(m, file=sys.stderr))
    print_json(report.to_json())
    return 0 if report.grasped == len(report.objects) else 1
