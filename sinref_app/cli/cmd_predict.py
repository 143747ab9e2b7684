"""``sinref predict``: run an estimator over a BOP dataset (single-reference protocol) -> BOP CSV."""

from __future__ import annotations

import argparse
import sys

from sinref_app.cli.common import add_estimator_option, check_output_path, open_dataset_with_refs
from sinref_app.bench.predict import predict_dataset
from sinref_app.app.estimators import make_estimator
from sinref_app.io.results_csv import write_results


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="estimate every query of a BOP dataset from one reference per object")
    p.add_argument("--dataset", required=True, help="BOP dataset root (models/ + split folders)")
    p.add_argument("--split", default="test")
    p.add_argument("--refs", default=None, help="refs.json mapping obj_id -> {scene_id, im_id} (default ROOT/refs.json)")
    add_estimator_option(p)
    p.add_argument("--weights", default=None)
    p.add_argument("--masks", default="gt", help="query masks: gt = BOP mask_visib; auto = proposals + identification from the references "
                   "(no ground truth); cnos:FILE = a CNOS-style detection JSON")
    p.add_argument("--min-visib", type=float, default=0.1, help="skip targets less visible than this fraction")
    p.add_argument("--limit", type=int, default=None, help="at most this many queries per object")
    p.add_argument("--out", required=True, help="results CSV (BOP format)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_output_path(args.out, what="--out")
    dataset, refs = open_dataset_with_refs(args.dataset, args.refs)
    estimator = make_estimator(args.estimator, args.weights)
    results, stats = predict_dataset(dataset, estimator, refs, args.split, args.masks, args.min_visib, args.limit)
    write_results(args.out, results)
    print(f"{stats['estimated']}/{stats['targets']} poses estimated, {stats['no_estimate']} without estimate, "
          f"{stats['bad_input']} bad inputs -> {args.out}", file=sys.stderr)
    return 0
