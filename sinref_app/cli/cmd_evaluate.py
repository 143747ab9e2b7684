"""``sinref evaluate``: ADD(-S)-0.1d, AUC, AR_MSSD / AR_MSPD of a BOP results CSV, per object and mean."""

from __future__ import annotations

import argparse

from sinref_app.cli.common import check_output_path
from sinref_app.io.atomic import atomic_write_json
from sinref_app.io.bop import BopDataset
from sinref_app.io.results_csv import read_results
from sinref_app.metrics.evaluation import evaluate_results, format_table
from sinref_app.io.bop_protocol import load_refs


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a results CSV against the dataset's ground truth")
    p.add_argument("--dataset", required=True)
    p.add_argument("--split", default="test")
    p.add_argument("--results", required=True)
    p.add_argument("--refs", default=None, help="reference frames to exclude (default ROOT/refs.json if present)")
    p.add_argument("--min-visib", type=float, default=0.1)
    p.add_argument("--json", default=None, help="also write the report as JSON")
    p.add_argument("--no-vsd", action="store_true", help="skip AR_VSD (it renders the model twice per target)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_output_path(args.json, what="--json")
    dataset = BopDataset(args.dataset)
    results = read_results(args.results)
    refs = load_refs(dataset, args.refs)
    obj_ids = set(refs) if refs else None
    report = evaluate_results(dataset, results, args.split, refs, obj_ids, args.min_visib, vsd=not args.no_vsd)
    print(format_table(report, f"{args.results} on {dataset.root} [{args.split}]"))
    if args.json:
        atomic_write_json(args.json, report)
    return 0
