"""The one-to-one assignment settled by fit where look leaves it open.

:func:`sinref_app.perception.identify.identify` scores every (reference, proposal) pair by colour,
size and keypoints (``S``) and assigns them. Look alone confuses plain objects of one colour and
size (a white glue and a white egg box, two printed boxes). Here only the pairs it leaves *open*
are posed (never all pairs):

- every assigned pair (its pose is needed anyway: the find reuses it);
- its rivals: another reference whose similarity to the same proposal, or another proposal whose
  similarity to the same reference, is at least ``open_ratio`` of the assigned pair's, at most
  ``max_extra_poses`` of them per frame, the most similar first.

Each posed pair gets a fit (:func:`sinref_app.perception.fit.score_fit`); the assignment is solved
again on ``S ** (1 - w) * value ** w`` (pairs not posed count with ``prior_value``), a posed pair
whose fit is below ``min_value`` is ruled out (it is not that object: a false find is dropped
rather than reported), and newly assigned pairs that were not posed are posed in another round.
With ``refine`` (off by default: it cost identification on the tuning frames), a final pair the
fitted reference explains poorly gets the reference-guided mask (split or grown,
:func:`sinref_app.perception.fit.guided_mask`) when that fits better.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sinref_app.estimation.interface import PoseEstimate, PoseEstimator
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord
from sinref_app.perception.fit import Fit, RefPoints, guided_mask, score_fit
from sinref_app.perception.identify import Identification, assign
from sinref_app.perception.proposals import InstanceProposal, mask_iou


@dataclass(frozen=True)
class FitConfig:
    """Which pairs are posed and how the fit enters the assignment (shares in [0, 1])."""

    # chosen on 16 bench-preset frames no benchmark target is in (scenes 30-47, beyond the first 8
    # queries per object), every reference onboarded: look alone 68.8 % identified with 25 false
    # finds; 6 rivals, weight 0.4, min_value 0.08 with the guided masks 70.8 % with 13 (4 rivals /
    # weight 0.6: 66.7 % with 17; 2 rivals: 62.5 %); without the guided masks 75.0 % with 13;
    # min_value 0.03 77.1 % with 15 (kept)
    open_ratio: float = 0.5  # a rival at least this share of the assigned pair's similarity is open
    max_extra_poses: int = 6  # rival poses per frame beyond the assigned pairs
    rounds: int = 3  # assignment rounds (each poses the newly assigned pairs)
    weight: float = 0.4  # the fit's share (exponent) in the combined score
    prior_value: float = 0.3  # the fit a pair that was not posed counts with
    min_value: float = 0.03  # a posed pair explained less than this is not the object
    refine_below: float = 0.6  # a final pair explaining less of its proposal tries the guided mask
    refine_min_consistent: float = 0.7  # ... when the pose itself agrees with the depth this well
    # the reference-guided masks: off, they cost identification on the tuning frames (75.0 -> 70.8 %:
    # a right candidate recut into a worse mask twice, never a piece made whole there)
    refine: bool = False


@dataclass
class PairFit:
    """The pose and fit of one (reference, proposal) pair; ``mask`` the mask they were scored on."""

    estimate: PoseEstimate
    fit: Fit
    mask: np.ndarray


@dataclass
class FitOutcome:
    """Identifications (in ``names`` order), the combined scores, the posed pairs and the pose count."""

    identifications: list[Identification]
    combined: np.ndarray
    pairs: dict[tuple[int, int], PairFit] = field(default_factory=dict)
    n_poses: int = 0
    pose_s: float = 0.0


def open_pairs(S: np.ndarray, thr: np.ndarray, assigned: list[tuple[int, int]], open_ratio: float,
               done: set[tuple[int, int]], budget: int) -> list[tuple[int, int]]:
    """The rivals of the assigned pairs that look leaves open (see module docstring), most
    similar first, not already in ``done``, at most ``budget``."""
    out: dict[tuple[int, int], float] = {}
    for i, j in assigned:
        bar = open_ratio * S[i, j]
        for i2 in range(S.shape[0]):  # another object for this proposal
            if i2 != i and S[i2, j] >= max(thr[j], bar):
                out[(i2, j)] = max(out.get((i2, j), 0.0), float(S[i2, j]))
        for j2 in range(S.shape[1]):  # another proposal for this object
            if j2 != j and S[i, j2] >= max(thr[j2], bar):
                out[(i, j2)] = max(out.get((i, j2), 0.0), float(S[i, j2]))
    ranked = sorted((k for k in out if k not in done), key=lambda k: -out[k])
    return ranked[: max(0, budget)]


def identify_by_fit(names: list[str], refs: list[ReferenceRecord], S: np.ndarray, thr: np.ndarray,
                    atoms: list[frozenset], proposals: list[InstanceProposal], rgb: np.ndarray, depth_m: np.ndarray,
                    K: CameraIntrinsics, estimator: PoseEstimator, cfg: FitConfig | None = None,
                    points: RefPoints | None = None, cancel: Callable[[], bool] | None = None) -> FitOutcome:
    """Assign references to proposals using the fit of the open pairs (see module docstring)."""
    import time

    from sinref_app.errors import InputError

    cfg = cfg or FitConfig()
    points = points or RefPoints()
    cancel = cancel or (lambda: False)
    pairs: dict[tuple[int, int], PairFit] = {}
    t_pose = [0.0, 0]  # seconds, poses

    def pose(i: int, j: int, mask: np.ndarray) -> PairFit:
        t_pose[1] += 1
        t0 = time.perf_counter()
        try:
            est = estimator.estimate(refs[i], rgb, depth_m, K, mask)
        except InputError as e:  # a proposal without enough depth for this reference
            est = PoseEstimate.none(str(e))
        t_pose[0] += time.perf_counter() - t0
        fit = score_fit(refs[i], est.T_obj2cam if est.ok else None, rgb, depth_m, K, mask, points)
        return PairFit(est, fit, mask)

    def combined() -> np.ndarray:
        V = np.full(S.shape, cfg.prior_value)
        for (i, j), pf in pairs.items():
            V[i, j] = pf.fit.value
        C = np.where(S >= thr[None, :], S ** (1 - cfg.weight) * V ** cfg.weight, 0.0)
        for (i, j), pf in pairs.items():
            if pf.fit.value < cfg.min_value:
                C[i, j] = 0.0
        return C

    eps = np.full(S.shape[1], 1e-9)
    ids = assign(names, S, thr, atoms)
    extra = 0
    for _ in range(cfg.rounds):
        assigned = [(names.index(d.name), d.proposal) for d in ids if d.proposal is not None]
        todo = [p for p in assigned if p not in pairs]
        rivals = open_pairs(S, thr, assigned, cfg.open_ratio, set(pairs) | set(todo), cfg.max_extra_poses - extra)
        if not todo and not rivals:
            break
        for i, j in todo + rivals:
            if cancel():
                break
            pairs[(i, j)] = pose(i, j, proposals[j].mask)
        extra += len(rivals)
        ids = assign(names, combined(), eps, atoms)
    C = combined()
    # pairs assigned in the last round but never posed keep no fit; the caller poses them
    ids = [_why(d, S, thr, names) for d in ids]
    if cfg.refine:
        _refine(ids, names, refs, pairs, proposals, rgb, depth_m, K, cfg, pose, points)
    return FitOutcome(ids, C, pairs, int(t_pose[1]), t_pose[0])


def _why(d: Identification, S: np.ndarray, thr: np.ndarray, names: list[str]) -> Identification:
    """The operator's reason for a reference the fit left without a proposal."""
    if d.proposal is not None:
        return d
    i = names.index(d.name)
    if S.shape[1] == 0:
        return Identification(d.name, None, 0.0, "not in view (no object candidate in the frame)")
    j = int(np.argmax(S[i]))
    if S[i, j] < thr[j]:
        return Identification(d.name, None, float(S[i, j]), f"not in view (best match {S[i, j]:.2f} < {thr[j]:.2f})")
    return Identification(d.name, None, float(S[i, j]), "not in view (the candidates that look like it are explained better "
                                                         "by another object or not at all once posed)")


