"""Candidates around a reference's keypoint matches: a part in clutter that depth and colour cannot
cut out (a flat printed part lying on a printed book, a box pressed against a cluttered shelf)
is still found where its own texture is.

For each reference, SIFT matches from its masked view into the whole frame (Lowe's ratio test)
are checked by a RANSAC affine map (:func:`cv2.estimateAffine2D`; an affine map is a fair local
model of one face under a moderate change of view). With enough inliers the reference's mask is
warped into the frame by that map and cut by the depth: only pixels with valid depth within the
object's size of the matched points' median depth, in the piece that holds the most inliers.

Pixel coordinates are (x, y) of the image (OpenCV); depths in metres; the candidate's points are
back-projected into the query camera frame like every other proposal's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord
from sinref_app.perception.identify import ReferenceSignature, sift_descriptors
from sinref_app.perception.proposals import InstanceProposal, _extent


@dataclass(frozen=True)
class KeypointRegionConfig:
    """Thresholds of :func:`keypoint_regions` (pixels unless said otherwise)."""

    ratio: float = 0.8  # Lowe's ratio test
    min_inliers: int = 8  # affine inliers for a region (random matches rarely line up in 8)
    ransac_px: float = 6.0
    depth_band: float = 0.6  # kept depth: the matched points' median +- this many box diagonals
    min_px: int = 40
    overlap_atom: float = 0.2  # a partition piece is part of the region's atoms above this overlap


def _affine_inliers(sig: ReferenceSignature, q_xy: np.ndarray, q_desc: np.ndarray | None, cfg: KeypointRegionConfig):
    """(2x3 affine reference->frame, inlier frame points (N, 2)) or None."""
    import cv2

    if sig.descriptors is None or q_desc is None or len(q_desc) < 2 or len(sig.descriptors) < cfg.min_inliers:
        return None
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(sig.descriptors, q_desc, k=2)
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < cfg.ratio * m[1].distance]
    if len(pairs) < cfg.min_inliers:
        return None
    src = sig.keypoints_xy[[a for a, _ in pairs]].astype(np.float32)
    dst = q_xy[[b for _, b in pairs]].astype(np.float32)
    A, inl = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=cfg.ransac_px, maxIters=1000,
                                  confidence=0.995)
    if A is None or inl is None or int(inl.sum()) < cfg.min_inliers:
        return None
    # a degenerate map (everything onto a line, a mirror) is no view of the face
    det = float(np.linalg.det(A[:, :2]))
    if det <= 0.05 or det > 20.0:
        return None
    return A, dst[inl.ravel() > 0]


def keypoint_regions(refs: list[ReferenceRecord], sigs: list[ReferenceSignature], rgb: np.ndarray, depth_m: np.ndarray,
                     K: CameraIntrinsics, proposals: list[InstanceProposal], cfg: KeypointRegionConfig | None = None,
                     frame_keypoints: tuple[np.ndarray, np.ndarray | None] | None = None) -> list[InstanceProposal]:
    """One candidate per reference whose texture is found in the frame (see module docstring).

    ``atoms``: the partition pieces of ``proposals`` the region overlaps (so the assignment never
    gives the region and a candidate sharing those pieces to two objects), else its own; two
    keypoint regions that overlap share an atom too. ``frame_keypoints``: SIFT (xy, descriptors)
    of the whole frame when the caller has them."""
    import cv2

    cfg = cfg or KeypointRegionConfig()
    depth = np.asarray(depth_m, np.float64)
    H, W = depth.shape
    q_xy, q_desc = frame_keypoints if frame_keypoints is not None else sift_descriptors(rgb, None)
    pieces = [(next(iter(p.atoms)), p.mask) for p in proposals if len(p.atoms) == 1 and not isinstance(next(iter(p.atoms)), tuple)]
    out: list[InstanceProposal] = []
    masks: list[np.ndarray] = []
    for i, (ref, sig) in enumerate(zip(refs, sigs)):
        found = _affine_inliers(sig, q_xy, q_desc, cfg)
        if found is None:
            continue
        A, pts = found
        warped = cv2.warpAffine(np.asarray(ref.mask, np.uint8), A, (W, H), flags=cv2.INTER_NEAREST) > 0
        u = np.clip(np.round(pts[:, 0]).astype(int), 0, W - 1)
        v = np.clip(np.round(pts[:, 1]).astype(int), 0, H - 1)
        z = depth[v, u]
        z = z[z > 0]
        if len(z) < 3:
            continue
        band = cfg.depth_band * ref.diameter_m
        m = warped & (depth > 0) & (np.abs(depth - float(np.median(z))) < band)
        n, lab = cv2.connectedComponents(m.astype(np.uint8), connectivity=4)
        if n < 2:
            continue
        # the piece holding the most inlier points (the face the matches are on)
        votes = np.bincount(lab[v, u], minlength=n)
        votes[0] = 0
        if votes.max() == 0:
            continue
        m = lab == int(np.argmax(votes))
        if m.sum() < cfg.min_px:
            continue
        m = cv2.morphologyEx(m.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
        m &= depth > 0
        atoms = {a for a, pm in pieces if (ov := int((pm & m).sum())) > cfg.overlap_atom * max(1, int(pm.sum()))
                 or ov > cfg.overlap_atom * int(m.sum())}
        atoms.add(("keypoints", i))
        for k, other in enumerate(masks):
            if (other & m).sum() > cfg.overlap_atom * min(other.sum(), m.sum()):
                shared = ("keypoints-overlap", min(k, len(masks)), len(masks))
                atoms.add(shared)
                out[k] = _with_atom(out[k], shared)
        out.append(_proposal(m, depth, K, frozenset(atoms)))
        masks.append(m)
    return out


def _with_atom(p: InstanceProposal, atom) -> InstanceProposal:
    from dataclasses import replace

    return replace(p, atoms=p.atoms | {atom})


def _proposal(m: np.ndarray, depth: np.ndarray, K: CameraIntrinsics, atoms: frozenset) -> InstanceProposal:
    """An :class:`InstanceProposal` of a full-frame mask (points back-projected, metres)."""
    ys, xs = np.nonzero(m)
    z = depth[ys, xs]
    P = np.stack([(xs - K.cx) * z / K.fx, (ys - K.cy) * z / K.fy, z], axis=1)
    x0, y0 = int(xs.min()), int(ys.min())
    return InstanceProposal(m, (x0, y0, int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1), len(P), P.mean(axis=0),
                            _extent(P), 1.0, atoms)
