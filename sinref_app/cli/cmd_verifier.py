"""``sinref verifier``: the learned pose verifier's training objects, data and training.

Examples::

    sinref verifier objects --out data/proc_s1 --n 16 --seed 1        # textured boxes and cylinders
    sinref synth --preset bench --objects pybullet data/proc_s1 --mesh-units m --seed 11 --out data/vtrain11
    sinref verifier data --dataset data/vtrain11 --out data/vdata11   # geometric candidates + labels
    sinref verifier train --data data/vdata11 --val data/vdata21 --out assets/weights/verifier
    sinref verifier bench --dataset data/bench --out bench_verifier  # geometric vs geometric-verified, one run

The training objects must not include any benchmark object (the bench preset's 10 YCB + 8 LineMOD):
the benchmark then measures objects the verifier never saw. Progress bars throughout; Ctrl-C stops
early and keeps what was finished (data chunks, the best checkpoint so far).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("verifier", help="learned pose verifier: training objects, data, training",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="verifier_command", metavar="STEP")
    sub.required = True
    o = sub.add_parser("objects", help="write procedurally textured boxes and cylinders (OBJ + texture)")
    o.add_argument("--out", required=True, type=Path)
    o.add_argument("--n", type=int, default=16, help="number of objects (boxes and cylinders alternate)")
    o.add_argument("--seed", type=int, default=1)
    o.set_defaults(func=run_objects)
    d = sub.add_parser("data", help="run the geometric estimator on a synthetic dataset and label its candidates")
    d.add_argument("--dataset", required=True, type=Path, help="BOP root with refs.json (sinref synth --preset bench)")
    d.add_argument("--out", required=True, type=Path)
    d.add_argument("--split", default="test")
    d.add_argument("--limit-per-object", type=int, default=None)
    d.set_defaults(func=run_data)
    t = sub.add_parser("train", help="train the verifier on data folders")
    t.add_argument("--data", required=True, nargs="+", type=Path, help="training data folders")
    t.add_argument("--val", required=True, nargs="+", type=Path, help="held-out data folders (other objects)")
    t.add_argument("--out", required=True, type=Path, help="checkpoint folder")
    t.add_argument("--epochs", type=int, default=8)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=2e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    t.add_argument("--normalise-colour", action="store_true", help="add per-crop normalised colour channels")
    t.add_argument("--max-per-query", type=int, default=16, help="candidates per query drawn each epoch")
    t.set_defaults(func=run_train)
    e = sub.add_parser("evaluate", help="pick rates (hand-set, verifier, oracle) on labelled data folders")
    e.add_argument("--data", required=True, nargs="+", type=Path)
    e.add_argument("--weights", default=None, help="verifier checkpoint folder [default: the shipped one]")
    e.set_defaults(func=run_evaluate)
    r = sub.add_parser("rule", help="choose the ranking rule (rank weight, margin) of a checkpoint on held-out data folders")
    r.add_argument("--weights", required=True, type=Path)
    r.add_argument("--val", required=True, nargs="+", type=Path)
    r.add_argument("--out", type=Path, default=None, help="write the checkpoint with the chosen rule here [default: only print]")
    r.set_defaults(func=run_rule)
    b = sub.add_parser("bench", help="geometric and geometric-verified from ONE geometric run per query (saves half the CPU)")
    b.add_argument("--dataset", required=True, type=Path)
    b.add_argument("--split", default="test")
    b.add_argument("--weights", default=None, help="verifier checkpoint folder [default: the shipped one]")
    b.add_argument("--limit", type=int, default=None, help="at most this many queries per object")
    b.add_argument("--min-visib", type=float, default=0.1)
    b.add_argument("--out", default="bench_verifier", type=Path)
    b.add_argument("--no-vsd", action="store_true")
    b.set_defaults(func=run_bench)


def _writable_dir(path: Path) -> None:
    from sinref_app.cli.common import check_output_path
    from sinref_app.errors import OutputNotWritableError

    check_output_path(path, folder=True, what="--out")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputNotWritableError(f"cannot create output folder {path}: {e}") from e


def run_objects(args) -> int:
    from sinref_app.sim.procedural import write_objects

    _writable_dir(args.out)
    objs = write_objects(args.out, args.n, args.seed)
    print(f"wrote {len(objs)} objects to {args.out} (render with: sinref synth --objects {args.out} --mesh-units m ...)")
    return 0


def run_data(args) -> int:
    from sinref_app.model.verifier_data import build_dataset

    _writable_dir(args.out)
    s = build_dataset(args.dataset, args.out, split=args.split, limit_per_object=args.limit_per_object)
    print(f"{s['queries']} queries, {s['samples']} candidates in {s['chunks']} chunks -> {args.out}; "
          f"a pose within 0.1 d among the candidates: {100 * s['oracle_within_0.1d']:.1f} %, "
          f"geometric's pick: {100 * s['geometric_within_0.1d']:.1f} %" + (" (cancelled)" if s["cancelled"] else ""))
    return 0


def run_train(args) -> int:
    from sinref_app.errors import InputError
    from sinref_app.model.verifier_train import TrainConfig, train_verifier

    if args.epochs < 1 or args.batch < 1 or args.threads < 1 or args.max_per_query < 1 or not args.lr > 0:
        raise InputError("--epochs, --batch, --threads and --max-per-query must be at least 1 and --lr positive")
    _writable_dir(args.out)

    cfg = TrainConfig(epochs=args.epochs, batch=args.batch, lr=args.lr, seed=args.seed, threads=args.threads,
                      max_per_query=args.max_per_query)
    from sinref_app.model.verifier import VerifierConfig

    res = train_verifier(args.data, args.val, args.out, cfg, VerifierConfig(normalise_colour=args.normalise_colour))
    print(f"best epoch {res['best_epoch']}: validation pick {100 * res['best_val_pick']:.1f} % "
          f"(hand-set {100 * res['val_hand_pick']:.1f} %, oracle {100 * res['val_oracle']:.1f} %) -> {args.out}")
    return 0


def run_evaluate(args) -> int:
    import torch

    from sinref_app.model.verifier import load_verifier
    from sinref_app.model.verifier_estimator import default_verifier_path
    from sinref_app.model.verifier_train import evaluate_folder

    torch.set_num_threads(1)
    net = load_verifier(args.weights or default_verifier_path())
    r = evaluate_folder(net, args.data)
    print(f"{r['queries']} queries: the geometric (hand-set) pick is within 0.1 d for {100 * r['hand_pick']:.1f} %, "
          f"the verifier's rule (w={net.cfg.rank_weight:g}, margin={net.cfg.margin:g}) {100 * r['rule_pick']:.1f} %, "
          f"the verifier alone {100 * r['verifier_only_pick']:.1f} %; a right candidate exists for {100 * r['oracle']:.1f} %")
    return 0


def run_rule(args) -> int:
    import dataclasses

    import torch

    from sinref_app.model.verifier import load_verifier, save_verifier
    from sinref_app.model.verifier_data import load_dataset
    from sinref_app.cli.common import check_output_path
    from sinref_app.model.verifier_train import _query_slices, best_rule, hand_and_oracle, score_queries

    check_output_path(args.out, folder=True, what="--out")  # before the search, not after
    torch.set_num_threads(1)
    net = load_verifier(args.weights)
    data = load_dataset(args.val)
    groups = _query_slices(data["query"])
    pick, w, m, grid = best_rule(score_queries(net, data), data, groups)
    hand, oracle = hand_and_oracle(data, groups)
    print(f"{len(groups)} queries: best rule rank_weight={w:g} margin={m:g} picks {100 * pick:.1f} % "
          f"(hand-set {100 * hand:.1f} %, oracle {100 * oracle:.1f} %)")
    if args.out is not None:
        _writable_dir(args.out)
        training = {**net.cfg.training, "rule": {"val": [str(p) for p in args.val], "val_queries": len(groups),
                                                 "pick": pick, "hand_pick": hand, "oracle": oracle, "grid": grid}}
        net.cfg = dataclasses.replace(net.cfg, rank_weight=float(w), margin=float(m), training=training)
        save_verifier(args.out, net)
    return 0


def run_bench(args) -> int:
    """Like ``sinref bench pose --estimators geometric,geometric-verified`` (same protocol, report and
    gates), but the verified estimator's inner geometric answer is the geometric row: one geometric
    run per query. Time per pose: geometric's own seconds; geometric-verified's include the verifier."""
    import time

    import numpy as np

    from sinref_app.app.estimators import make_estimator
    from sinref_app.bench.predict import build_references, for_each_target, limit_per_object_targets
    from sinref_app.cli.cmd_bench import _environment, _print_summary
    from sinref_app.cli.common import open_dataset_with_refs
    from sinref_app.estimation.interface import PoseEstimate
    from sinref_app.estimation.plausibility import gate_estimate
    from sinref_app.io.atomic import atomic_write_json
    from sinref_app.io.bop_protocol import iter_targets
    from sinref_app.io.results_csv import PoseResult, write_results
    from sinref_app.metrics.evaluation import evaluate_results, format_table
    from sinref_app.metrics.overlap import reference_overlaps

    dataset, refs = open_dataset_with_refs(args.dataset, None)
    _writable_dir(args.out)
    references = build_references(dataset, refs, args.split)
    overlaps = reference_overlaps(dataset, refs, iter_targets(dataset, args.split, set(refs), refs, args.min_visib), args.split)
    estimator = make_estimator("geometric-verified", args.weights)  # gated like every registry estimator
    targets = limit_per_object_targets(list(iter_targets(dataset, args.split, set(references), refs, args.min_visib)), args.limit)
    results = {"geometric": [], "geometric-verified": []}
    changed = {"n": 0}

    def one(scene, im_id, inst, rgb, depth, K, mask, stats):
        t0 = time.perf_counter()
        est = estimator.estimate(references[inst.obj_id], rgb, depth, K, mask)
        dt = time.perf_counter() - t0
        geo = est.details.get("geometric")
        if geo is not None:  # the geometric answer, through the same plausibility gate
            g = gate_estimate(PoseEstimate(geo["T_obj2cam"], geo["score"], {}, "", {}), references[inst.obj_id], depth, mask,
                              score_gate=False)
            if g.ok:
                results["geometric"].append(PoseResult(scene.scene_id, im_id, inst.obj_id, float(g.score),
                                                       np.asarray(g.T_obj2cam), float(geo["seconds"])))
        if est.ok:
            results["geometric-verified"].append(PoseResult(scene.scene_id, im_id, inst.obj_id, float(est.score),
                                                            np.asarray(est.T_obj2cam), dt))
            changed["n"] += int(est.details.get("verifier", {}).get("chosen", 0) != 0)
            stats["estimated"] += 1

    stats = for_each_target(targets, one, "bench [geometric + verifier]", True, estimated=0)
    keys = {tuple(k) for k in stats.pop("target_keys")}
    reports = {}
    for name, res in results.items():
        write_results(args.out / f"results_{name}.csv", res)
        reports[name] = evaluate_results(dataset, res, args.split, refs, set(refs), args.min_visib, keys, overlaps,
                                         vsd=not args.no_vsd)
        print(format_table(reports[name], f"\n== {name} =="))
    print("\n== summary (mean over objects; time = median per pose) ==")
    _print_summary(reports, "estimator")
    print(f"(the verifier replaced the geometric choice for {changed['n']} of {len(keys)} queries)")
    atomic_write_json(args.out / "report.json", {"dataset": str(dataset.root), "environment": _environment(),
                                                 "weights": str(estimator.weights), "changed": changed["n"],
                                                 "predict_stats": stats, "reports": reports})
    return 0
