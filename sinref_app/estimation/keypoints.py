"""Appearance correspondences: SIFT matches between the reference and query images, lifted to 3-D.

Geometry alone cannot see a can's rotation about its axis or a box's 180-degree flip; texture
can. Keypoints are detected inside each (slightly dilated) mask crop, matched with Lowe's ratio
test, and lifted to 3-D through the depth images: reference points into the object frame
(through the annotated pose), query points into the query camera frame.

A single reference sees most surfaces at another slant than the query does, and SIFT copes
with about 30-40 degrees of it. So the reference (once, cached) is also described in simulated
affine views (ASIFT, Morel & Yu 2009: tilts sqrt(2) and 2, i.e. 45 and 60 degrees more
oblique), one-sided so the per-query cost stays one SIFT pass. Measured on the tuning set
rendered with seed 8 (18 objects, 20 queries each): ADD(-S)-0.1d 50.8 % -> 52.8 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics


# (tilt, in-image angle in degrees) of the simulated reference views: tilts sqrt(2) and 2 (the
# surface seen 45 and 60 degrees more obliquely), angles spaced 72/tilt degrees as in ASIFT
ASIFT_VIEWS: tuple[tuple[float, float], ...] = tuple(
    (t, float(a)) for t in (2**0.5, 2.0) for a in np.arange(0.0, 180.0, 72.0 / t)
)


@dataclass
class Keypoints3D:
    points: np.ndarray  # (N, 3) metres (object frame for the reference, camera frame for the query)
    descriptors: np.ndarray  # (N, 128) float32


def _crop_box(mask: np.ndarray, margin: int = 8) -> tuple[int, int, int, int]:
    ys, xs = np.nonzero(mask)
    h, w = mask.shape
    return max(int(xs.min()) - margin, 0), max(int(ys.min()) - margin, 0), min(int(xs.max()) + margin + 1, w), min(int(ys.max()) + margin + 1, h)


def detect_keypoints_3d(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    mask: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_cam2frame: np.ndarray | None = None,
    max_features: int = 400,
    min_crop_px: int = 96,
    affine_views: tuple[tuple[float, float], ...] = (),
) -> Keypoints3D:
    """SIFT keypoints inside ``mask`` with valid depth, as 3-D points in the frame ``T_cam2frame`` maps into.

    Small crops are upsampled to ``min_crop_px`` on their short side so that distant objects
    still yield keypoints. ``affine_views`` lists extra (tilt, angle_deg) simulated views
    (ASIFT, Morel & Yu 2009): the crop is rotated by angle and squeezed by 1/tilt across it,
    so that surfaces seen obliquely from another viewpoint still match; every view's keypoints
    are mapped back to the original pixels (use :data:`ASIFT_VIEWS` for the reference).
    """
    import cv2

    m = np.asarray(mask) > 0
    if not m.any():
        return Keypoints3D(np.zeros((0, 3)), np.zeros((0, 128), np.float32))
    x0, y0, x1, y1 = _crop_box(m)
    gray = cv2.cvtColor(np.ascontiguousarray(rgb[y0:y1, x0:x1]), cv2.COLOR_RGB2GRAY)
    crop_mask = cv2.dilate(m[y0:y1, x0:x1].astype(np.uint8) * 255, np.ones((5, 5), np.uint8))
    scale = max(1.0, min_crop_px / max(min(gray.shape), 1))
    if scale > 1.0:
        gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_CUBIC)
        crop_mask = cv2.resize(crop_mask, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    sift = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=0.02)
    uv_list, desc_list = [], []
    for tilt, angle in ((1.0, 0.0), *affine_views):
        img, msk, A_inv = _affine_view(gray, crop_mask, tilt, angle) if tilt > 1.0 else (gray, crop_mask, None)
        kps, desc = sift.detectAndCompute(img, msk)
        if desc is None or len(kps) == 0:
            continue
        pts = np.array([k.pt for k in kps])
        if A_inv is not None:
            pts = pts @ A_inv[:, :2].T + A_inv[:, 2]  # back to the (upsampled) crop's pixels
        uv_list.append(pts)
        desc_list.append(desc)
    if not desc_list:
        return Keypoints3D(np.zeros((0, 3)), np.zeros((0, 128), np.float32))
    desc = np.concatenate(desc_list)
    uv = np.concatenate(uv_list) / scale + [x0, y0]
    u = np.clip(np.round(uv[:, 0]).astype(int), 0, depth_m.shape[1] - 1)
    v = np.clip(np.round(uv[:, 1]).astype(int), 0, depth_m.shape[0] - 1)
    # depth at the keypoint: median of valid masked depth in a 5x5 window (robust at edges)
    pts, keep = [], []
    for i, (ui, vi) in enumerate(zip(u, v)):
        win_d = depth_m[max(vi - 2, 0): vi + 3, max(ui - 2, 0): ui + 3]
        win_m = m[max(vi - 2, 0): vi + 3, max(ui - 2, 0): ui + 3]
        vals = win_d[(win_d > 0) & win_m]
        if vals.size == 0:
            continue
        z = float(np.median(vals))
        pts.append(((uv[i, 0] - intrinsics.cx) * z / intrinsics.fx, (uv[i, 1] - intrinsics.cy) * z / intrinsics.fy, z))
        keep.append(i)
    if not keep:
        return Keypoints3D(np.zeros((0, 3)), np.zeros((0, 128), np.float32))
    P = np.asarray(pts)
    if T_cam2frame is not None:
        P = P @ T_cam2frame[:3, :3].T + T_cam2frame[:3, 3]
    return Keypoints3D(P, desc[keep].astype(np.float32))


def _affine_view(gray: np.ndarray, mask: np.ndarray, tilt: float, angle_deg: float):
    """(image, mask, A_inv): ``gray`` rotated by ``angle_deg`` and squeezed by ``1/tilt`` along x,
    anti-aliased first as ASIFT does; ``A_inv`` (2x3) maps view pixels back to ``gray`` pixels."""
    import cv2

    h, w = gray.shape
    R = cv2.getRotationMatrix2D((0, 0), angle_deg, 1.0)  # 2x3 about the origin
    corners = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], float) @ R.T
    R[:, 2] -= corners.min(axis=0)  # keep the rotated image in positive pixels
    size = np.ceil(corners.max(axis=0) - corners.min(axis=0)).astype(int)
    img = cv2.warpAffine(gray, R, (int(size[0]), int(size[1])), flags=cv2.INTER_LINEAR, borderValue=0)
    msk = cv2.warpAffine(mask, R, (int(size[0]), int(size[1])), flags=cv2.INTER_NEAREST, borderValue=0)
    img = cv2.GaussianBlur(img, (0, 0), sigmaX=0.8 * np.sqrt(tilt**2 - 1), sigmaY=0.01)
    S = np.array([[1.0 / tilt, 0, 0], [0, 1, 0]])
    new_w = max(int(round(size[0] / tilt)), 1)
    img = cv2.warpAffine(img, S, (new_w, int(size[1])), flags=cv2.INTER_LINEAR)
    msk = cv2.warpAffine(msk, S, (new_w, int(size[1])), flags=cv2.INTER_NEAREST)
    A = S[:, :2] @ R  # 2x3: crop pixels -> view pixels (S has no translation)
    return img, msk, cv2.invertAffineTransform(A)


def _approx_sq_dists(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(d2, bound): squared L2 distances between the rows of ``A`` (n, d) and ``B`` (m, d) through
    one float32 matrix product (fast), and a per-row bound (n, 1) on their rounding error that
    holds whatever order or FMA use a BLAS picks.

    The expansion |a|^2 + |b|^2 - 2 a.b cancels for near-equal descriptors, so ``d2`` alone must
    not decide which neighbour is nearer: :func:`nearest_neighbours` only uses it to shortlist
    and re-ranks the shortlist exactly. Bound (Higham, Accuracy and Stability, sec. 3.1): every
    dot product of length d, in any summation order, errs by at most gamma_d * sum|a_i b_i| <=
    gamma_d (|a|^2 + |b|^2) / 2, with gamma_d = d u / (1 - d u), u = eps / 2; with the two norms,
    the final sums and the conversion of the inputs to float32 this stays below
    (2 gamma_{d+2} + 6 eps)(|a|^2 + |b|^2); taken twice, with max |b|^2 for every b of the row.
    """
    A32 = np.asarray(A, np.float32)
    B32 = np.asarray(B, np.float32)
    na, nb = np.einsum("ij,ij->i", A32, A32), np.einsum("ij,ij->i", B32, B32)
    d2 = A32 @ B32.T
    d2 *= -2.0
    d2 += na[:, None]
    d2 += nb[None, :]
    eps = float(np.finfo(np.float32).eps)
    n = A32.shape[1] + 2
    gamma = n * eps / (1.0 - n * eps)
    scale = float(np.abs(np.concatenate([A32.ravel(), B32.ravel()])).max(initial=0.0)) ** 2 * A32.shape[1]
    # inputs that are not exactly float32 round on conversion: up to eps relative per entry
    conv = 0.0 if (np.asarray(A).dtype == np.float32 and np.asarray(B).dtype == np.float32) else 4.0 * eps * scale
    bound = 2.0 * ((2.0 * gamma + 6.0 * eps) * (na.astype(np.float64)[:, None] + float(nb.max(initial=0.0))) + conv)
    return d2, bound


