"""Perception benchmark on a BOP set and on the real LM-O frame (ground truth for scoring only).

Measures, over the frames of the single-reference targets, with every reference of the set onboarded:

- **proposal recall**: the share of visible objects (visib_fract >= ``min_visib``) for which some
  proposal has IoU >= 0.5 with the object's ``mask_visib``; **mean best IoU** over them;
- **identification accuracy**: the share of visible objects whose identified mask (one-to-one
  assignment) has IoU >= 0.5 with their own ``mask_visib``; the **mean identified IoU** (0 for an
  object not found); **false finds**: references given a mask in a frame where their object is not
  visible;
- **where a visible object is lost** (:func:`loss_category`): ``no proposal`` (no candidate has IoU
  >= 0.5), ``wrong identity`` (a candidate would do, but the reference got nothing or a mask that
  is mostly something else, IoU < 0.2), ``poor mask`` (it got a mask overlapping the object by IoU
  0.2-0.5);
- with an estimator, the **poses of the find** itself (:func:`sinref_app.perception.find.find_objects`
  poses the masks it identified; with identification by fit those are the fit's poses), scored as
  BOP results beside the estimator on the GT masks;
- the per-frame times of proposals, identification and poses.

The ground truth is read only after :func:`find_objects` answered, for scoring.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sinref_app.io.bop import BopDataset
from sinref_app.io.reference import ReferenceRecord
from sinref_app.io.results_csv import PoseResult
from sinref_app.perception.proposals import mask_iou

IOU_HIT = 0.5
IOU_WRONG = 0.2  # below this the identified mask is mostly another thing: a wrong identity
LOSSES = ("found", "no proposal", "wrong identity", "poor mask")


def frames_of(target_keys: list[tuple[int, int, int]]) -> list[tuple[int, int]]:
    """The distinct (scene_id, im_id) of the targets, in order."""
    seen: dict[tuple[int, int], None] = {}
    for sid, im, _ in target_keys:
        seen.setdefault((sid, im), None)
    return list(seen)


def loss_category(best_iou: float, identified_iou: float) -> str:
    """Where a visible object is lost (one of :data:`LOSSES`), from the best candidate's IoU and
    the identified mask's IoU with the object's ``mask_visib``."""
    if identified_iou >= IOU_HIT:
        return "found"
    if best_iou < IOU_HIT:
        return "no proposal"
    if identified_iou < IOU_WRONG:
        return "wrong identity"
    return "poor mask"


def bench_frames(dataset: BopDataset, references: dict[int, ReferenceRecord], frames: list[tuple[int, int]],
                 split: str = "test", min_visib: float = 0.1, progress: bool = True,
                 cancelled: Callable[[], bool] = lambda: False, estimator=None,
                 target_keys: set[tuple[int, int, int]] | None = None, find_kw: dict | None = None) -> dict:
    """Perception scores and times over ``frames`` (see module docstring).

    ``estimator``: also pose what the find identified (``results``: the poses of the targets in
    ``target_keys`` as :class:`PoseResult`, their ``time_s`` the find's pose time per posed
    object); ``find_kw``: keyword arguments for :func:`find_objects` (``identify_by_fit``,
    ``keypoint_candidates``). ``objects`` lists one record
    per visible onboarded object (scene_id, im_id, gt_index, obj_id, best_iou, identified_iou, loss).
    """
    from tqdm import tqdm

    from sinref_app.perception.find import find_objects

    named = {str(o): r for o, r in references.items()}
    best_ious, id_ious, records = [], [], []
    false_finds, frame_times, n_props, n_posed = 0, [], [], []
    t_prop, t_ident, t_pose = [], [], []
    results: list[PoseResult] = []
    reasons: dict[str, int] = {}
    try:
        for sid, im in tqdm(frames, desc="perception", unit="frame", disable=not progress):
            if cancelled():
                break
            scene = dataset.scene(sid, split)
            rgb, depth, K = scene.load_rgb(im), scene.load_depth_m(im), scene.camera(im).intrinsics
            t0 = time.perf_counter()
            res = find_objects(named, rgb, depth, K, estimator, **(find_kw or {}))
            frame_times.append(time.perf_counter() - t0)
            t_prop.append(res.timings["proposals"])
            t_ident.append(res.timings["identify"])
            t_pose.append(res.timings.get("poses", 0.0))
            n_props.append(len(res.proposals))
            found = res.by_name()
            n_posed.append(res.n_poses)  # every estimator call, the open pairs' included
            per_pose = res.timings.get("poses", 0.0) / max(1, res.n_poses)
            # scoring only from here on
            infos = scene.gt_info(im)
            present = set()
            for gi, inst in enumerate(scene.gt(im)):
                vis = float(infos[gi].get("visib_fract", 1.0)) if infos and gi < len(infos) else 1.0
                if vis < min_visib:
                    continue
                gt = scene.load_mask_visib(im, gi) > 0
                if not gt.any():
                    continue
                present.add(str(inst.obj_id))
                best = max([mask_iou(p.mask, gt) for p in res.proposals], default=0.0)
                best_ious.append(best)
                if str(inst.obj_id) not in found:
                    continue  # an object that is not onboarded counts for the proposals only
                f = found[str(inst.obj_id)]
                iou = mask_iou(f.mask, gt) if f.mask is not None else 0.0
                id_ious.append(iou)
                records.append({"scene_id": sid, "im_id": im, "gt_index": gi, "obj_id": inst.obj_id, "visib_fract": vis,
                                "best_iou": best, "identified_iou": iou, "loss": loss_category(best, iou)})
                if estimator is not None and (target_keys is None or (sid, im, gi) in target_keys):
                    if f.estimate is not None and f.estimate.ok:
                        results.append(PoseResult(sid, im, inst.obj_id, float(f.estimate.score),
                                                  np.asarray(f.estimate.T_obj2cam), per_pose))
                    else:
                        why = (f.reason or "no estimate").split(" (")[0]
                        reasons[why] = reasons.get(why, 0) + 1
            false_finds += sum(1 for n, f in found.items() if f.mask is not None and n not in present)
    except KeyboardInterrupt:
        pass
    b = np.asarray(best_ious)
    ok = [r["identified_iou"] >= IOU_HIT for r in records]
    per_object: dict[int, list[bool]] = {}
    losses = {k: 0 for k in LOSSES}
    for r in records:
        per_object.setdefault(r["obj_id"], []).append(r["identified_iou"] >= IOU_HIT)
        losses[r["loss"]] += 1
    out = {
        "frames": len(frame_times),
        "visible_objects": int(len(b)),
        "proposal_recall": float(np.mean(b >= IOU_HIT) * 100) if len(b) else float("nan"),
        "mean_best_iou": float(np.mean(b)) if len(b) else float("nan"),
        "identification_accuracy": float(np.mean(ok) * 100) if ok else float("nan"),
        "mean_identified_iou": float(np.mean(id_ious)) if id_ious else float("nan"),
        "false_finds": int(false_finds),
        "false_finds_per_frame": float(false_finds / max(1, len(frame_times))),
        "proposals_per_frame": float(np.mean(n_props)) if n_props else float("nan"),
        "poses_per_frame": float(np.mean(n_posed)) if n_posed else float("nan"),
        "median_frame_s": float(np.median(frame_times)) if frame_times else float("nan"),
        "median_proposals_s": float(np.median(t_prop)) if t_prop else float("nan"),
        "median_identify_s": float(np.median(t_ident)) if t_ident else float("nan"),
        "median_poses_s": float(np.median(t_pose)) if t_pose else float("nan"),
        "losses": losses,
        "per_object_identification": {str(k): float(np.mean(v) * 100) for k, v in sorted(per_object.items())},
        "objects": records,
    }
    if estimator is not None:
        out["results"] = results
        out["no_estimate_reasons"] = reasons
    return out


def target_passes(dataset: BopDataset, results: list[PoseResult], keys: list[tuple[int, int, int]],
                  split: str = "test") -> dict[tuple[int, int, int], bool]:
    """{(scene_id, im_id, gt_index): ADD(-S) < 0.1 d} of the best-scoring result of each target's
    object in its frame (False without a result); the same error as
    :func:`sinref_app.metrics.evaluation.evaluate_results`, kept per target to join with the masks."""
    from sinref_app.geometry.pointcloud import farthest_point_sample_indices
    from sinref_app.metrics.evaluation import N_MODEL_POINTS
    from sinref_app.metrics.pose_errors import add_or_adds

    by_key: dict[tuple[int, int, int], list[PoseResult]] = {}
    for r in results:
        by_key.setdefault((r.scene_id, r.im_id, r.obj_id), []).append(r)
    pts: dict[int, np.ndarray] = {}
    out = {}
    for sid, im, gi in keys:
        inst = dataset.scene(sid, split).gt(im)[gi]
        cands = by_key.get((sid, im, inst.obj_id), [])
        if not cands:
            out[(sid, im, gi)] = False
            continue
        info = dataset.models_info[inst.obj_id]
        if inst.obj_id not in pts:
            V = dataset.load_model(inst.obj_id).vertices
            pts[inst.obj_id] = V[farthest_point_sample_indices(V, N_MODEL_POINTS)]
        err = min(add_or_adds(r.T_obj2cam, inst.T_obj2cam, pts[inst.obj_id], info.is_symmetric) for r in cands)
        out[(sid, im, gi)] = bool(err < 0.1 * info.diameter)
    return out


def loss_table(objects: list[dict], gt_pass: dict, auto_pass: dict) -> dict:
    """Pose recall lost by auto masks, by where the mask went wrong: {loss: {targets, gt_ok,
    auto_ok, points}} over the targets scored in both runs (``points``: (gt_ok - auto_ok) as a
    share of all those targets, in percentage points)."""
    rows = [o for o in objects if (o["scene_id"], o["im_id"], o["gt_index"]) in gt_pass]
    n = max(1, len(rows))
    out = {}
    for loss in LOSSES:
        sel = [o for o in rows if o["loss"] == loss]
        k = [(o["scene_id"], o["im_id"], o["gt_index"]) for o in sel]
        g = sum(gt_pass[x] for x in k)
        a = sum(auto_pass.get(x, False) for x in k)
        out[loss] = {"targets": len(sel), "gt_ok": int(g), "auto_ok": int(a), "points": 100.0 * (g - a) / n}
    return out


def time_by_reference_count(dataset: BopDataset, references: dict[int, ReferenceRecord], frames: list[tuple[int, int]],
                            estimator, counts: tuple[int, ...] = (1, 3, 8), split: str = "test",
                            min_visib: float = 0.1, find_kw: dict | None = None) -> dict:
    """Seconds per frame of :func:`find_objects` with 1, 3, 8 ... onboarded objects on the same frames.

    For each frame the onboarded set of size n is the frame's visible objects first (so each
    count has objects to find: one of them for n = 1) filled up with absent ones in id order; the
    same frames for every count, so the ratios are not a different scene's. ``estimator`` None
    times identification only. Returns {n: {median_s, proposals_s, identify_s, poses_s, poses}}.
    """
    from sinref_app.perception.find import find_objects

    ids = sorted(references)
    out: dict[int, dict] = {}
    rows: dict[int, list[dict]] = {n: [] for n in counts}
    for sid, im in frames:
        scene = dataset.scene(sid, split)
        infos = scene.gt_info(im)
        vis = [g.obj_id for k, g in enumerate(scene.gt(im))
               if g.obj_id in references and (not infos or float(infos[k].get("visib_fract", 1.0)) >= min_visib)]
        order = list(dict.fromkeys(vis + ids))
        rgb, depth, K = scene.load_rgb(im), scene.load_depth_m(im), scene.camera(im).intrinsics
        for n in counts:
            named = {str(o): references[o] for o in order[:n]}
            res = find_objects(named, rgb, depth, K, estimator, **(find_kw or {}))
            rows[n].append({**res.timings, "n_posed": res.n_poses})
    for n, rs in rows.items():
        if not rs:
            continue
        med = {k: float(np.median([r.get(k, 0.0) for r in rs])) for k in ("total", "proposals", "identify", "poses")}
        out[n] = {"frames": len(rs), "median_s": med["total"], "proposals_s": med["proposals"],
                  "identify_s": med["identify"], "poses_s": med["poses"],
                  "poses_per_frame": float(np.mean([r["n_posed"] for r in rs]))}
    return out


def bench_real_frame(folder: str | Path, min_visib: float = 0.1, alternatives_max_m: float | None = None) -> dict:
    """Proposal recall and IoU against the masks of a real BOP scene folder (e.g. the LM-O frame).

    ``alternatives_max_m``: also the overlapping candidates up to that size (what
    :func:`~sinref_app.perception.find.find_objects` adds from the onboarded boxes; the caller
    passes 1.1x the largest onboarded box's diagonal); None = the partition only."""
    from sinref_app.io.bop import BopScene, load_json
    from sinref_app.perception.proposals import ProposalConfig, propose_instances

    folder = Path(folder)
    scene = BopScene(folder, scene_id=0 if not folder.name.isdigit() else None)
    out = {"frames": 0, "objects": []}
    ious = []
    t = []
    for im in scene.image_ids():
        rgb, depth, K = scene.load_rgb(im), scene.load_depth_m(im), scene.camera(im).intrinsics
        t0 = time.perf_counter()
        props = propose_instances(rgb, depth, K, config=ProposalConfig(alternatives_max_m=alternatives_max_m))
        t.append(time.perf_counter() - t0)
        out["frames"] += 1
        infos = scene.gt_info(im)
        # only the object ids and masks are needed: read them without the poses
        entries = load_json(folder / "scene_gt.json").get(str(im), [])
        for gi, entry in enumerate(entries):
            vis = float(infos[gi].get("visib_fract", 1.0)) if infos and gi < len(infos) else 1.0
            if vis < min_visib:
                continue
            gt = scene.load_mask_visib(im, gi) > 0
            best = max([mask_iou(p.mask, gt) for p in props], default=0.0)
            ious.append(best)
            out["objects"].append({"im_id": im, "obj_id": int(entry["obj_id"]), "visib_fract": vis, "best_iou": best})
        out.setdefault("proposals", []).append(len(props))
    b = np.asarray(ious)
    out["proposal_recall"] = float(np.mean(b >= IOU_HIT) * 100) if len(b) else float("nan")
    out["mean_best_iou"] = float(np.mean(b)) if len(b) else float("nan")
    out["median_s"] = float(np.median(t)) if t else float("nan")
    return out


def bench_real_find(folder: str | Path, dataset: BopDataset, references: dict[int, ReferenceRecord], estimator,
                    min_visib: float = 0.1, find_kw: dict | None = None) -> dict:
    """The whole find on a real BOP scene folder (the LM-O frame) with the given references (the
    bench preset's rendered LineMOD references: a real query against references rendered from the
    same meshes, the single-reference protocol across the sim-to-real gap), scored per object:
    identified IoU, where it is lost, and ADD(-S)-0.1d of the find's pose beside the estimator on
    the GT mask. ``dataset`` supplies the models (metres, BOP model frame) and their info.

    Every reference is onboarded; objects of the frame without a reference count for nothing."""
    from sinref_app.geometry.pointcloud import farthest_point_sample_indices
    from sinref_app.io.bop import BopScene
    from sinref_app.metrics.evaluation import N_MODEL_POINTS
    from sinref_app.metrics.pose_errors import add_or_adds
    from sinref_app.perception.find import find_objects

    folder = Path(folder)
    scene = BopScene(folder, scene_id=0 if not folder.name.isdigit() else None)
    named = {str(o): r for o, r in references.items()}
    out: dict = {"objects": [], "frames": 0}
    times = []
    for im in scene.image_ids():
        rgb, depth, K = scene.load_rgb(im), scene.load_depth_m(im), scene.camera(im).intrinsics
        res = find_objects(named, rgb, depth, K, estimator, **(find_kw or {}))
        times.append(res.timings)
        out["frames"] += 1
        found = res.by_name()
        infos = scene.gt_info(im)
        present = set()
        for gi, inst in enumerate(scene.gt(im)):
            vis = float(infos[gi].get("visib_fract", 1.0)) if infos and gi < len(infos) else 1.0
            if vis < min_visib or inst.obj_id not in references:
                continue
            present.add(str(inst.obj_id))
            gt = scene.load_mask_visib(im, gi) > 0
            best = max([mask_iou(p.mask, gt) for p in res.proposals], default=0.0)
            f = found[str(inst.obj_id)]
            iou = mask_iou(f.mask, gt) if f.mask is not None else 0.0
            info = dataset.models_info[inst.obj_id]
            V = dataset.load_model(inst.obj_id).vertices
            pts = V[farthest_point_sample_indices(V, N_MODEL_POINTS)]
            ok = {}
            if estimator is not None:
                e_gt = estimator.estimate(references[inst.obj_id], rgb, depth, K, gt)
                for key, e in (("gt", e_gt), ("auto", f.estimate)):
                    ok[key] = bool(e is not None and e.ok
                                   and add_or_adds(e.T_obj2cam, inst.T_obj2cam, pts, info.is_symmetric) < 0.1 * info.diameter)
            out["objects"].append({"im_id": im, "obj_id": inst.obj_id, "visib_fract": vis, "best_iou": best,
                                   "identified_iou": iou, "loss": loss_category(best, iou), **{f"pose_{k}": v for k, v in ok.items()}})
        out["false_finds"] = out.get("false_finds", 0) + sum(1 for n, f in found.items() if f.mask is not None and n not in present)
    objs = out["objects"]
    out["identification_accuracy"] = float(np.mean([o["identified_iou"] >= IOU_HIT for o in objs]) * 100) if objs else float("nan")
    out["proposal_recall"] = float(np.mean([o["best_iou"] >= IOU_HIT for o in objs]) * 100) if objs else float("nan")
    if estimator is not None and objs:
        out["pose_gt"] = float(np.mean([o["pose_gt"] for o in objs]) * 100)
        out["pose_auto"] = float(np.mean([o["pose_auto"] for o in objs]) * 100)
    out["timings"] = times
    return out
