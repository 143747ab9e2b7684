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

from sinref_app.estimation.interface import PoseEstimator
from sinref_app.io.bop import BopDataset
from sinref_app.io.reference import ReferenceRecord
from sinref_app.io.results_csv import PoseResult
# the protocol's loop helpers live in io.bop_protocol (the verifier's data generation in the model layer uses them too)
from sinref_app.io.bop_protocol import (  # noqa: F401 - re-exported for the harnesses and tests
    add_reason, build_references, for_each_target, iter_targets, limit_per_object_targets,
)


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
