"""The geometric single-reference estimator: :class:`GeometricBackend` in the SinRef loop.

All distances scale with the object size ``d`` (the annotated box diagonal, metres), and the
result is deterministic for a given input (seeded RNG, no multi-threaded RANSAC).
"""

from __future__ import annotations

import time
from collections import OrderedDict

import numpy as np

from sinref_app.estimation.geometric.backend import GeometricBackend
from sinref_app.estimation.geometric.config import REFINE_KEEP_MARGIN, GeometricConfig
from sinref_app.estimation.geometric.records import candidate_records
from sinref_app.estimation.geometric.state import QueryState
from sinref_app.estimation.interface import PoseEstimate, validate_query
from sinref_app.estimation.loop import CloudView, masked_query_view, run_sinref_loop
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord


class GeometricEstimator:
    """Single-reference pose estimator from geometry + colour (no learning, no weights)."""

    name = "geometric"

    def __init__(self, config: GeometricConfig | None = None, cache_size: int = 32, name: str | None = None) -> None:
        self.config = config or GeometricConfig()
        if name:
            self.name = name  # a configuration benchmarked under its own name (an ablation)
        self._cache: OrderedDict[int, tuple[ReferenceRecord, GeometricBackend, CloudView]] = OrderedDict()
        self._cache_size = cache_size

    def _backend(self, reference: ReferenceRecord) -> tuple[GeometricBackend, CloudView]:
        """One backend per reference record, kept in a small LRU so repeated queries reuse its features."""
        key = id(reference)
        hit = self._cache.get(key)
        if hit is not None and hit[0] is reference:
            self._cache.move_to_end(key)
            return hit[1], hit[2]
        pts, cols = reference.cloud_obj(min_points=1, erode_px=self.config.erode_px)
        view = CloudView(pts, cols, np.zeros((len(pts), 2), np.int64))
        backend = GeometricBackend(self.config, reference)
        self._cache[key] = (reference, backend, view)
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return backend, view

    def prepare_reference(self, reference: ReferenceRecord) -> None:
        """Prepare ``reference``'s side now (features, keypoints, downsampled cloud, normals, ...):
        read from the record's precomputed data, or computed and put there, so that
        :func:`sinref_app.io.reference.save_reference` stores it with the record (call it at
        onboarding, before saving; a record without it is prepared on its first query instead)."""
        backend, view = self._backend(reference)
        backend.prepare_reference(view)

    def query_view(self, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray) -> CloudView:
        """The query as the loop sees it: the eroded mask's points (camera frame, metres, NaN depth
        read as missing) with their colours, plus the images the scorer checks against."""
        return masked_query_view(rgb, depth_m, intrinsics, mask, self.config.erode_px)

    def estimate(
        self,
        reference: ReferenceRecord,
        query_rgb: np.ndarray,
        query_depth_m: np.ndarray,
        intrinsics: CameraIntrinsics,
        query_mask: np.ndarray,
    ) -> PoseEstimate:
        """The pose of ``reference``'s object in the query (T_obj2cam, metres); ``details`` holds
        ``score`` (the chosen pose's :class:`PoseScore` as a dict), ``hypotheses`` (the best 8
        (seed name, rank)) and ``candidates`` (:func:`candidate_records`)."""
        t_start = time.perf_counter()
        validate_query(query_rgb, query_depth_m, intrinsics, query_mask)
        query_view = self.query_view(query_rgb, query_depth_m, intrinsics, query_mask)
        if len(query_view.points) < self.config.min_query_points:
            return PoseEstimate.none(f"query mask has only {len(query_view.points)} points with valid depth "
                                     f"(need {self.config.min_query_points})")
        backend, ref_view = self._backend(reference)
        result = run_sinref_loop(backend, ref_view, query_view, self.config.iterations)
        q_state: QueryState | None = result.query_state
        timings = {f"{k}_s": v for k, v in result.timings.items()}
        if q_state is not None:
            timings.update({f"{k}_s": v for k, v in q_state.timings.items()})
        if q_state is None or (result.T_obj2cam is None and q_state.best is None):
            timings["total_s"] = time.perf_counter() - t_start
            return PoseEstimate.none(result.reason or "no pose found", timings)
        best = q_state.best_score
        if result.T_obj2cam is None:
            # the global alignment found a pose but the refinement had nothing to pull on (a pose
            # that turns the reference's seen side away leaves no query point near a reference
            # point): the hypothesis stands as it was chosen
            T, final = q_state.best, best
        else:
            T = result.T_obj2cam
            t_score = time.perf_counter()
            final = backend.score(backend.prepare_reference(ref_view), q_state, T)
            timings["final_score_s"] = time.perf_counter() - t_score
            if best is not None and (best.score > final.score + REFINE_KEEP_MARGIN or best.rank > final.rank + REFINE_KEEP_MARGIN):
                # the WSVD refinement made the fit (or, for a pose nothing contradicts, its rank)
                # worse: too little overlap; keep the global alignment's (ICP-refined) hypothesis
                T, final = q_state.best, best
        timings["total_s"] = time.perf_counter() - t_start
        if final.score < self.config.min_score:
            return PoseEstimate.none(f"best pose scores {final.score:.2f} < min_score {self.config.min_score:.2f}", timings)
        return PoseEstimate(T, final.score, timings, "", {
            "score": final.as_dict(), "hypotheses": q_state.hypotheses[:8],
            "candidates": candidate_records(q_state.candidates, self.config.max_candidates)})
