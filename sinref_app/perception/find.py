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
) -> FindResult:
    """Find each referenced object in the frame (see module docstring).

    ``estimator`` None skips the poses (identification only). Bad input (images that do not fit
    the intrinsics, depth without a valid pixel) raises a typed :class:`sinref_app.errors.InputError`.
    ``cancel()`` is checked between stages and between objects; a cancelled run returns what it
    has, the objects it did not reach with reason "cancelled".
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
    timings["proposals"] = time.perf_counter() - t0
    if cancel():
        return _cancelled(names, proposals, timings, t0)

    report("identify", 0.2)
    t1 = time.perf_counter()
    sigs = [cache.get(references[n]) for n in names]
    ids, S = identify(sigs, proposals, rgb, identify_config)
    ids = [replace(i, name=n) for i, n in zip(ids, names)]  # the caller's keys, not the records' own names
    timings["identify"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    objects: list[FoundObject] = []
    cancelled = False
    for k, ident in enumerate(ids):
        if ident.proposal is None:
            objects.append(FoundObject(ident.name, None, ident.similarity, None, ident.reason))
            continue
        mask = proposals[ident.proposal].mask
        if cancelled or cancel():
            cancelled = True
            objects.append(FoundObject(ident.name, mask, ident.similarity, None, "cancelled", ident.proposal))
            continue
        report(f"pose {ident.name}", 0.3 + 0.7 * k / max(1, len(ids)))
        if estimator is None:
            objects.append(FoundObject(ident.name, mask, ident.similarity, None, "identified (no pose asked for)", ident.proposal))
            continue
        est = estimator.estimate(references[ident.name], rgb, depth_m, intrinsics, mask)
        objects.append(FoundObject(ident.name, mask, ident.similarity, est, "" if est.ok else est.reason, ident.proposal))
    timings["poses"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0
    report("done", 1.0)
    return FindResult(objects, proposals, S, timings, cancelled)


def _cancelled(names: list[str], proposals: list[InstanceProposal], timings: dict[str, float], t0: float) -> FindResult:
    timings["total"] = time.perf_counter() - t0
    objs = [FoundObject(n, None, 0.0, None, "cancelled") for n in names]
    return FindResult(objs, proposals, np.zeros((len(names), len(proposals))), timings, True)