def _refine(ids: list[Identification], names: list[str], refs: list[ReferenceRecord], pairs: dict, proposals: list,
            rgb, depth_m, K, cfg: FitConfig, pose, points: RefPoints) -> None:
    """Give a poorly explained final pair its reference-guided mask when that fits better (the
    pose is estimated again on it); pixels of another found object's proposal are never taken.

    "Better" is judged on the union of both masks, so that a smaller mask does not win merely by
    being easier to explain."""
    found = [(names.index(d.name), d.proposal) for d in ids if d.proposal is not None]
    union = np.zeros(np.asarray(depth_m).shape, bool)
    for p in proposals:
        union |= p.mask
    for i, j in found:
        pf = pairs.get((i, j))
        if pf is None or not pf.estimate.ok or pf.fit.explained >= cfg.refine_below or pf.fit.consistent < cfg.refine_min_consistent:
            continue
        others = np.zeros_like(union)
        for i2, j2 in found:
            if (i2, j2) != (i, j):
                others |= proposals[j2].mask
        g = guided_mask(pf.fit, proposals[j].mask, depth_m, union)
        if g is None:
            continue
        g &= ~others
        if g.sum() < 0.2 * proposals[j].mask.sum() or mask_iou(g, proposals[j].mask) > 0.85:
            continue
        new = pose(i, j, g)
        if not new.estimate.ok:
            continue
        both = g | proposals[j].mask
        v_new = score_fit(refs[i], new.estimate.T_obj2cam, rgb, depth_m, K, both, points).value
        v_old = score_fit(refs[i], pf.estimate.T_obj2cam, rgb, depth_m, K, both, points).value
        if v_new > v_old:
            pairs[(i, j)] = new
