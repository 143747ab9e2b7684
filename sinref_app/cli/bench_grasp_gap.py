"""``sinref bench grasp-gap RUN.json[=LABEL] ... --out F.png``: pick rate against the viewpoint gap.

Reads ``sinref grasp-all --sim --json`` reports (typically the same seed with ``--look-again off``
and ``on``), prints the per-bin table and draws one curve per run (:mod:`sinref_app.bench.grasp_gap`).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register_bench(bsub: argparse._SubParsersAction) -> None:
    p = bsub.add_parser("grasp-gap", help="grasp all: pick rate against the viewpoint gap, one curve per trial report")
    p.add_argument("runs", nargs="+", help="grasp-all --json reports, each optionally PATH=LABEL")
    p.add_argument("--out", default="grasp_gap.png", help="the plot (.png)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sinref_app.bench.grasp_gap import gap_table, load_run, plot_gap
    from sinref_app.cli.common import check_output_path

    out = Path(args.out)
    check_output_path(out, suffixes=(".png",), what="--out")
    runs = {}
    for spec in args.runs:
        path, _, label = spec.partition("=")
        run_ = load_run(Path(path))
        runs[label or f"look again {run_.get('look_again', 'on')} ({Path(path).name})"] = run_
    for label, run_ in runs.items():
        print(label)
        for r in gap_table(run_):
            rate = "-" if r["pick_rate"] is None else f"{100 * r['pick_rate']:.0f} %"
            print(f"  gap {r['bin']:>8}: {r['picked']:3d}/{r['objects']:<3d} picked ({rate})")
    plot_gap(runs, out)
    print(f"plot: {out}")
    return 0
