"""Run an estimator over a BOP dataset with the single-reference protocol.

``refs`` maps each obj_id to the (scene_id, im_id) frame used as its single reference (its GT
pose plays the annotation); every other frame showing the object is a query, using the GT
visible mask (``masks="gt"``; ``auto`` finds the masks without ground truth). Progress is shown with tqdm; Ctrl-C stops early and keeps the
results so far.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from sinref_app.errors import DatasetError, InputError
from sinref_app.estimation.interface import PoseEstimator
from sinref_app.io.bop import BopDataset
from sinref_app.io.bop_reference import reference_from_bop
from sinref_app.io.reference import ReferenceRecord
from sinref_app.io.results_csv import PoseResult
from sinref_app.io.bop_protocol import iter_targets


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


def predict_dataset(
    dataset: BopDataset,
    estimator: PoseEstimator,
    refs: dict[int, tuple[int, int]],
    split: str = "test",
    masks: str = "gt",
    min_visib: float = 0.1,
    limit_per_object: int | None = None,
    progress: bool = True,
    cancelled: Callable[[], bool] = lambda: False,
    references: dict[int, ReferenceRecord] | None = None,
) -> tuple[list[PoseResult], dict]:
    """Estimate every target; returns (results, stats) where stats counts failures by reason
    (see :func:`for_each_target`; plus ``estimated`` and ``no_estimate``).

    ``references``: records already built by :func:`build_references` (a benchmark running several
    estimators builds them once).
    ``masks``: ``gt`` (BOP mask_visib), ``auto`` (proposals + identification against every
    reference, :mod:`sinref_app.perception`, no ground truth) or ``cnos:FILE`` (CNOS-style
    detection JSON); see :mod:`sinref_app.perception.mask_source`. A target whose object is not
    found counts under ``no_estimate`` with the reason.
    """
    from sinref_app.perception.mask_source import make_mask_source

    if references is None:
        references = build_references(dataset, refs, split)
    mask_source = make_mask_source(masks, references)  # before the loop: a bad name or file fails at once
    targets = limit_per_object_targets(list(iter_targets(dataset, split, set(references), refs, min_visib)), limit_per_object)
    results: list[PoseResult] = []

    def estimate_target(scene, im_id, inst, rgb, depth, K, mask, stats):
        if masks != "gt":
            mask, why = mask_source(scene, im_id, inst.obj_id, rgb, depth, K, mask)
            if mask is None:
                stats["no_estimate"] += 1
                add_reason(stats, why)
                return
        t0 = time.perf_counter()
        est = estimator.estimate(references[inst.obj_id], rgb, depth, K, mask)
        dt = time.perf_counter() - t0
        if not est.ok:
            stats["no_estimate"] += 1
            add_reason(stats, est.reason)
            return
        stats["estimated"] += 1
        results.append(PoseResult(scene.scene_id, im_id, inst.obj_id, float(est.score), np.asarray(est.T_obj2cam), dt))

    stats = for_each_target(targets, estimate_target, f"predict [{estimator.name}]", progress, cancelled, estimated=0, no_estimate=0)
    return results, stats
