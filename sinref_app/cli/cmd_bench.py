"""``sinref bench pose|second-view|synth|model``: benchmarks that print numbers (not timed unit tests).

``bench pose`` runs several estimators over the same single-reference BOP set in one run and
prints ADD(-S)-0.1d recall, AUC, BOP AR_MSSD/AR_MSPD and median time per pose for each, writes
the full report as JSON and an accuracy-vs-threshold plot. ``bench second-view`` measures what a
second reference view per object would change (:mod:`sinref_app.bench.predict_second_view`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import platform
import sys
from pathlib import Path

import numpy as np

from sinref_app.cli.common import add_estimator_option, check_output_path
from sinref_app.errors import EstimationError
from sinref_app.estimation.multi_reference import DEFAULT_SECOND_BELOW


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmarks: pose accuracy/speed, synthetic data generation, model size/speed")
    bsub = p.add_subparsers(dest="bench", metavar="BENCH")
    bsub.required = True
    pp = bsub.add_parser("pose", help="compare estimators on a single-reference BOP set")
    pp.add_argument("--dataset", required=True, help="BOP root, e.g. the output of `sinref synth --preset bench`")
    pp.add_argument("--split", default="test")
    pp.add_argument("--refs", default=None)
    pp.add_argument("--estimators", default="geometric,centroid,o3d-ransac,o3d-ransac-tuned,asift-icp", help="comma-separated estimator names")
    pp.add_argument("--weights", default=None, help="checkpoint for learned estimators")
    pp.add_argument("--limit", type=int, default=None, help="at most this many queries per object")
    pp.add_argument("--min-visib", type=float, default=0.1)
    pp.add_argument("--out", default="bench_out", help="folder for results CSVs, report JSON and plot")
    pp.add_argument("--overlays", type=int, default=1, help="pose overlay images per object and estimator (0 = none)")
    pp.add_argument("--no-vsd", action="store_true", help="skip AR_VSD (it renders the model twice per target)")
    pp.set_defaults(func=run_pose)
    pv = bsub.add_parser("second-view", help="what a second reference view per object would change (one view / best of two / on demand)")
    pv.add_argument("--dataset", required=True, help="BOP root, e.g. the output of `sinref synth --preset bench`")
    pv.add_argument("--split", default="test")
    pv.add_argument("--refs", default=None)
    add_estimator_option(pv)
    pv.add_argument("--weights", default=None, help="checkpoint for a learned estimator")
    pv.add_argument("--second-below", type=float, default=DEFAULT_SECOND_BELOW,
                    help=f"on demand: consult the second view only when the first pose ranks below this [{DEFAULT_SECOND_BELOW:g}, chosen on seeds 9 and 10]")
    pv.add_argument("--limit", type=int, default=None, help="at most this many queries per object")
    pv.add_argument("--min-visib", type=float, default=0.1)
    pv.add_argument("--out", default="bench_second_view", help="folder for the results CSVs and the report JSON")
    pv.add_argument("--no-vsd", action="store_true", help="skip AR_VSD")
    pv.set_defaults(func=run_second_view)
    ps = bsub.add_parser("synth", help="generate the bench preset; print frames/s and the set's statistics")
    ps.add_argument("--out", default="bench_synth", help="output folder (an existing one is kept as .bak)")
    ps.add_argument("--seed", type=int, default=2026, help="2026 is the standard benchmark set")
    ps.add_argument("--workers", type=int, default=None)
    ps.add_argument("--existing", action="store_true", help="only print the statistics of an existing set")
    ps.set_defaults(func=run_synth)
    pm = bsub.add_parser("model", help="parameter counts and per-object inference time of the learned configurations")
    pm.add_argument("--configs", default="cpu-small,paper")
    pm.set_defaults(func=run_model)
    for name in EXTRA_BENCH_MODULES:
        importlib.import_module(f"sinref_app.cli.{name}").register_bench(bsub)


#: benchmarks that live in their own module (``sinref_app.cli.<name>`` defining ``register_bench(bsub)``)
EXTRA_BENCH_MODULES = ("bench_annotate", "bench_perception", "bench_app", "bench_speed", "bench_grasp_gap")


def _environment() -> dict:
    """What the timings depend on (torch's thread count only if a learned estimator loaded it)."""
    env = {"cpu_count": os.cpu_count(), "machine": platform.machine(), "python": platform.python_version()}
    if "torch" in sys.modules:
        env["torch_threads"] = sys.modules["torch"].get_num_threads()
    if hasattr(os, "getloadavg"):
        env["load_average_1min"] = os.getloadavg()[0]  # timings on a busy machine are not comparable
    return env


def run_pose(args: argparse.Namespace) -> int:
    from sinref_app.cli.common import open_dataset_with_refs
    from sinref_app.bench.predict import build_references, predict_dataset
    from sinref_app.app.estimators import make_estimator
    from sinref_app.io.atomic import atomic_write_json
    from sinref_app.io.results_csv import write_results
    from sinref_app.metrics.evaluation import evaluate_results, format_table
    from sinref_app.io.bop_protocol import iter_targets
    from sinref_app.metrics.overlap import LOW_OVERLAP, reference_overlaps

    out = check_output_path(args.out, folder=True, what="--out")
    dataset, refs = open_dataset_with_refs(args.dataset, args.refs)
    out.mkdir(parents=True, exist_ok=True)
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    if not names:
        raise EstimationError("--estimators is empty")
    reports = {}
    references = build_references(dataset, refs, args.split)  # once for every estimator
    overlaps = reference_overlaps(dataset, refs, iter_targets(dataset, args.split, set(refs), refs, args.min_visib), args.split)
    for name in names:
        estimator = make_estimator(name, args.weights)
        results, stats = predict_dataset(dataset, estimator, refs, args.split, "gt", args.min_visib, args.limit,
                                         references=references)
        write_results(out / f"results_{name}.csv", results)
        keys = {tuple(k) for k in stats["target_keys"]}  # a limited or cancelled run is scored on what it tried
        report = evaluate_results(dataset, results, args.split, refs, set(refs), args.min_visib, keys, overlaps, vsd=not args.no_vsd)
        stats.pop("target_keys")
        report["predict_stats"] = stats
        reports[name] = report
        if args.overlays > 0:
            _write_overlays(dataset, references, results, out / "overlays", name, args.overlays, args.split)
        print(format_table(report, f"\n== {name} =="))
    print("\n== summary (mean over objects; time = median per pose) ==")
    _print_summary(reports, "estimator")
    some = next(iter(reports.values()))["by_overlap"]
    print(f"(ov = reference overlap, the share of the query's visible surface the reference also saw; ADD(-S)-0.1d recall"
          f" pooled over {some['low']['targets']} targets below {LOW_OVERLAP:g} and {some['high']['targets']} at or above)")
    atomic_write_json(out / "report.json", {"dataset": str(dataset.root), "environment": _environment(), "reports": reports})
    _plot_curves(out, reports, names)
    print(f"\nreport: {out / 'report.json'}  plot: {out / 'add_curve.png'}", file=sys.stderr)
    return 0


def _print_summary(reports: dict, label: str) -> None:
    """One line per report: mean ADD(-S)-0.1d, AUC, BOP recalls, median time, targets, recall by overlap."""
    from sinref_app.metrics.overlap import LOW_OVERLAP

    low_hdr, high_hdr = f"ov<{LOW_OVERLAP:g}", f"ov>={LOW_OVERLAP:g}"
    w = max([12, *map(len, reports)])  # the name column fits the longest name
    print(f"{label:>{w}} {'ADD(-S)-0.1d%':>13} {'AUC%':>6} {'AR_MSSD%':>8} {'AR_MSPD%':>8} {'AR_VSD%':>7} {'time_s':>7} {'targets':>7}"
          f" {low_hdr:>8} {high_hdr:>8}")
    for name, rep in reports.items():
        m, b = rep["mean"], rep["by_overlap"]
        print(f"{name:>{w}} {m['add_s_01d']:>13.1f} {m['auc_add_s']:>6.1f} {m['ar_mssd']:>8.1f} {m['ar_mspd']:>8.1f} {m['ar_vsd']:>7.1f} "
              f"{m['median_time_s']:>7.3f} {m['targets']:>7} {b['low']['add_s_01d']:>8.1f} {b['high']['add_s_01d']:>8.1f}")


def run_second_view(args: argparse.Namespace) -> int:
    from sinref_app.cli.common import open_dataset_with_refs
    from sinref_app.bench.predict_second_view import PROTOCOLS, choose_second_views, predict_second_view
    from sinref_app.app.estimators import make_estimator
    from sinref_app.io.atomic import atomic_write_json
    from sinref_app.io.results_csv import write_results
    from sinref_app.metrics.evaluation import evaluate_results
    from sinref_app.io.bop_protocol import iter_targets
    from sinref_app.metrics.overlap import reference_overlaps

    out = check_output_path(args.out, folder=True, what="--out")
    dataset, refs = open_dataset_with_refs(args.dataset, args.refs)
    estimator = make_estimator(args.estimator, args.weights)
    out.mkdir(parents=True, exist_ok=True)
    # overlap with the FIRST reference: the split says which queries the one-view protocol cannot see
    overlaps = reference_overlaps(dataset, refs, iter_targets(dataset, args.split, set(refs), refs, args.min_visib), args.split)
    second = choose_second_views(dataset, refs, overlaps, args.split)
    for oid in sorted(refs):
        if oid in second:
            v = second[oid]
            print(f"object {oid}: second view scene {v.scene_id} image {v.im_id} (overlap with the first {v.overlap:.2f})", file=sys.stderr)
        else:
            print(f"object {oid}: no clean second view, one reference only", file=sys.stderr)
    results, stats = predict_second_view(dataset, estimator, refs, {k: v.frame for k, v in second.items()}, args.split,
                                         args.min_visib, args.limit, args.second_below)
    keys = {tuple(k) for k in stats.pop("target_keys")}
    reports = {}
    for protocol in PROTOCOLS:
        write_results(out / f"results_{protocol.replace(' ', '_')}.csv", results[protocol])
        reports[protocol] = evaluate_results(dataset, results[protocol], args.split, refs, set(refs), args.min_visib, keys,
                                             overlaps, vsd=not args.no_vsd)
    print(f"\n== {estimator.name}: one reference view vs two (mean over objects; time = median per query) ==")
    _print_summary(reports, "protocol")
    if stats.get("cancelled"):
        print(f"(cancelled: scored on the {len(keys)} of {stats['targets']} queries tried)")
    n = max(len(keys) - stats["bad_input"], 1)
    print(f"(on demand ran the second view for {stats['second_view_runs']} of {n} queries ({100 * stats['second_view_runs'] / n:.0f} %),"
          f" where the first pose ranked below {args.second_below:g}; {len(second)} of {len(refs)} objects have a second view;"
          f" ov = overlap with the FIRST reference)")
    atomic_write_json(out / "report.json", {"dataset": str(dataset.root), "environment": _environment(), "estimator": estimator.name,
                                            "second_below": args.second_below,
                                            "second_views": {str(k): {"scene_id": v.scene_id, "im_id": v.im_id, "overlap_with_first": v.overlap}
                                                             for k, v in second.items()},
                                            "predict_stats": stats, "reports": reports})
    print(f"\nreport: {out / 'report.json'}", file=sys.stderr)
    return 0


def _write_overlays(dataset, references, results, folder: Path, name: str, per_object: int, split: str) -> None:
    """Estimated pose (green: posed reference points and box) and ground-truth box (blue) over the query."""
    from sinref_app.estimation.overlay import draw_pose_overlay
    from sinref_app.io.atomic import atomic_write_image

    done: dict[int, int] = {}
    for r in results:
        if done.get(r.obj_id, 0) >= per_object:
            continue
        done[r.obj_id] = done.get(r.obj_id, 0) + 1
        scene = dataset.scene(r.scene_id, split)
        ref = references[r.obj_id]
        K = scene.camera(r.im_id).intrinsics
        gt = next(g for g in scene.gt(r.im_id) if g.obj_id == r.obj_id)
        pts, _ = ref.cloud_obj()
        img = draw_pose_overlay(scene.load_rgb(r.im_id), K, gt.T_obj2cam, pts[:0], ref.box_size_m, ref.box_center_m, color=(0, 120, 255))
        img = draw_pose_overlay(img, K, r.T_obj2cam, pts, ref.box_size_m, ref.box_center_m)
        atomic_write_image(folder / f"{name}_s{r.scene_id}_i{r.im_id}_o{r.obj_id}.png", img)


def _plot_curves(out: Path, reports: dict, names: list[str]) -> None:
    """Accuracy vs ADD(-S) threshold (fraction of the diameter), mean over objects, per estimator."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sinref_app.metrics.evaluation import CURVE_THRESHOLDS

    fig, ax = plt.subplots(figsize=(6, 4))
    for name in names:
        rows = reports[name]["per_object"]
        if rows:
            acc = np.nanmean(np.array([o["curve"] for o in rows]), axis=0)
            ax.plot(CURVE_THRESHOLDS, acc * 100, label=name)
    ax.axvline(0.1, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("ADD(-S) threshold / object diameter")
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 100)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "add_curve.png", dpi=120)
    plt.close(fig)


def run_synth(args: argparse.Namespace) -> int:
    try:
        from sinref_app.sim.benchmark import run_synth_benchmark
    except ModuleNotFoundError as e:
        raise EstimationError(f"the simulated cell is not available: {e}") from e
    if not args.existing:
        check_output_path(args.out, folder=True, what="--out")
    run_synth_benchmark(args.out, generate_data=not args.existing, workers=args.workers, seed=args.seed)
    return 0


def run_model(args: argparse.Namespace) -> int:
    try:
        from sinref_app.model.benchmark import model_stats
    except ModuleNotFoundError as e:
        raise EstimationError(f"the learned model is not available: {e}") from e
    from sinref_app.cli.common import print_json

    print_json(model_stats([c.strip() for c in args.configs.split(",")]))
    return 0