def _exact_sq_dists(A: np.ndarray, B: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """(n, K) squared distances between row i of ``A`` and rows ``cand[i]`` of ``B``, subtracting
    first in float64 (no cancellation: each term is a square of a difference)."""
    out = np.empty(cand.shape, np.float64)
    step = max(1, int(4_000_000 // max(cand.shape[1] * A.shape[1], 1)))  # ~32 MB of differences at a time
    for i in range(0, len(A), step):
        diff = np.asarray(A[i:i + step, None, :], np.float64) - np.asarray(B[cand[i:i + step]], np.float64)
        out[i:i + step] = np.einsum("nkd,nkd->nk", diff, diff, optimize=False)
    return out


def nearest_neighbours(A: np.ndarray, B: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(idx, d2), both (n, k): the ``k`` rows of ``B`` nearest to each row of ``A`` (squared L2),
    nearest first, ties broken by the lower index of ``B``.

    The same on every CPU and BLAS: a float32 matrix product shortlists every row of ``B`` that
    can be among the k nearest given its rounding-error bound (:func:`_approx_sq_dists`), and
    the shortlist is ranked on distances computed in float64 by subtracting first. The shortlist
    is the true k nearest plus the few that come within the bound of them (near-duplicates), so
    this costs about what the old float32 matcher did (400 x 4000 SIFT descriptors, k = 8: the
    same time within noise on this machine).
    """
    A = np.asarray(A)
    B = np.asarray(B)
    if k < 1 or k > len(B):
        raise ValueError(f"k={k} neighbours asked of {len(B)} rows")
    if len(A) == 0:
        return np.zeros((0, k), np.int64), np.zeros((0, k))
    d2, bound = _approx_sq_dists(A, B)
    bound = np.asarray(bound, np.float64)
    if bound.ndim == 2 and bound.shape[1] == 1:
        # one bound per row: the true distance lies in [d2 - b, d2 + b]; every true k-nearest row
        # has d2 <= (k-th smallest d2) + 2 b, and the `width` smallest d2 hold all such columns.
        # The threshold is rounded up into d2's dtype, so the comparison stays in that dtype.
        t = np.partition(d2, k - 1, axis=1)[:, k - 1:k].astype(np.float64) + 2.0 * bound
        t = np.nextafter(t.astype(d2.dtype), np.inf)
        short = d2 <= t
        width = int(short.sum(1).max())
        cand = np.argpartition(d2, width - 1, axis=1)[:, :width] if width < d2.shape[1] else \
            np.broadcast_to(np.arange(d2.shape[1]), d2.shape).copy()
    else:  # a bound per pair (another implementation of the product)
        d2 = np.asarray(d2, np.float64)
        lo, hi = d2 - bound, d2 + bound
        t = np.partition(hi, k - 1, axis=1)[:, k - 1:k]
        short = lo <= t
        width = int(short.sum(1).max())
        key = np.where(short, lo, np.inf)
        cand = np.argpartition(key, width - 1, axis=1)[:, :width] if width < key.shape[1] else \
            np.broadcast_to(np.arange(key.shape[1]), key.shape).copy()
    valid = np.take_along_axis(short, cand, axis=1)
    exact = np.where(valid, _exact_sq_dists(A, B, cand), np.inf)
    # rank by exact distance, then by column index (lexsort: last key first)
    order = np.lexsort((cand, exact), axis=1)[:, :k]
    return np.take_along_axis(cand, order, axis=1).astype(np.int64), np.take_along_axis(exact, order, axis=1)


def match_keypoints(ref: Keypoints3D, query: Keypoints3D, ratio: float = 0.85, min_separation_m: float = 0.0) -> np.ndarray:
    """(M, 2) index pairs (ref, query): each query descriptor's nearest reference descriptor,
    kept when it passes Lowe's ratio test.

    The second-best neighbour in the ratio test is the nearest one whose 3-D point lies more
    than ``min_separation_m`` from the best one's: with simulated affine views the reference
    holds several descriptors of the same physical point, which must not veto each other.
    Distances are exact up to float64 rounding of differences (:func:`nearest_neighbours`), so
    the matches do not depend on the CPU or the BLAS (an earlier float32 expansion
    |a|^2 + |b|^2 - 2 a.b let rounding pick between near-duplicate descriptors).
    """
    n_ref = len(ref.points)
    if n_ref < 2 or len(query.points) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    k = 2 if min_separation_m <= 0 else min(8, n_ref)
    nn, d2 = nearest_neighbours(query.descriptors, ref.descriptors, k)  # (n_q, k) nearest first
    dist = np.sqrt(d2)
    best = nn[:, 0]
    # the first neighbour far enough (in 3-D) from the best one; the k-th if none is
    far = np.linalg.norm(ref.points[nn[:, 1:]] - ref.points[best][:, None], axis=2) > min_separation_m
    far[:, -1] = True
    second = dist[np.arange(len(nn)), 1 + np.argmax(far, axis=1)]
    ok = dist[:, 0] < ratio * second
    return np.stack([best[ok], np.nonzero(ok)[0]], axis=1).astype(np.int64)
