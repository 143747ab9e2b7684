"""The single-reference BOP query protocol: which frame is each object's reference and which
(scene, frame, instance) targets are its queries.

``refs.json`` maps each obj_id to the (scene_id, im_id) frame whose ground-truth pose plays the
annotation of its single reference; every other frame showing the object (above a visible fraction)
is a query. Shared by the batch predict harnesses (:mod:`sinref_app.bench`), the evaluation
(:mod:`sinref_app.metrics.evaluation`) and the overlap statistics.
"""

from __future__ import annotations

from collections.abc import Callable

from sinref_app.errors import DatasetError, InputError
from sinref_app.io.bop import BopDataset
from sinref_app.io.bop_reference import reference_from_bop
from sinref_app.io.reference import ReferenceRecord


def load_refs(dataset: BopDataset, path=None) -> dict[int, tuple[int, int]]:
    """refs.json -> {obj_id: (scene_id, im_id)}; default path ROOT/refs.json (empty if absent)."""
    from pathlib import Path

    from sinref_app.errors import DatasetError
    from sinref_app.io.bop import load_json

    p = Path(path) if path is not None else dataset.root / "refs.json"
    if path is None and not p.exists():
        return {}
    raw = load_json(p)
    if not isinstance(raw, dict):
        raise DatasetError(f"{p}: refs.json must map obj_id to {{\"scene_id\": S, \"im_id\": I}}")
    out = {}
    for k, v in raw.items():
        try:
            ids = (int(k), v["scene_id"], v["im_id"])
            if any(isinstance(x, bool) or not isinstance(x, int) or x < 0 for x in ids[1:]) or ids[0] < 1:
                raise ValueError("ids must be non-negative integers (obj_id >= 1)")
            out[ids[0]] = (ids[1], ids[2])
        except (KeyError, TypeError, ValueError) as e:
            raise DatasetError(f"{p}: entry {k!r} must be {{\"scene_id\": S, \"im_id\": I}}, got {v!r}") from e
    return out


def iter_targets(dataset: BopDataset, split: str, obj_ids: set[int], refs: dict[int, tuple[int, int]], min_visib: float):
    """(scene, im_id, gt_index, instance) for every evaluation target."""
    for sid in dataset.scene_ids(split):
        scene = dataset.scene(sid, split)
        for im_id in scene.image_ids():
            infos = scene.gt_info(im_id)
            for gi, inst in enumerate(scene.gt(im_id)):
                if inst.obj_id not in obj_ids or refs.get(inst.obj_id) == (sid, im_id):
                    continue
                if infos and gi < len(infos) and float(infos[gi].get("visib_fract", 1.0)) < min_visib:
                    continue
                yield scene, im_id, gi, inst


def build_references(dataset: BopDataset, refs: dict[int, tuple[int, int]], split: str) -> dict[int, ReferenceRecord]:
    out = {}
    for obj_id, (sid, im_id) in sorted(refs.items()):
        if obj_id not in dataset.models_info:
            raise DatasetError(f"refs.json names object {obj_id}, which models_info.json does not list")
        out[obj_id] = reference_from_bop(dataset, dataset.scene(sid, split), im_id, obj_id)
    return out


def limit_per_object_targets(targets: list, limit: int | None) -> list:
    """The first ``limit`` targets (scene, im_id, gt_index, instance) of each object, in order (None = all)."""
    if limit is None:
        return targets
    seen: dict[int, int] = {}
    kept = []
    for t in targets:
        n = seen.get(t[3].obj_id, 0)
        if n < limit:
            kept.append(t)
            seen[t[3].obj_id] = n + 1
    return kept


def add_reason(stats: dict, reason: str) -> None:
    """Count one failure under its (first 80 characters of) reason in ``stats["reasons"]``."""
    key = reason[:80]
    stats["reasons"][key] = stats["reasons"].get(key, 0) + 1


def for_each_target(
    targets: list,
    estimate_target: Callable[..., None],
    desc: str,
    progress: bool = True,
    cancelled: Callable[[], bool] = lambda: False,
    **counters: int,
) -> dict:
    """Call ``estimate_target(scene, im_id, instance, rgb, depth_m, intrinsics, mask, stats)`` for
    every target (scene, im_id, gt_index, instance), loading each frame once (targets come frame by
    frame) and showing progress. Bad input (:class:`InputError`, e.g. an unreadable mask or frame
    image) counts under ``stats["bad_input"]`` and its reason, and the run goes on; Ctrl-C or ``cancelled()`` stops early and keeps
    what was done. Returns the stats: ``targets``, ``bad_input``, the caller's ``counters``,
    ``reasons`` and ``target_keys``, the (scene_id, im_id, gt_index) of every target tried (a
    limited or cancelled run is scored on what it tried)."""
    from tqdm import tqdm

    stats = {"targets": len(targets), "bad_input": 0, **counters, "reasons": {}, "target_keys": []}
    frame: tuple[tuple[int, int], tuple] | None = None  # keep one frame in memory
    try:
        for scene, im_id, gi, inst in tqdm(targets, desc=desc, unit="query", disable=not progress):
            if cancelled():
                break
            stats["target_keys"].append((scene.scene_id, im_id, gi))
            try:
                # inside the try: one unreadable frame costs its own targets, not the whole run
                if frame is None or frame[0] != (scene.scene_id, im_id):
                    frame = ((scene.scene_id, im_id), (scene.load_rgb(im_id), scene.load_depth_m(im_id), scene.camera(im_id).intrinsics))
                rgb, depth, K = frame[1]
                estimate_target(scene, im_id, inst, rgb, depth, K, scene.load_mask_visib(im_id, gi), stats)
            except InputError as e:
                stats["bad_input"] += 1
                add_reason(stats, str(e))
    except KeyboardInterrupt:
        stats["cancelled"] = True
    return stats
