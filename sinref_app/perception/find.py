"""Find every onboarded object in one RGB-D frame: proposals -> identification -> poses.

:func:`find_objects` is the one entry point every flow uses (grasp-all, the app's live view, the
demo). It never looks at ground truth: masks come from :func:`propose_instances`, identities from
:func:`identify` against the reference records, poses from the given estimator on those masks.

Frames: every pose is ``T_obj2cam`` of the query camera (metres), as the estimator returns it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace

import numpy as np

from sinref_app.estimation.interface import PoseEstimate, PoseEstimator
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord
from sinref_app.perception.fit import RefPoints
from sinref_app.perception.fit_assign import FitConfig
from sinref_app.perception.identify import IdentifyConfig, ReferenceSignature, identify, reference_signature
from sinref_app.perception.proposals import InstanceProposal, ProposalConfig, propose_instances

#: progress(stage message, fraction done in [0, 1])
Progress = Callable[[str, float], None]


@dataclass
class FoundObject:
    """One onboarded object's answer in a frame.

    ``mask``: bool (H, W) of its proposal, None when not in view; ``identity_score``: the
    identification similarity in [0, 1]; ``estimate``: the pose, None when not in view, not
    estimated (cancelled) or unsolvable (then ``estimate.ok`` is False and ``reason`` says why);
    ``reason``: empty when a pose was found, else a sentence for the operator.
    """

    name: str
    mask: np.ndarray | None
    identity_score: float
    estimate: PoseEstimate | None
    reason: str = ""
    proposal_index: int | None = None

    @property
    def ok(self) -> bool:
        return self.estimate is not None and self.estimate.ok


@dataclass
class FindResult:
    """``objects`` in the order of the references given; ``proposals`` every candidate of the
    frame; ``similarity`` (n_refs, n_proposals); ``timings`` seconds per stage (``proposals``,
    ``identify``, ``poses``, ``total``); ``cancelled`` when ``cancel()`` stopped it early."""

    objects: list[FoundObject]
    proposals: list[InstanceProposal]
    similarity: np.ndarray
    timings: dict[str, float] = field(default_factory=dict)
    cancelled: bool = False
    #: estimator calls made (identification by fit poses the open pairs; the final pairs' poses are those)
    n_poses: int = 0

    def by_name(self) -> dict[str, FoundObject]:
        return {o.name: o for o in self.objects}


class SignatureCache:
    """Reference signatures computed once per record object (a live view calls find every frame)."""

    def __init__(self) -> None:
        self._cache: dict[int, tuple[ReferenceRecord, ReferenceSignature]] = {}

    def get(self, ref: ReferenceRecord) -> ReferenceSignature:
        hit = self._cache.get(id(ref))
        if hit is not None and hit[0] is ref:
            return hit[1]
        sig = reference_signature(ref)
        self._cache[id(ref)] = (ref, sig)
        return sig


_DEFAULT_CACHE = SignatureCache()
_POINTS = RefPoints()  # the references' posed-fit points, once per record object


def proposal_config_for(references: dict, base: ProposalConfig | None = None) -> ProposalConfig:
    """``base`` (default :class:`ProposalConfig`) with its size-dependent fields that are None filled
    from the onboarded boxes (metres, diagonals): a component larger than 1.2x the largest object is
    worth splitting by colour, and overlapping candidates go up to 1.1x its size (identification
    picks among them)."""
    pcfg = base or ProposalConfig()
    if not references:
        return pcfg
    largest = max(float(np.linalg.norm(r.box_size_m)) for r in references.values())
    if pcfg.colour_split_above_m is None:
        pcfg = replace(pcfg, colour_split_above_m=1.2 * largest)
    if pcfg.alternatives_max_m is None:
        pcfg = replace(pcfg, alternatives_max_m=1.1 * largest)
    return pcfg


def find_objects(
    references: Mapping[str, ReferenceRecord],
    rgb: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: CameraIntrinsics,
    estimator: PoseEstimator | None,
    *,
    progress: Progress | None = None,
    cancel: Callable[[], bool] | None = None,
    proposal_config: ProposalConfig | None = None,
    identify_config: IdentifyConfig | None = None,
    signatures: SignatureCache | None = None,
    identify_by_fit: bool = True,
    fit_config: FitConfig | None = None,
    keypoint_candidates: bool = True,
) -> FindResult:
    """Find each referenced object in the frame (see module docstring).

    ``estimator`` None skips the poses (identification only). Bad input (images that do not fit
    the intrinsics, depth without a valid pixel) raises a typed :class:`sinref_app.errors.InputError`.
    ``cancel()`` is checked between stages and between objects; a cancelled run returns what it
    has, the objects it did not reach with reason "cancelled".

    ``identify_by_fit`` (with an estimator): the pairs colour, size and keypoints leave open are
    posed and the assignment uses how well each posed reference explains its proposal
    (:mod:`sinref_app.perception.fit_assign`); a found object's pose is its fit's pose, so only
    proposals identified as some onboarded object (and their open rivals) are posed, and a mask
    may be the reference-guided one (split or grown from its proposal). False: look only.
    ``timings["poses"]`` holds every estimator call, ``timings["identify"]`` the rest.
    ``keypoint_candidates``: add a candidate around each reference's keypoint matches
    (:mod:`sinref_app.perception.keypoint_regions`: a textured part in clutter that depth and
    colour do not cut out).
    """

    cancel = cancel or (lambda: False)
    report = progress or (lambda msg, frac: None)
    cache = signatures or _DEFAULT_CACHE
    names = list(references)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    pcfg = proposal_config_for(references, proposal_config)
    report("proposals", 0.0)
    proposals = propose_instances(rgb, depth_m, intrinsics, config=pcfg)
    if keypoint_candidates and names:
        from sinref_app.perception.keypoint_regions import keypoint_regions

        proposals = proposals + keypoint_regions([references[n] for n in names], [cache.get(references[n]) for n in names],
                                                 rgb, depth_m, intrinsics, proposals)
    timings["proposals"] = time.perf_counter() - t0
    if cancel():
        return _cancelled(names, proposals, timings, t0)

    report("identify", 0.2)
    t1 = time.perf_counter()
    sigs = [cache.get(references[n]) for n in names]
    ids, S = identify(sigs, proposals, rgb, identify_config)
    fitted: dict[int, tuple[PoseEstimate, np.ndarray]] = {}  # reference index -> (the fit's pose, its mask)
    t_fit_poses, n_poses = 0.0, 0
    if identify_by_fit and estimator is not None and proposals and names:
        # settle what look leaves open by posing those pairs; the poses of the final pairs are kept
        from sinref_app.perception.fit_assign import identify_by_fit as settle

        icfg = identify_config or IdentifyConfig()
        thr = np.array([icfg.min_similarity_piece if p.piece else icfg.min_similarity for p in proposals])
        atoms = [p.atoms or frozenset([("own", j)]) for j, p in enumerate(proposals)]
        report("identify by fit", 0.3)
        # the caller's keys (unique), not the records' own names
        out = settle(names, [references[n] for n in names], S, thr, atoms, proposals, rgb, depth_m,
                     intrinsics, estimator, fit_config, _POINTS, cancel)
        ids = out.identifications
        for k, ident in enumerate(ids):
            pf = out.pairs.get((k, ident.proposal)) if ident.proposal is not None else None
            if pf is not None:
                fitted[k] = (pf.estimate, pf.mask)
        t_fit_poses, n_poses = out.pose_s, out.n_poses
    ids = [replace(i, name=n) for i, n in zip(ids, names)]  # the caller's keys, not the records' own names
    timings["identify"] = time.perf_counter() - t1 - t_fit_poses

    t2 = time.perf_counter()
    objects: list[FoundObject] = []
    cancelled = False
    for k, ident in enumerate(ids):
        if ident.proposal is None:
            objects.append(FoundObject(ident.name, None, ident.similarity, None, ident.reason))
            continue
        mask = fitted[k][1] if k in fitted else proposals[ident.proposal].mask
        if k in fitted:  # posed while identifying: the same estimator on the same mask
            est = fitted[k][0]
            objects.append(FoundObject(ident.name, mask, ident.similarity, est, "" if est.ok else est.reason, ident.proposal))
            continue
        if cancelled or cancel():
            cancelled = True
            objects.append(FoundObject(ident.name, mask, ident.similarity, None, "cancelled", ident.proposal))
            continue
        report(f"pose {ident.name}", 0.3 + 0.7 * k / max(1, len(ids)))
        if estimator is None:
            objects.append(FoundObject(ident.name, mask, ident.similarity, None, "identified (no pose asked for)", ident.proposal))
            continue
        n_poses += 1
        est = estimator.estimate(references[ident.name], rgb, depth_m, intrinsics, mask)
        objects.append(FoundObject(ident.name, mask, ident.similarity, est, "" if est.ok else est.reason, ident.proposal))
    timings["poses"] = time.perf_counter() - t2 + t_fit_poses
    timings["total"] = time.perf_counter() - t0
    report("done", 1.0)
    return FindResult(objects, proposals, S, timings, cancelled, n_poses)


def _cancelled(names: list[str], proposals: list[InstanceProposal], timings: dict[str, float], t0: float) -> FindResult:
    timings["total"] = time.perf_counter() - t0
    objs = [FoundObject(n, None, 0.0, None, "cancelled") for n in names]
    return FindResult(objs, proposals, np.zeros((len(names), len(proposals))), timings, True)
