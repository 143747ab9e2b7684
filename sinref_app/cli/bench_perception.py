"""``sinref bench perception``: proposals, identification and poses with found masks vs GT masks.

One run, the same targets for every row:

1. the estimator on the GT masks (``mask_visib``): the reference row;
2. the find over the targets' frames with every reference onboarded
   (:func:`sinref_app.bench.perception.bench_frames`): proposal recall (IoU >= 0.5),
   identification accuracy, mean mask IoU, false finds, where each visible object is lost (no
   proposal / wrong identity / poor mask), and the find's own poses (``--identify fit``: the poses
   identification made; ``look``: the estimator on the identified masks), scored as the auto row;
   targets without an estimate; the pose recall each loss costs; per object;
3. ``find_objects`` on three-object frames against one standalone pose timed beside it, and the
   time per frame with 1, 3 and 8 onboarded objects on the same frames (``--scale-frames``);
4. the real LM-O frame (``--real``, default the shared data's ``real/lmo_scene2_im3``): proposal
   recall against its masks, and the whole find with the set's (rendered) references, per object;
5. with ``--anchor``, the keypoint + RANSAC + ICP anchor (``shared/bench/baseline_kp.py``) on the
   same targets, its median time per pose beside the estimator's.

``--identify look --no-keypoint-candidates`` is the find before issue 39.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sinref_app.bench.anchor_view import anchor_view
from sinref_app.cli.common import add_estimator_option


def register_bench(bsub) -> None:
    p = bsub.add_parser("perception", help="proposal recall, identification, pose recall with found vs GT masks")
    p.add_argument("--dataset", required=True, help="BOP root with refs.json, e.g. `sinref synth --preset bench` output")
    p.add_argument("--split", default="test")
    p.add_argument("--refs", default=None)
    add_estimator_option(p)
    p.add_argument("--limit", type=int, default=None, help="at most this many queries per object")
    p.add_argument("--min-visib", type=float, default=0.1)
    p.add_argument("--no-pose", action="store_true", help="perception numbers only (no pose recall)")
    p.add_argument("--real", default=None, help="real BOP scene folder to score proposals on (default: shared real/lmo_scene2_im3)")
    p.add_argument("--find-frames", type=int, default=5, help="three-object frames to time find_objects with poses on")
    p.add_argument("--anchor", action="store_true", help="also time shared/bench/baseline_kp.py on the same targets")
    p.add_argument("--anchor-script", default=None, help="path of baseline_kp.py (default: shared/bench/baseline_kp.py)")
    p.add_argument("--identify", choices=("fit", "look"), default="fit",
                   help="fit: settle open pairs by posing them (default); look: colour, size and keypoints only")
    p.add_argument("--no-keypoint-candidates", action="store_true", help="no candidates around the references' keypoint matches")
    p.add_argument("--scale-frames", type=int, default=3, help="frames to time find_objects on with 1, 3 and 8 onboarded objects")
    p.add_argument("--out", default="bench_perception", help="folder for the report JSON and results CSVs")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from sinref_app.cli.common import check_output_path, open_dataset_with_refs
    from sinref_app.errors import SinrefError
    from sinref_app.bench.predict import build_references, iter_targets, limit_per_object_targets, predict_dataset
    from sinref_app.app.estimators import make_estimator
    from sinref_app.io.atomic import atomic_write_json
    from sinref_app.io.results_csv import write_results
    from sinref_app.metrics.evaluation import evaluate_results
    from sinref_app.paths import shared_data_root
    from sinref_app.bench.perception import (bench_frames, bench_real_find, bench_real_frame, frames_of, loss_table, target_passes,
                                             time_by_reference_count)
    from sinref_app.perception.find import proposal_config_for

    out = check_output_path(args.out, folder=True, what="--out")
    dataset, refs = open_dataset_with_refs(args.dataset, args.refs)
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()  # the anchor runs in its own folder: hand it absolute paths
    references = build_references(dataset, refs, args.split)
    targets = limit_per_object_targets(list(iter_targets(dataset, args.split, set(references), refs, args.min_visib)), args.limit)
    keys = [(s.scene_id, im, gi) for s, im, gi, _ in targets]
    fit = {"identify_by_fit": args.identify == "fit", "keypoint_candidates": not args.no_keypoint_candidates}
    report: dict = {"dataset": str(dataset.root), "limit": args.limit, "targets": len(keys), "identify": args.identify,
                    "keypoint_candidates": fit["keypoint_candidates"]}

    print(f"perception over {len(frames_of(keys))} frames ({len(keys)} targets, {len(references)} onboarded objects, "
          f"identification by {args.identify})", file=sys.stderr)
    estimator = None if args.no_pose else make_estimator(args.estimator)
    rows: dict = {}
    if estimator is not None:
        # the estimator on the GT masks first: the same targets and estimator as the find's poses below
        results, stats = predict_dataset(dataset, estimator, refs, args.split, "gt", args.min_visib, args.limit,
                                         references=references)
        write_results(out / "results_gt.csv", results)
        tk = {tuple(k) for k in stats.pop("target_keys")}
        rows["gt"] = evaluate_results(dataset, results, args.split, refs, set(refs), args.min_visib, tk, vsd=False)
        rows["gt"]["predict_stats"] = stats
        gt_results = results
    perc = bench_frames(dataset, references, frames_of(keys), args.split, args.min_visib, estimator=estimator,
                        target_keys=set(keys), find_kw=fit)
    auto_results = perc.pop("results", None)
    report["perception"] = perc
    print("\n== perception (no ground truth used; scored against mask_visib) ==")
    print(f"visible objects {perc['visible_objects']} in {perc['frames']} frames, {perc['proposals_per_frame']:.1f} proposals/frame")
    print(f"proposal recall (IoU>=0.5)   {perc['proposal_recall']:.1f} %   mean best IoU {perc['mean_best_iou']:.3f}")
    print(f"identification accuracy      {perc['identification_accuracy']:.1f} %   mean identified IoU {perc['mean_identified_iou']:.3f}")
    print(f"false finds                  {perc['false_finds']} ({perc['false_finds_per_frame']:.2f} per frame)")
    print("lost objects                 " + ", ".join(f"{k} {v}" for k, v in perc["losses"].items()))
    print(f"time per frame (median)      {perc['median_frame_s']:.3f} s (proposals {perc['median_proposals_s']:.3f}, "
          f"identification {perc['median_identify_s']:.3f}, poses {perc['median_poses_s']:.3f}; "
          f"{perc['poses_per_frame']:.1f} poses per frame)")

    if estimator is not None:
        write_results(out / "results_auto.csv", auto_results)
        rows["auto"] = evaluate_results(dataset, auto_results, args.split, refs, set(refs), args.min_visib, tk, vsd=False)
        rows["auto"]["predict_stats"] = {"reasons": perc["no_estimate_reasons"]}
        report["poses"] = rows
        print(f"\n== poses [{estimator.name}], same {len(tk)} targets (auto: the find's own poses) ==")
        print(f"{'masks':>6} {'ADD(-S)-0.1d%':>13} {'AUC%':>6} {'AR_MSSD%':>8} {'estimated':>9} {'median s/pose':>13}")
        for m, rep in rows.items():
            mm = rep["mean"]
            print(f"{m:>6} {mm['add_s_01d']:>13.1f} {mm['auc_add_s']:>6.1f} {mm['ar_mssd']:>8.1f} {mm['estimated']:>9} {mm['median_time_s']:>13.3f}")
        d = rows["auto"]["mean"]["add_s_01d"] - rows["gt"]["mean"]["add_s_01d"]
        print(f"auto - gt: {d:+.1f} points (target: within 5)")
        n_none = rows["auto"]["mean"]["targets"] - rows["auto"]["mean"]["estimated"]
        reasons = perc["no_estimate_reasons"]
        est_keys = {(r.scene_id, r.im_id, r.obj_id) for r in auto_results}
        n_none_30 = sum(1 for o in perc["objects"] if (o["scene_id"], o["im_id"], o["gt_index"]) in tk
                        and o.get("visib_fract", 1.0) >= 0.3 and (o["scene_id"], o["im_id"], o["obj_id"]) not in est_keys)
        report["no_estimate_visible_30"] = n_none_30
        print(f"auto masks, targets without an estimate: {n_none} ({n_none_30} of them at least 30 % visible; target 0)" + (
            " (" + "; ".join(f"{v}x {k}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])[:5]) + ")" if reasons else ""))
        tkl = sorted(tk)
        gp, ap = target_passes(dataset, gt_results, tkl, args.split), target_passes(dataset, auto_results, tkl, args.split)
        lt = loss_table(perc["objects"], gp, ap)
        report["pose_loss_by_mask"] = lt
        print("where the auto row loses (targets: right with GT masks -> right with auto masks, points of the mean):")
        for k, v in lt.items():
            print(f"  {k:<15} {v['targets']:>4} targets  {v['gt_ok']:>4} -> {v['auto_ok']:<4} {v['points']:+6.1f}")
        report["per_object"] = _per_object(perc, rows)
        _print_per_object(report["per_object"])
        if args.find_frames > 0:
            report["find_frame"] = _find_frame_timing(dataset, references, keys, estimator, args, rows["gt"], fit)

    if args.scale_frames > 0:
        frames = frames_of(keys)
        step = max(1, len(frames) // args.scale_frames)
        picked = frames[::step][: args.scale_frames]
        counts = tuple(n for n in (1, 3, 8) if n <= len(references))
        sc = time_by_reference_count(dataset, references, picked, estimator, counts, args.split, args.min_visib, fit)
        report["time_by_reference_count"] = sc
        print(f"\n== time per frame by onboarded objects ({len(picked)} frames, {'with' if estimator else 'without'} poses) ==")
        for n, v in sc.items():
            print(f"  {n} objects: {v['median_s']:.3f} s (proposals {v['proposals_s']:.3f}, identification {v['identify_s']:.3f}, "
                  f"poses {v['poses_s']:.3f}; {v['poses_per_frame']:.1f} poses) = {v['median_s'] / sc[counts[0]]['median_s']:.2f}x one object")

    real = Path(args.real) if args.real else shared_data_root() / "real" / "lmo_scene2_im3"
    r = None
    if real.is_dir():
        try:
            # the candidates find_objects would make with this set onboarded (LM-O's objects are in the bench set)
            r = bench_real_frame(real, args.min_visib, proposal_config_for(references).alternatives_max_m)
        except SinrefError as e:  # the real frame is an extra; a problem with it does not end the run
            print(f"\nreal frame {real}: not scored ({e})")
    if r is not None:
        report["real"] = {"folder": str(real), **r}
        print(f"\n== real frame {real.name} ==")
        print(f"proposal recall (IoU>=0.5) {r['proposal_recall']:.1f} %  mean best IoU {r['mean_best_iou']:.3f}  "
              f"({len(r['objects'])} objects, {r['proposals'][0]} proposals, {r['median_s']:.3f} s)")
        print("  " + "  ".join(f"obj {o['obj_id']} ({o['visib_fract']:.2f} visible): {o['best_iou']:.2f}" for o in r["objects"]))
        try:
            rf = bench_real_find(real, dataset, references, estimator, args.min_visib, fit)
        except SinrefError as e:
            print(f"real frame find: not run ({e})")
            rf = None
        if rf is not None:
            report["real"]["find"] = rf
            print(f"find with the set's references (rendered; a real query): proposal recall {rf['proposal_recall']:.1f} %, "
                  f"identification {rf['identification_accuracy']:.1f} %, false finds {rf['false_finds']}"
                  + (f", ADD(-S)-0.1d gt {rf['pose_gt']:.1f} % / auto {rf['pose_auto']:.1f} %" if "pose_gt" in rf else ""))
            for o in rf["objects"]:
                print(f"  obj {o['obj_id']:>2} ({o['visib_fract']:.2f} visible): best {o['best_iou']:.2f} identified {o['identified_iou']:.2f} "
                      f"{o['loss']}" + (f"; pose gt {'ok' if o['pose_gt'] else 'x'} auto {'ok' if o['pose_auto'] else 'x'}" if "pose_gt" in o else ""))
    if estimator is not None and args.anchor:
        report["speed"] = _anchor_speed(args, dataset, targets, out, rows["gt"])
    atomic_write_json(out / "report.json", report)
    print(f"\nreport: {out / 'report.json'}", file=sys.stderr)
    return 0


def _per_object(perc: dict, rows: dict) -> dict:
    """{obj_id: identification %, ADD(-S)-0.1d % with GT and auto masks, losses} per object."""
    gt = {o["obj_id"]: o for o in rows["gt"]["per_object"]}
    auto = {o["obj_id"]: o for o in rows["auto"]["per_object"]}
    out = {}
    for oid in sorted(gt):
        recs = [o for o in perc["objects"] if o["obj_id"] == oid]
        losses = {}
        for o in recs:
            losses[o["loss"]] = losses.get(o["loss"], 0) + 1
        out[str(oid)] = {"targets": gt[oid]["targets"], "identification": perc["per_object_identification"].get(str(oid), float("nan")),
                         "gt": gt[oid]["add_s_01d"], "auto": auto.get(oid, {}).get("add_s_01d", 0.0), "losses": losses}
    return out


def _print_per_object(per: dict) -> None:
    print(f"{'obj':>5} {'n':>3} {'ident%':>7} {'gt%':>6} {'auto%':>6}  losses (visible objects in the targets' frames)")
    for oid, v in per.items():
        ls = ", ".join(f"{k} {n}" for k, n in v["losses"].items() if k != "found")
        print(f"{oid:>5} {v['targets']:>3} {v['identification']:>7.1f} {v['gt']:>6.1f} {v['auto']:>6.1f}  {ls}")


def _find_frame_timing(dataset, references, keys, estimator, args, gt_report: dict, fit: dict) -> dict:
    """find_objects with poses on up to ``--find-frames`` frames showing exactly three onboarded
    objects: its total time against the median time of one pose (GT-mask run, same targets)."""
    from sinref_app.perception.find import find_objects

    named = {str(o): r for o, r in references.items()}
    picked = []
    for sid, im in dict.fromkeys((s, i) for s, i, _ in keys):
        scene = dataset.scene(sid, args.split)
        infos = scene.gt_info(im)
        vis = [g.obj_id for k, g in enumerate(scene.gt(im))
               if g.obj_id in references and (not infos or float(infos[k].get("visib_fract", 1.0)) >= args.min_visib)]
        if len(vis) == 3:
            picked.append((sid, im))
        if len(picked) >= args.find_frames:
            break
    totals, stages, n_poses, singles = [], [], [], []
    for sid, im in picked:
        scene = dataset.scene(sid, args.split)
        rgb, depth, K = scene.load_rgb(im), scene.load_depth_m(im), scene.camera(im).intrinsics
        res = find_objects(named, rgb, depth, K, estimator, **fit)
        totals.append(res.timings["total"])
        stages.append(res.timings)
        n_poses.append(res.n_poses)
        # one standalone pose in the same minute (the load of a shared machine moves between runs):
        # the frame's first onboarded object on its GT mask
        gi, inst = next((k, g) for k, g in enumerate(scene.gt(im)) if g.obj_id in references)
        t0 = time.perf_counter()
        estimator.estimate(references[inst.obj_id], rgb, depth, K, scene.load_mask_visib(im, gi) > 0)
        singles.append(time.perf_counter() - t0)
    one = float(np.median(singles)) if singles else float("nan")
    if not totals:
        return {}
    med = float(np.median(totals))
    share = {k: float(np.median([t[k] for t in stages])) for k in ("proposals", "identify", "poses")}
    # one pose timed inside the same calls: on a shared machine the load moves between the GT run and this one
    inside = float(np.median([t["poses"] / n for t, n in zip(stages, n_poses) if n > 0])) if any(n_poses) else float("nan")
    print(f"\n== find on {len(totals)} three-object frames ==\nproposals + identification + poses: median {med:.3f} s "
          f"(proposals {share['proposals']:.3f}, identification {share['identify']:.3f}, poses {share['poses']:.3f}; "
          f"{np.mean(n_poses):.1f} poses per frame) = {med / one:.2f}x one standalone pose timed beside it ({one:.3f} s; "
          f"target <= 3x); one pose inside the find {inside:.3f} s")
    return {"frames": len(totals), "median_total_s": med, "median_stage_s": share, "poses_per_frame": float(np.mean(n_poses)),
            "one_pose_s": one, "ratio": med / one, "one_pose_in_find_s": inside, "ratio_in_find": med / inside}


def _anchor_speed(args, dataset, targets, out: Path, gt_report: dict) -> dict:
    """Run baseline_kp.py on a view of the dataset that lists exactly these targets; compare medians."""
    from sinref_app.io.results_csv import read_results
    from sinref_app.paths import shared_data_root

    script = Path(args.anchor_script) if args.anchor_script else shared_data_root().parent / "bench" / "baseline_kp.py"
    view, n_targets = anchor_view(dataset, targets, args.split, out)
    csv = out / "results_anchor_kp.csv"
    print(f"\nanchor: {script} on the same {n_targets} targets ...", file=sys.stderr)
    from tqdm import tqdm

    t0 = time.perf_counter()
    tail: list[str] = []
    proc = subprocess.Popen([sys.executable, str(script), "--data", str(view), "--out", str(csv), "--split", args.split],
                            cwd=script.parent, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        with tqdm(total=n_targets, desc="anchor [baseline_kp]", unit="query") as bar:
            for line in proc.stdout:  # one line per target
                tail = (tail + [line.rstrip()])[-5:]
                if line.startswith("scene "):
                    bar.update(1)
        proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        proc.wait()
        return {"error": "cancelled"}
    if proc.returncode != 0:
        print("anchor failed: " + " | ".join(tail), file=sys.stderr)
        return {"error": " | ".join(tail)}
    anchor = read_results(csv)
    a_med = float(np.median([r.time_s for r in anchor]))
    g_med = gt_report["mean"]["median_time_s"]
    from sinref_app.metrics.evaluation import evaluate_results

    keys = {(s.scene_id, im, gi) for s, im, gi, _ in targets}  # scored on the same targets as the estimator
    a_rep = evaluate_results(dataset, anchor, args.split, None, None, args.min_visib, keys, vsd=False)
    print(f"\n== speed, same targets ==\ngeometric {g_med:.3f} s/pose (ADD(-S)-0.1d {gt_report['mean']['add_s_01d']:.1f} %)  "
          f"anchor baseline_kp {a_med:.3f} s/pose ({a_rep['mean']['add_s_01d']:.1f} %)  ratio {g_med / a_med:.2f}x (target <= 1.3x); "
          f"anchor wall {time.perf_counter() - t0:.0f} s")
    return {"geometric_median_s": g_med, "anchor_median_s": a_med, "ratio": g_med / a_med,
            "anchor_add_s_01d": a_rep["mean"]["add_s_01d"], "anchor_stdout_tail": tail}
