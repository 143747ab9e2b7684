"""What a second reference view per object would change (``sinref bench second-view``).

The foundation protocol gives each object ONE reference frame. Here each object also gets a
second one: the clean frame (``visib_fract`` >= 0.85, at least 1,500 mask pixels with depth) whose
visible surface overlaps the first reference's least, i.e. the view that shows what the first never
saw. Its ground-truth pose plays the annotation, so both views share the object frame as
:mod:`sinref_app.estimation.multi_reference` requires, and it leaves the query set. Every other
query is estimated against each view, and three protocols are scored on the same queries:

- ``one view``: the first reference alone (the foundation protocol);
- ``best of two``: both views, the better-ranked pose;
- ``on demand``: the second view only where the first pose ranks below ``second_below``; its time
  is the sum of the estimates it ran (the estimator is deterministic, so this is exactly what
  :func:`sinref_app.estimation.multi_reference.estimate_with_references` returns and costs).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from sinref_app.estimation.interface import PoseEstimate, PoseEstimator
from sinref_app.estimation.multi_reference import DEFAULT_SECOND_BELOW, estimate_rank, pick_reference
from sinref_app.bench.predict import add_reason, build_references, for_each_target, limit_per_object_targets
from sinref_app.io.bop import BopDataset
from sinref_app.io.results_csv import PoseResult
from sinref_app.io.bop_protocol import iter_targets

PROTOCOLS = ("one view", "best of two", "on demand")
MIN_VISIB_FRACT = 0.85
MIN_DEPTH_PX = 1500


@dataclass(frozen=True)
class SecondView:
    """The frame chosen as an object's second reference and its overlap with the first."""

    scene_id: int
    im_id: int
    gt_index: int
    overlap: float

    @property
    def frame(self) -> tuple[int, int]:
        return self.scene_id, self.im_id


def choose_second_views(dataset: BopDataset, refs: dict[int, tuple[int, int]], overlaps: dict[tuple[int, int, int], float],
                        split: str = "test", min_visib_fract: float = MIN_VISIB_FRACT,
                        min_depth_px: int = MIN_DEPTH_PX) -> dict[int, SecondView]:
    """{obj_id: second view}: per object the clean query frame with the least overlap with its
    first reference (``overlaps`` from :func:`sinref_app.metrics.overlap.reference_overlaps`;
    ties go to the earlier frame). Objects without a clean frame get none."""
    best: dict[int, SecondView] = {}
    for scene, im_id, gi, inst in iter_targets(dataset, split, set(refs), refs, 0.0):
        key = (scene.scene_id, im_id, gi)
        if key not in overlaps:
            continue
        infos = scene.gt_info(im_id)
        visib = float(infos[gi].get("visib_fract", 0.0)) if infos and gi < len(infos) else 0.0
        if visib < min_visib_fract:
            continue
        ov = overlaps[key]
        if inst.obj_id in best and ov >= best[inst.obj_id].overlap:
            continue
        mask = scene.load_mask_visib(im_id, gi)
        if int(((scene.load_depth_m(im_id) > 0) & mask).sum()) < min_depth_px:  # e.g. too close for the depth camera
            continue
        best[inst.obj_id] = SecondView(scene.scene_id, im_id, gi, ov)
    return dict(sorted(best.items()))


def predict_second_view(
    dataset: BopDataset,
    estimator: PoseEstimator,
    refs: dict[int, tuple[int, int]],
    second_refs: dict[int, tuple[int, int]],
    split: str = "test",
    min_visib: float = 0.1,
    limit_per_object: int | None = None,
    second_below: float = DEFAULT_SECOND_BELOW,
    progress: bool = True,
    cancelled: Callable[[], bool] = lambda: False,
) -> tuple[dict[str, list[PoseResult]], dict]:
    """({protocol: results}, stats) over every target except both reference frames; stats as
    :func:`sinref_app.bench.predict.for_each_target` returns them, plus ``second_view_runs``,
    how often the second view ran."""
    first = build_references(dataset, refs, split)
    second = build_references(dataset, second_refs, split)
    targets = limit_per_object_targets([t for t in iter_targets(dataset, split, set(refs), refs, min_visib)
                                        if second_refs.get(t[3].obj_id) != (t[0].scene_id, t[1])], limit_per_object)
    results: dict[str, list[PoseResult]] = {p: [] for p in PROTOCOLS}

    def estimate_target(scene, im_id, inst, rgb, depth, K, mask, stats):
        runs: list[tuple[PoseEstimate, float]] = []
        for reference in [first[inst.obj_id]] + ([second[inst.obj_id]] if inst.obj_id in second else []):
            t0 = time.perf_counter()
            est = estimator.estimate(reference, rgb, depth, K, mask)
            runs.append((est, time.perf_counter() - t0))
        ranks = [estimate_rank(e) for e, _ in runs]
        both, _ = pick_reference(ranks)
        demand, consulted = pick_reference(ranks, second_below)
        stats["second_view_runs"] += int(consulted > 1)
        for protocol, k, seconds in (("one view", 0, runs[0][1]),
                                     ("best of two", both, sum(s for _, s in runs)),
                                     ("on demand", demand, sum(s for _, s in runs[:consulted]))):
            est = runs[k][0]
            if est.ok:
                results[protocol].append(PoseResult(scene.scene_id, im_id, inst.obj_id, float(est.score), est.T_obj2cam, seconds))
            else:
                add_reason(stats, f"{protocol}: {est.reason}")

    stats = for_each_target(targets, estimate_target, f"second-view [{estimator.name}]", progress, cancelled, second_view_runs=0)
    return results, stats
