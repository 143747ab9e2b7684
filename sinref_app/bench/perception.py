"""Perception benchmark on a BOP set and on the real LM-O frame (ground truth for scoring only).

Measures, over the frames of the single-reference targets:

- **proposal recall**: the share of visible objects (visib_fract >= ``min_visib``) for which some
  proposal has IoU >= 0.5 with the object's ``mask_visib``; **mean best IoU** over them;
- **identification accuracy**: the share of visible objects whose identified mask (every
  reference of the set onboarded, one-to-one assignment) has IoU >= 0.5 with their own
  ``mask_visib``; the **mean identified IoU** (0 for an object not found); **false finds**: references
  given a mask in a frame where their object is not visible;
- the per-frame time of proposals + identification.

The ground truth is read only after :func:`find_objects` answered, for scoring.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sinref_app.io.bop import BopDataset
from sinref_app.io.reference import ReferenceRecord
from sinref_app.perception.proposals import mask_iou

IOU_HIT = 0.5


def frames_of(target_keys: list[tuple[int, int, int]]) -> list[tuple[int, int]]:
    """The distinct (scene_id, im_id) of the targets, in order."""
    seen: dict[tuple[int, int], None] = {}
    for sid, im, _ in target_keys:
        seen.setdefault((sid, im), None)
    return list(seen)


def bench_frames(dataset: BopDataset, references: dict[int, ReferenceRecord], frames: list[tuple[int, int]],
                 split: str = "test", min_visib: float = 0.1, progress: bool = True,
                 cancelled: Callable[[], bool] = lambda: False) -> dict:
    """Proposal recall, identification accuracy, IoUs and times over ``frames`` (see module docstring)."""
    from tqdm import tqdm

    from sinref_app.perception.find import find_objects

    named = {str(o): r for o, r in references.items()}
    best_ious, id_ious, id_ok, visible_names = [], [], [], []
    false_finds, frame_times, n_props = 0, [], []
    t_prop, t_ident = [], []
    per_object: dict[int, list[bool]] = {}
    try:
        for sid, im in tqdm(frames, desc="perception", unit="frame", disable=not progress):
            if cancelled():
                break
            scene = dataset.scene(sid, split)
            rgb, depth, K = scene.load_rgb(im), scene.load_depth_m(im), scene.camera(im).intrinsics
            t0 = time.perf_counter()
            res = find_objects(named, rgb, depth, K, None)
            frame_times.append(time.perf_counter() - t0)
            t_prop.append(res.timings["proposals"])
            t_ident.append(res.timings["identify"])
            n_props.append(len(res.proposals))
            found = res.by_name()
            # scoring only from here on
            infos = scene.gt_info(im)
            present = set()
            for gi, inst in enumerate(scene.gt(im)):
                if infos and gi < len(infos) and float(infos[gi].get("visib_fract", 1.0)) < min_visib:
                    continue
                gt = scene.load_mask_visib(im, gi) > 0
                if not gt.any():
                    continue
                present.add(str(inst.obj_id))
                best_ious.append(max([mask_iou(p.mask, gt) for p in res.proposals], default=0.0))
                if str(inst.obj_id) not in found:
                    continue  # an object that is not onboarded counts for the proposals only
                f = found[str(inst.obj_id)]
                iou = mask_iou(f.mask, gt) if f.mask is not None else 0.0
                id_ious.append(iou)
                id_ok.append(iou >= IOU_HIT)
                per_object.setdefault(inst.obj_id, []).append(iou >= IOU_HIT)
                visible_names.append(inst.obj_id)
            false_finds += sum(1 for n, f in found.items() if f.mask is not None and n not in present)
    except KeyboardInterrupt:
        pass
    b = np.asarray(best_ious)
    return {
        "frames": len(frame_times),
        "visible_objects": int(len(b)),
        "proposal_recall": float(np.mean(b >= IOU_HIT) * 100) if len(b) else float("nan"),
        "mean_best_iou": float(np.mean(b)) if len(b) else float("nan"),
        "identification_accuracy": float(np.mean(id_ok) * 100) if id_ok else float("nan"),
        "mean_identified_iou": float(np.mean(id_ious)) if id_ious else float("nan"),
        "false_finds": int(false_finds),
        "false_finds_per_frame": float(false_finds / max(1, len(frame_times))),
        "proposals_per_frame": float(np.mean(n_props)) if n_props else float("nan"),
        "median_frame_s": float(np.median(frame_times)) if frame_times else float("nan"),
        "median_proposals_s": float(np.median(t_prop)) if t_prop else float("nan"),
        "median_identify_s": float(np.median(t_ident)) if t_ident else float("nan"),
        "per_object_identification": {str(k): float(np.mean(v) * 100) for k, v in sorted(per_object.items())},
    }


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
