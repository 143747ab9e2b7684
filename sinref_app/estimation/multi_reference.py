"""More than one reference view of the same object: estimate against each, keep the best-ranked pose.

The product's protocol is ONE annotated reference per object. This module answers what a second
view would change (``sinref bench second-view``) and is what a multi-view onboarding would call.
Every reference of an object must be annotated in the same object frame (the same box axes and
centre), otherwise their poses are not comparable.

A pose is ranked as the geometric estimator ranks its candidates (:attr:`PoseScore.rank`: fit
score x view prior, lifted by agreeing texture matches, with the unseen-pose floor); estimators
that do not report a :class:`PoseScore` are ranked by their score. With ``second_below`` the further
references are consulted only when the first one's pose ranks below it (a confident first pose
costs one estimate).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from sinref_app.estimation.interface import PoseEstimate, PoseEstimator
from sinref_app.estimation.scoring import PoseScore
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord

# On demand, the second view runs where the first pose ranks below this. Chosen on fresh sets
# (bench preset, seeds 9 and 10, every query; never the bench seed), second view = the clean frame
# overlapping the first least: one view 69.3 / 68.3 % ADD(-S)-0.1d; 0.1 71.8 / 70.2 % (second view
# for 9-11 % of the queries); 0.15 73.3 / 73.7 % (28-31 %); 0.2 74.1 / 76.2 % (47 %); always 75.0 / 77.5 %.
# 0.15 is the largest that kept the median time per query near the single view's 0.3 s limit.
DEFAULT_SECOND_BELOW = 0.15


def estimate_rank(estimate: PoseEstimate) -> float:
    """What estimates from different reference views are compared by: the geometric rank where the
    estimator reports its :class:`PoseScore` (``details["score"]``), else the score; -inf for "no estimate"."""
    if not estimate.ok:
        return float("-inf")
    fields = estimate.details.get("score")  # PoseEstimate.details is always a dict
    if isinstance(fields, dict):
        try:
            return float(PoseScore(**fields).rank)
        except TypeError:  # another estimator's score dict (e.g. the hybrid's learned details)
            pass
    return float(estimate.score)


def consults_further(first_rank: float, second_below: float | None) -> bool:
    """Whether the further references are consulted after the first one's pose ranked
    ``first_rank`` (the on-demand rule; ``second_below`` None = always)."""
    return second_below is None or not first_rank >= second_below  # a NaN rank consults too


def pick_reference(ranks: Sequence[float], second_below: float | None = None) -> tuple[int, int]:
    """(index of the chosen estimate, number of references consulted) for the ranks of the
    estimates against references 0, 1, ... in order. ``second_below``: only the first is consulted
    if its rank is at least this (None = all are). Ties go to the earlier reference."""
    if not len(ranks):
        raise ValueError("no estimates to pick from")
    n = len(ranks) if consults_further(ranks[0], second_below) else 1
    best = max(range(n), key=lambda i: (ranks[i], -i))
    return best, n


def estimate_with_references(
    estimator: PoseEstimator,
    references: Sequence[ReferenceRecord],
    query_rgb: np.ndarray,
    query_depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    query_mask: np.ndarray,
    second_below: float | None = None,
) -> PoseEstimate:
    """The best-ranked estimate of the query against ``references`` (views of one object, one
    object frame), see :func:`pick_reference`. ``details["reference_index"]`` says which view
    won, ``details["references_consulted"]`` how many were run; ``timings["total_s"]`` is their sum.
    Raises :class:`sinref_app.errors.InputError` for bad query input, as every estimator does."""
    if not references:
        raise ValueError("estimate_with_references needs at least one reference")
    estimates: list[PoseEstimate] = []
    ranks: list[float] = []
    total = 0.0
    for k, reference in enumerate(references):
        if k == 1 and not consults_further(ranks[0], second_below):
            break
        t0 = time.perf_counter()
        est = estimator.estimate(reference, query_rgb, query_depth_m, intrinsics, query_mask)
        total += time.perf_counter() - t0
        estimates.append(est)
        ranks.append(estimate_rank(est))
    best, consulted = pick_reference(ranks, second_below)
    chosen = estimates[best]
    timings = dict(chosen.timings, total_s=total)
    if not chosen.ok:
        reasons = "; ".join(f"reference {i}: {e.reason}" for i, e in enumerate(estimates))
        return PoseEstimate.none(reasons, timings)
    details = dict(chosen.details, reference_index=best, references_consulted=consulted)
    return PoseEstimate(chosen.T_obj2cam, chosen.score, timings, "", details)
