"""``geometric-verified``: the geometric estimator with its candidates re-ranked by the learned
verifier (:mod:`sinref_app.model.verifier`).

The geometric estimator runs as usual; its refined candidates (``details["candidates"]``, with
candidate 0 replaced by the pose it returns, :func:`~sinref_app.model.verifier_data.geometric_candidates`)
are scored by the verifier, and :func:`~sinref_app.model.verifier.rank_candidates` picks one with
the checkpoint's rule (``rank_weight``, ``margin``, chosen on held-out training objects). Picking
candidate 0 returns the geometric answer unchanged. ``details["geometric"]`` keeps the geometric
answer (pose, score, seconds) so that one run measures both (``sinref verifier bench``).

The default checkpoint is ``assets/weights/verifier`` (shipped; trained only on pybullet_data and
procedurally textured objects, none of the benchmark's).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sinref_app.estimation.interface import PoseEstimate
from sinref_app.model.verifier import load_verifier, predict, rank_candidates
from sinref_app.model.verifier_data import geometric_candidates
from sinref_app.model.verifier_features import RANK_SCALAR, candidate_features, reference_points


def default_verifier_path() -> Path:
    """The shipped checkpoint folder (``sinref_app.assets`` package data, right in a checkout and a wheel)."""
    from sinref_app.assets import asset_path

    return Path(asset_path("weights", "verifier"))


class VerifiedGeometricEstimator:
    """Geometric estimator + learned verifier over its candidates."""

    name = "geometric-verified"

    def __init__(self, weights: str | Path | None = None, geometric=None, threads: int | None = 1) -> None:
        import torch

        from sinref_app.estimation.geometric import GeometricEstimator

        if threads is not None:
            torch.set_num_threads(threads)
        self.weights = Path(weights) if weights else default_verifier_path()
        self.net = load_verifier(self.weights)
        self.geometric = geometric or GeometricEstimator()
        self._ref_points: dict[int, tuple[object, object]] = {}

    def _reference_points(self, reference):
        hit = self._ref_points.get(id(reference))
        if hit is not None and hit[0] is reference:
            return hit[1]
        pts = reference_points(reference)
        if len(self._ref_points) > 64:
            self._ref_points.clear()
        self._ref_points[id(reference)] = (reference, pts)
        return pts

    def estimate(self, reference, query_rgb, query_depth_m, intrinsics, query_mask) -> PoseEstimate:
        t0 = time.perf_counter()
        est = self.geometric.estimate(reference, query_rgb, query_depth_m, intrinsics, query_mask)
        t_geo = time.perf_counter() - t0
        if not est.ok:
            return est
        cands = geometric_candidates(est)
        geo = {"T_obj2cam": np.asarray(est.T_obj2cam), "score": float(est.score), "seconds": t_geo}
        if len(cands) < 2:
            return PoseEstimate(est.T_obj2cam, est.score, {**est.timings, "verifier_s": 0.0}, "",
                                {**est.details, "geometric": geo, "verifier": {"chosen": 0, "candidates": len(cands)}})
        imgs, scalars = candidate_features(self._reference_points(reference), cands, query_rgb, query_depth_m,
                                           intrinsics, query_mask)
        logits, err = predict(self.net, imgs, scalars)
        k = rank_candidates(logits, scalars[:, RANK_SCALAR], self.net.cfg.rank_weight, self.net.cfg.margin)
        timings = {**est.timings, "verifier_s": time.perf_counter() - t0 - t_geo, "total_s": time.perf_counter() - t0}
        info = {"chosen": k, "candidates": len(cands), "p_within": float(1 / (1 + np.exp(-logits[k]))),
                "err_d": float(err[k]), "logit_geometric": float(logits[0])}
        details = {**est.details, "geometric": geo, "verifier": info}
        if k == 0:
            return PoseEstimate(est.T_obj2cam, est.score, timings, "", details)
        c = cands[k]
        return PoseEstimate(np.asarray(c["T_obj2cam"]), float(c["score"].score), timings, "", details)
