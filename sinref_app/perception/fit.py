"""Identification by fit: pose a reference in a proposal and measure how well the posed reference
explains it (no CAD model: the reference's own masked RGB-D view is the only geometry).

Convention: the pose is ``T_obj2cam`` of the query camera (metres), as the estimator returns it;
the reference's points ``P_obj`` (:meth:`ReferenceRecord.cloud_obj`, object frame, metres) are
posed as ``P_cam = R P_obj + t`` and projected with the query intrinsics (pixel centres at
integer coordinates, OpenCV). Each posed point that lands in the image with measured depth ``d``
is

- **supported** when ``|z - d| <= tol`` (it lies on the measured surface),
- **in free space** when ``z < d - tol`` (the camera sees *through* it: the pose is wrong there),
- **hidden** when ``z > d + tol`` (something is in front of it: occlusion, or the far side of a
  single-view reference seen from another side); hidden points say nothing either way.

From these, :func:`score_fit` gives

- ``explained``: the share of the proposal's depth pixels that lie within a few pixels of a
  supported posed point (the mask the posed reference explains),
- ``inside``: the share of the supported points that land inside the proposal (a proposal that
  holds only a piece of the object leaves the rest of the posed reference on the surface outside),
- ``consistent``: supported / (supported + free space),
- ``colour``: the chromaticity agreement of the supported points with the query pixels under them
  (a printed face posed the wrong way round, a look-alike of another colour),
- ``value`` = explained * inside * consistent * (0.5 + 0.5 colour), in [0, 1]: explained and inside
  together, so that neither a piece (easy to explain entirely) nor a merge (holds all of the
  posed reference) fits as well as the object's own region;

and the **reference-guided mask** (:func:`guided_mask`): the supported points' silhouette, closed,
cut by the depth (only pixels whose depth continues the posed surface), which splits a proposal
that holds two objects and grows one that holds a piece of the object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord

MAX_REF_POINTS = 4000  # posed reference points per fit (subsampled deterministically)


@dataclass(frozen=True)
class Fit:
    """How well a posed reference explains a proposal (see module docstring); all shares in [0, 1].
    ``support``: bool (H, W) the pixels a supported posed point lands on (not dilated)."""

    explained: float
    inside: float
    consistent: float
    colour: float
    value: float
    support: np.ndarray | None = None


_NO_FIT = Fit(0.0, 0.0, 0.0, 0.0, 0.0, None)


class RefPoints:
    """Per-reference object-frame points and chromaticities, computed once (a live view fits every frame)."""

    def __init__(self) -> None:
        self._cache: dict[int, tuple[ReferenceRecord, np.ndarray, np.ndarray]] = {}

    def get(self, ref: ReferenceRecord) -> tuple[np.ndarray, np.ndarray]:
        hit = self._cache.get(id(ref))
        if hit is not None and hit[0] is ref:
            return hit[1], hit[2]
        P, C = ref.cloud_obj()
        sel = np.linspace(0, len(P) - 1, min(len(P), MAX_REF_POINTS)).astype(int)
        P, C = np.asarray(P, np.float64)[sel], np.asarray(C, np.float64)[sel]
        chrom = _chromaticity(C * 255.0)
        self._cache[id(ref)] = (ref, P, chrom)
        return P, chrom


def _chromaticity(rgb: np.ndarray) -> np.ndarray:
    """(N, 2) r, g normalised by intensity (brightness-free, as the shading of a face changes)."""
    c = np.asarray(rgb, np.float64) + 1.0
    return c[:, :2] / c.sum(axis=1, keepdims=True)


def project_posed(P_obj: np.ndarray, T_obj2cam: np.ndarray, K: CameraIntrinsics, shape: tuple[int, int]):
    """Posed points' pixels (u, v) (int, rounded), depths z (metres) and the index of the points
    that land in the image in front of the camera."""
    P = P_obj @ np.asarray(T_obj2cam)[:3, :3].T + np.asarray(T_obj2cam)[:3, 3]
    z = P[:, 2]
    front = z > 1e-3
    u = np.full(len(P), -1)
    v = np.full(len(P), -1)
    u[front] = np.round(K.fx * P[front, 0] / z[front] + K.cx).astype(int)
    v[front] = np.round(K.fy * P[front, 1] / z[front] + K.cy).astype(int)
    H, W = shape
    idx = np.nonzero(front & (u >= 0) & (u < W) & (v >= 0) & (v < H))[0]
    return u[idx], v[idx], z[idx], idx


def score_fit(ref: ReferenceRecord, T_obj2cam: np.ndarray | None, rgb: np.ndarray, depth_m: np.ndarray,
              K: CameraIntrinsics, mask: np.ndarray, points: RefPoints | None = None,
              colour_sigma: float = 0.05) -> Fit:
    """The fit of ``ref`` posed at ``T_obj2cam`` to the proposal ``mask`` (see module docstring).

    ``tol`` is max(4 mm, 3 % of the box diagonal): the depth noise of a sensor at a metre and the
    reference's own noise; the splat radius is the posed points' typical pixel spacing, so a
    sparse reference still covers the pixels between its points."""
    import cv2

    if T_obj2cam is None:
        return _NO_FIT
    P_obj, chrom = (points or RefPoints()).get(ref)
    depth = np.asarray(depth_m, np.float64)
    H, W = depth.shape
    u, v, z, idx = project_posed(P_obj, T_obj2cam, K, (H, W))
    if len(u) == 0:
        return _NO_FIT
    tol = max(0.004, 0.03 * ref.diameter_m)
    d = depth[v, u]
    has = d > 0
    on = has & (np.abs(z - d) <= tol)
    free = has & (z < d - tol)
    n_on, n_free = int(on.sum()), int(free.sum())
    consistent = n_on / max(1, n_on + n_free)
    if n_on == 0:
        return Fit(0.0, 0.0, consistent, 0.0, 0.0, np.zeros((H, W), bool))
    support = np.zeros((H, W), np.uint8)
    support[v[on], u[on]] = 1
    # splat radius: the points' spacing in pixels (sqrt of the silhouette's box area per point)
    span = max(1.0, float(np.sqrt((np.ptp(u[on]) + 1) * (np.ptp(v[on]) + 1) / n_on)))
    r = int(np.clip(np.ceil(1.5 * span), 1, 9))
    covered = cv2.dilate(support, np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    m = np.asarray(mask, bool) & (depth > 0)
    explained = float((m & covered).sum() / max(1, m.sum()))
    # inside, with the proposal dilated by the splat radius (mixed pixels at its border)
    m_in = cv2.dilate(np.asarray(mask, np.uint8), np.ones((2 * r + 1, 2 * r + 1), np.uint8)) > 0
    inside = float(m_in[v[on], u[on]].mean())
    q = _chromaticity(np.asarray(rgb)[v[on], u[on]])
    dc = np.linalg.norm(q - chrom[idx[on]], axis=1)
    colour = float(np.mean(np.exp(-0.5 * (dc / colour_sigma) ** 2)))
    value = explained * inside * consistent * (0.5 + 0.5 * colour)
    return Fit(explained, inside, consistent, colour, value, support > 0)


def guided_mask(fit: Fit, mask: np.ndarray, depth_m: np.ndarray, proposals_union: np.ndarray | None = None,
                grow_px: int = 3) -> np.ndarray | None:
    """The reference-guided mask: the posed reference's supported silhouette (``fit.support``,
    already cut by the depth: only posed points on the measured surface), closed, together with
    the proposal pixels within ``grow_px`` of it (the parts of the object the single reference
    view never saw continue its surface next to it); None when the fit supports nothing.

    Pixels of the proposal far from the silhouette are cut (a neighbour merged into it); pixels
    of the silhouette outside the proposal are added (a piece of the object that the proposal
    missed), restricted to ``proposals_union`` when given (object pixels, not the table)."""
    import cv2

    if fit.support is None or not np.any(fit.support):
        return None
    # close the gaps between the posed points' pixels (a sparser reference, a nearer query)
    sil = cv2.morphologyEx(fit.support.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8)) > 0
    sil &= np.asarray(depth_m) > 0
    if proposals_union is not None:
        sil &= proposals_union | np.asarray(mask, bool)
    near = cv2.dilate(sil.astype(np.uint8), np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)) > 0
    return sil | (np.asarray(mask, bool) & near)
