"""``sinref bench speed``: the estimator's time per pose against the keypoint anchor, same queries, same run.

The estimator (default ``geometric``) and the keypoint + RANSAC + ICP anchor
(``shared/bench/baseline_kp.py``) take turns over the same targets (GT visible masks), ``--rounds``
rounds each, the order swapped every round (A B, B A, A B, ...) so that a load spike from other jobs
on a shared machine falls on both. Printed: the median time per pose of each per round, the ratio
(estimator / anchor) per round with its median and spread (min-max), ADD(-S)-0.1d recall of each
(as ``sinref bench pose`` scores it, without VSD), the 1-minute load average at the start and end
of every round, and the estimator's stage profile (median seconds per pose of features, seeds,
global alignment, ICP, scoring, refinement).

Times: the estimator's is the ``estimate()`` call on images already in memory, with its
references prepared before the first round (a record onboarded in the app carries them,
:mod:`sinref_app.estimation.geometric.precompute`); the anchor's is its own per-target time
(loading the frame, features, registration; its reference preparation is reported apart), so the
anchor pays a few milliseconds of image reading the estimator does not.

``--render-far DIR`` renders the second set the issue asks for first: the 10 YCB objects of the
bench preset with the query camera 0.5-0.9 m from the objects (the preset's query views are
0.4-0.75 m; the references stay the preset's oblique 0.45-0.55 m view).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sinref_app.bench.anchor_view import anchor_view
from sinref_app.cli.common import add_estimator_option

#: the issue's target and aim for the ratio of median times per pose (estimator / anchor)
TARGET_RATIO = 1.3
AIM_RATIO = 0.7
#: query camera distance of the ``--render-far`` set, metres
FAR_DIST_M = (0.5, 0.9)


def register_bench(bsub) -> None:
    p = bsub.add_parser("speed", help="time per pose of the estimator against the keypoint anchor (same queries, alternating rounds)")
    p.add_argument("--dataset", default=None, help="BOP root with refs.json (e.g. `sinref synth --preset bench --out data/bench`)")
    p.add_argument("--split", default="test")
    p.add_argument("--refs", default=None)
    add_estimator_option(p)
    p.add_argument("--limit", type=int, default=3, help="at most this many queries per object [3]")
    p.add_argument("--rounds", type=int, default=3, help="rounds of each (at least 3 for a spread) [3]")
    p.add_argument("--min-visib", type=float, default=0.1)
    p.add_argument("--anchor-script", default=None, help="path of baseline_kp.py (default: shared/bench/baseline_kp.py)")
    p.add_argument("--out", default="bench_speed", help="folder for the anchor's dataset view and results CSVs")
    p.add_argument("--json", default=None, help="also write the report here as JSON")
    p.add_argument("--render-far", default=None, metavar="DIR",
                   help="first render the 10 YCB objects with the query camera 0.5-0.9 m away into DIR (then bench it)")
    p.add_argument("--far-seed", type=int, default=2027, help="seed of --render-far [2027]")
    p.add_argument("--far-frames", type=int, default=4, help="frames per query scene of --render-far [4]")
    p.set_defaults(func=run)


def render_far_set(out: str | os.PathLike, seed: int = 2027, frames: int = 4) -> Path:
    """The bench preset's protocol on the 10 YCB objects with the query camera ``FAR_DIST_M`` away.

    ``sinref synth`` has no option for the viewing distance, so the query viewpoint sampler of the
    generator is wrapped for this call (one worker: in this process); the reference views come from
    :func:`sinref_app.sim.randomiser.reference_viewpoint`, which this does not touch."""
    import functools

    from sinref_app.sim import generate as gen
    from sinref_app.sim.objects import resolve_objects

    cfg = gen.SynthConfig(out=Path(out), objects=tuple(resolve_objects(["ycb"])), seed=seed, split="test",
                          preset="bench", frames=frames, workers=1)
    original = gen.sample_viewpoint
    gen.sample_viewpoint = functools.partial(original, dist=FAR_DIST_M)
    try:
        res, _ = gen.generate_replacing(cfg, force=True)
    finally:
        gen.sample_viewpoint = original
    print(f"rendered {res.frames} frames ({len(res.instances)} instances) to {res.root}", file=sys.stderr)
    return Path(res.root)


def _load_avg() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def _run_anchor(script: Path, view: Path, csv: Path, split: str) -> tuple[list, float]:
    """One anchor round: (its results, its median reference preparation in s)."""
    from sinref_app.errors import EstimationError
    from sinref_app.io.results_csv import read_results

    proc = subprocess.run([sys.executable, str(script), "--data", str(view), "--out", str(csv), "--split", split],
                          cwd=script.parent, capture_output=True, text=True)
    if proc.returncode != 0:
        raise EstimationError("anchor failed: " + " | ".join((proc.stdout + proc.stderr).strip().splitlines()[-5:]))
    prep = float("nan")
    for line in proc.stdout.splitlines():
        if "reference prep median" in line:
            prep = float(line.rsplit("median", 1)[1].split()[0])
    return read_results(csv), prep


#: the estimator's stage profile: stage -> timing keys of ``PoseEstimate.timings`` summed into it
STAGES = {
    "features": ("query_cloud_s", "query_keypoints_s", "query_image_s"),
    "seeds": ("seeds_fpfh_s", "seeds_sift_s", "seeds_rest_box_s", "seeds_grid_s"),
    "global alignment": ("pre_score_s", "rounds_other_s"),
    "ICP": ("icp_s",),
    "scoring": ("scoring_s", "final_score_s"),
    "refinement": ("iteration_2_s", "iteration_3_s"),
    "reference (not cached)": ("prepare_reference_s",),
}


def _estimator_round(estimator, frames: list, references: dict) -> tuple[list, list[dict]]:
    """One estimator round over the preloaded ``frames``: (results, per-target timings)."""
    from sinref_app.io.results_csv import PoseResult

    results, timings = [], []
    for (scene_id, im_id, obj_id), rgb, depth, K, mask in frames:
        c0, t0 = time.process_time(), time.perf_counter()
        est = estimator.estimate(references[obj_id], rgb, depth, K, mask)
        dt = time.perf_counter() - t0
        # CPU seconds of this process (all its threads): less moved by other jobs than wall time
        timings.append({**est.timings, "cpu_s": time.process_time() - c0})
        if est.ok:
            results.append(PoseResult(scene_id, im_id, obj_id, float(est.score), np.asarray(est.T_obj2cam), dt))
        else:  # counted in the time per pose: the anchor always answers, so no query is dropped from either
            results.append(PoseResult(scene_id, im_id, obj_id, 0.0, None, dt))
    return results, timings


def stage_profile(timings: list[dict]) -> dict[str, float]:
    """Median seconds per pose of each :data:`STAGES` entry and of the whole ``total_s``."""
    prof = {stage: float(np.median([sum(t.get(k, 0.0) for k in keys) for t in timings])) for stage, keys in STAGES.items()}
    prof["total"] = float(np.median([t.get("total_s", 0.0) for t in timings]))
    return prof


def run(args: argparse.Namespace) -> int:
    from sinref_app.app.estimators import make_estimator
    from sinref_app.bench.predict import build_references, iter_targets, limit_per_object_targets
    from sinref_app.cli.common import check_output_path, open_dataset_with_refs
    from sinref_app.errors import InputError
    from sinref_app.io.atomic import atomic_write_json
    from sinref_app.metrics.evaluation import evaluate_results
    from sinref_app.paths import shared_data_root

    if args.rounds < 1:
        raise InputError(f"--rounds must be at least 1, got {args.rounds}")
    if args.render_far:
        args.dataset = str(render_far_set(args.render_far, args.far_seed, args.far_frames))
    if not args.dataset:
        raise InputError("--dataset (or --render-far) is required")
    out = check_output_path(args.out, folder=True, what="--out")
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()  # the anchor runs in its own folder: hand it absolute paths
    dataset, refs = open_dataset_with_refs(args.dataset, args.refs)
    references = build_references(dataset, refs, args.split)
    targets = limit_per_object_targets(list(iter_targets(dataset, args.split, set(references), refs, args.min_visib)), args.limit)
    frames = []
    for scene, im_id, gi, inst in targets:  # read once: both take turns on images in memory / on disk
        frames.append(((scene.scene_id, im_id, inst.obj_id), scene.load_rgb(im_id), scene.load_depth_m(im_id),
                       scene.camera(im_id).intrinsics, scene.load_mask_visib(im_id, gi)))
    keys = {(s.scene_id, im, gi) for s, im, gi, _ in targets}
    script = Path(args.anchor_script) if args.anchor_script else shared_data_root().parent / "bench" / "baseline_kp.py"
    view, _ = anchor_view(dataset, targets, args.split, out)
    estimator = make_estimator(args.estimator, None)
    # warm-up outside the rounds: one pose per object prepares its reference (what onboarding
    # stores in the record; the anchor reports its own apart) and loads the libraries
    t0 = time.perf_counter()
    first = {}
    for f in frames:
        first.setdefault(f[0][2], f)
    _estimator_round(estimator, list(first.values()), references)
    ref_prep_s = (time.perf_counter() - t0) / max(len(first), 1)
    print(f"{len(targets)} targets of {len(references)} objects; {args.rounds} rounds each, alternating; "
          f"warm-up (reference preparation + one pose) {ref_prep_s:.3f} s per object, outside the rounds", file=sys.stderr)
    rounds, est_timings, est_results, anc_results, anchor_prep = [], [], None, None, []
    for r in range(args.rounds):
        load0 = _load_avg()
        row = {"round": r + 1, "load_start": load0}
        order = ("estimator", "anchor") if r % 2 == 0 else ("anchor", "estimator")
        for who in order:
            t1 = time.perf_counter()
            if who == "estimator":
                res, tim = _estimator_round(estimator, frames, references)
                est_timings += tim
                est_results = est_results or res
                row["estimator_median_s"] = float(np.median([x.time_s for x in res]))
                row["estimator_median_cpu_s"] = float(np.median([t["cpu_s"] for t in tim]))
            else:
                res, prep = _run_anchor(script, view, out / f"results_anchor_round{r + 1}.csv", args.split)
                anchor_prep.append(prep)
                anc_results = anc_results or res
                row["anchor_median_s"] = float(np.median([x.time_s for x in res]))
            row[f"{who}_wall_s"] = time.perf_counter() - t1
        row["load_end"] = _load_avg()
        row["ratio"] = row["estimator_median_s"] / row["anchor_median_s"]
        rounds.append(row)
        print(f"round {r + 1} ({order[0]} first): {args.estimator} {row['estimator_median_s']:.3f} s/pose, anchor "
              f"{row['anchor_median_s']:.3f} s/pose, ratio {row['ratio']:.2f}x; load {load0:.2f} -> {row['load_end']:.2f}",
              file=sys.stderr)
    scored = [r for r in est_results if r.T_obj2cam is not None]
    e_rep = evaluate_results(dataset, scored, args.split, refs, set(refs), args.min_visib, keys, vsd=False)
    a_rep = evaluate_results(dataset, anc_results, args.split, refs, set(refs), args.min_visib, keys, vsd=False)
    ratios = np.array([r["ratio"] for r in rounds])
    report = {
        "dataset": str(dataset.root), "targets": len(targets), "objects": len(references), "rounds": rounds,
        "estimator": args.estimator,
        "estimator_median_s": float(np.median([r["estimator_median_s"] for r in rounds])),
        "anchor_median_s": float(np.median([r["anchor_median_s"] for r in rounds])),
        "ratio_median": float(np.median(ratios)), "ratio_min": float(ratios.min()), "ratio_max": float(ratios.max()),
        "estimator_add_s_01d": e_rep["mean"]["add_s_01d"], "anchor_add_s_01d": a_rep["mean"]["add_s_01d"],
        "estimator_no_estimate": len(est_results) - len(scored),
        "reference_prep_s": {"estimator": ref_prep_s, "anchor": float(np.nanmedian(anchor_prep))},
        "stage_profile_s": stage_profile(est_timings),
        "timings_median_s": {k: float(np.median([t.get(k, 0.0) for t in est_timings]))
                             for k in sorted({k for t in est_timings for k in t})},
        "cpu_count": os.cpu_count(),
    }
    _print_report(report)
    if args.json:
        atomic_write_json(Path(args.json), report)
    return 0


def _print_report(rep: dict) -> None:
    print(f"\n== speed: {rep['estimator']} against the keypoint anchor, {rep['targets']} targets of {rep['objects']} objects, "
          f"{len(rep['rounds'])} alternating rounds ({rep['dataset']}) ==")
    print("round  first      estimator s/pose (CPU s)  anchor s/pose  ratio  load avg (1 min) start -> end")
    for r in rep["rounds"]:
        first = "estimator" if r["round"] % 2 == 1 else "anchor"
        print(f"{r['round']:>5}  {first:<9}  {r['estimator_median_s']:>8.3f} ({r['estimator_median_cpu_s']:.3f})  "
              f"{r['anchor_median_s']:>13.3f}  {r['ratio']:>5.2f}  {r['load_start']:.2f} -> {r['load_end']:.2f}")
    print(f"median time per pose: {rep['estimator']} {rep['estimator_median_s']:.3f} s, anchor {rep['anchor_median_s']:.3f} s; "
          f"ratio {rep['ratio_median']:.2f}x (rounds {rep['ratio_min']:.2f}-{rep['ratio_max']:.2f}x; "
          f"target <= {TARGET_RATIO}x, aim {AIM_RATIO}x)")
    print(f"ADD(-S)-0.1d recall: {rep['estimator']} {rep['estimator_add_s_01d']:.1f} % "
          f"({rep['estimator_no_estimate']} without an estimate), anchor {rep['anchor_add_s_01d']:.1f} %")
    print(f"outside the rounds, per object: {rep['estimator']} warm-up (reference + one pose) {rep['reference_prep_s']['estimator']:.3f} s, "
          f"anchor reference preparation {rep['reference_prep_s']['anchor']:.3f} s")
    prof = rep["stage_profile_s"]
    total = prof["total"]
    print(f"stage profile of {rep['estimator']} (median s per pose; shares of the median total {total:.3f} s):")
    for stage, s in prof.items():
        if stage != "total":
            print(f"  {stage:<24} {s:.3f} s  ({100 * s / total if total > 0 else 0:.0f} %)")
