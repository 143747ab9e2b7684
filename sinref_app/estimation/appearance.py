"""Dense photometric check of a pose: does the query image show the reference's texture where the
pose puts it?

The render-free score (:mod:`sinref_app.estimation.scoring`) compares colours on a few hundred
voxel points in a chromaticity space; that tells a red surface from a blue one but not a box's
front print from its back print in the same colours, nor a can's label from the label turned by
a quarter. This check uses every other pixel of the reference mask instead: each is lifted with
the reference depth into the object frame once (``P^o = R_r^T (P_r - t_r)``), and for a candidate
``T_obj2cam`` projected into the query image. Where it lands inside the query mask on a measured
surface within ``tau`` of its own depth (the query sees that surface point), its colour is paired
with the query's colour at that pixel. The agreement is the normalised cross-correlation of the
pairs, per RGB channel and per *facet* (the pixels whose surface normal, from the reference depth,
points the same way in the object frame), averaged: invariant to a gain and an offset per channel
and face (exposure, white balance, a lamp that lights another face in the query than in the
reference), high only when the *pattern* lines up. Both images are blurred by :data:`BLUR_PX`
first so that a pose a few pixels off (still well inside 0.1 d) keeps its correlation.

A pose whose visible pairs cover at least :data:`MIN_SHARE` of the reference pixels and whose
reference pixels carry texture (:data:`MIN_TEXTURE`) has its score multiplied by
``clip(ncc / FULL_NCC, FLOOR, 1)``: the pose claims the query sees a good part of the
reference, so the reference's pattern must be there. Poses that turn the reference away from the
query camera are not checked (factor 1): there is nothing to compare.

Units: depth in metres, colours RGB in [0, 1], ``tau`` metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics, backproject_depth, points_seen_in_frame

# Tuning sets (seeds 7 / 8, full pipeline, 360 queries each; ADD(-S)-0.1d): without the check
# 73.1 / 73.3 %; one correlation over all pairs 73.1 / 75.0; per facet 74.2 / 75.0 (FLOOR 0.7),
# FLOOR 0.6 75.0 / 75.0 (kept), 0.5 73.6 / 74.4; FULL_NCC 0.25 74.7 / 75.0, 0.4 73.9 / 75.6; with the
# colour credit and the box-axis turns 76.4 / 77.8 (kept), MIN_SHARE 0.05 76.4 / 77.2, BLUR_PX 3 75.6 / 76.4.
BLUR_PX = 2.0  # Gaussian sigma, pixels, applied to both images
STRIDE = 2  # every STRIDE-th reference pixel in each direction
ERODE_PX = 2  # reference mask erosion: depth at the silhouette mixes object and background
FULL_NCC = 0.3  # correlation at which the factor reaches 1
FLOOR = 0.6  # the factor of a pose whose pattern does not correlate at all
# The chromaticity agreement of the render-free score misses a right pose whose colours shift
# between the views (a red-and-white can under another light: 0.2-0.4) where the print still
# correlates; the score's colour term takes the better of the two, the correlation counting in full
# from AGREEMENT_NCC. Tuning sets (offline re-ranking of the pipeline's candidates): 75.0 / 74.7 ->
# 75.8 / 76.6 % ADD(-S)-0.1d (0.5: 75.3 / 76.3, 1.0: 75.6 / 75.8).
AGREEMENT_NCC = 0.7
MIN_SHARE = 0.1  # share of the reference pixels the pose must show the query camera to be checked
MIN_PIXELS = 30
MIN_FACET_PIXELS = 10  # a facet (pixels of one surface orientation) with fewer pairs is left out
# at most this many reference pixels, evenly spread (a close-up reference has 10k+): the check runs
# for every scored candidate, ~65 per query
MAX_PIXELS = 1500
MIN_TEXTURE = 0.02  # mean per-channel std of the visible reference pixels within their facets (uniform surfaces: no check)


def blurred_rgb01(rgb: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) uint8 (or [0, 1] float) RGB -> float32 in [0, 1], Gaussian-blurred by :data:`BLUR_PX`.

    With ``mask`` only its bounding box (grown by the blur's reach) is blurred and the rest is 0:
    the check reads query pixels inside the mask only, and a query frame is mostly background."""
    import cv2

    img = np.asarray(rgb)
    f = img.astype(np.float32) / 255.0 if img.dtype == np.uint8 else img.astype(np.float32)
    if mask is None or not np.any(mask):
        return cv2.GaussianBlur(f, (0, 0), BLUR_PX)
    ys, xs = np.nonzero(mask)
    r = int(np.ceil(4 * BLUR_PX))
    y0, y1 = max(ys.min() - r, 0), min(ys.max() + r + 1, f.shape[0])
    x0, x1 = max(xs.min() - r, 0), min(xs.max() + r + 1, f.shape[1])
    out = np.zeros_like(f)
    out[y0:y1, x0:x1] = cv2.GaussianBlur(f[y0:y1, x0:x1], (0, 0), BLUR_PX)
    return out


@dataclass(frozen=True)
class ReferenceTexture:
    """Reference pixels for the check: ``points_obj`` (N, 3) object frame, metres, their blurred
    colours ``colors`` (N, 3) RGB in [0, 1], and ``facet`` (N,) the index of the surface
    orientation (object frame, one of :data:`FACET_DIRECTIONS`) each pixel's normal is closest to,
    ``len(FACET_DIRECTIONS)`` for pixels whose normal is unknown), sorted by facet."""

    points_obj: np.ndarray
    colors: np.ndarray
    facet: np.ndarray


def _facet_directions() -> np.ndarray:
    """The 26 unit directions of a cube's faces, edges and corners."""
    d = np.array([(x, y, z) for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1) if (x, y, z) != (0, 0, 0)], float)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


FACET_DIRECTIONS = _facet_directions()


def _depth_normals(xyz: np.ndarray, ys: np.ndarray, xs: np.ndarray, step: int = 2) -> np.ndarray:
    """(N, 3) unit surface normals (camera frame, towards the camera) at pixels (ys, xs) of the
    back-projected depth image ``xyz`` (H, W, 3; :func:`backproject_depth`), from central
    differences ``step`` pixels apart (zero where a neighbour has no depth)."""
    H, W = xyz.shape[:2]

    def at(y, x):
        return xyz[np.clip(y, 0, H - 1), np.clip(x, 0, W - 1)]

    px0, px1, py0, py1 = at(ys, xs - step), at(ys, xs + step), at(ys - step, xs), at(ys + step, xs)
    n = np.cross(px1 - px0, py1 - py0)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    has_depth = (px0[:, 2] > 0) & (px1[:, 2] > 0) & (py0[:, 2] > 0) & (py1[:, 2] > 0)
    ok = has_depth[:, None] & (norm > 1e-12)
    n = np.where(ok, n / np.maximum(norm, 1e-12), 0.0)
    # towards the camera: the view ray from the camera to the point has a negative dot product
    flip = np.einsum("ij,ij->i", n, at(ys, xs)) > 0
    n[flip] *= -1
    return n


def reference_texture(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, intrinsics: CameraIntrinsics,
                      T_obj2cam: np.ndarray) -> ReferenceTexture:
    """Lift the eroded reference mask's pixels (every :data:`STRIDE`-th, with depth, at most
    :data:`MAX_PIXELS` evenly picked) into the object frame and sort them into facets by normal."""
    import cv2

    m = np.asarray(mask) > 0
    if ERODE_PX > 0:
        m = cv2.erode(m.astype(np.uint8), np.ones((2 * ERODE_PX + 1, 2 * ERODE_PX + 1), np.uint8)) > 0
    m &= np.isfinite(depth_m) & (depth_m > 0)
    ys, xs = np.nonzero(m)
    keep = (ys % STRIDE == 0) & (xs % STRIDE == 0)
    ys, xs = ys[keep], xs[keep]
    if len(ys) > MAX_PIXELS:
        pick = np.linspace(0, len(ys) - 1, MAX_PIXELS).round().astype(np.int64)
        ys, xs = ys[pick], xs[pick]
    xyz = backproject_depth(np.nan_to_num(depth_m), intrinsics)
    R, t = T_obj2cam[:3, :3], T_obj2cam[:3, 3]
    P_obj = (xyz[ys, xs] - t) @ R
    normals_obj = _depth_normals(xyz, ys, xs) @ R
    # pixels without a normal (a depth hole next to them) form a facet of their own
    facet = np.where(np.any(normals_obj != 0, axis=1), np.argmax(normals_obj @ FACET_DIRECTIONS.T, axis=1), len(FACET_DIRECTIONS))
    # sorted by facet: any subset the check pairs stays sorted, so its per-facet sums need no sort
    order = np.argsort(facet, kind="stable")
    colors = blurred_rgb01(rgb, mask)[ys, xs].astype(np.float64)
    return ReferenceTexture(P_obj[order], colors[order], facet[order])


@dataclass(frozen=True)
class AppearanceCheck:
    """Result of :func:`check_appearance`: ``ncc`` in [-1, 1] (0 when not checked), ``pixels``
    paired, ``share`` = pixels / reference pixels, ``checked`` whether the factor applies."""

    ncc: float
    pixels: int
    share: float
    checked: bool

    @property
    def agreement(self) -> float:
        """In [0, 1]: the correlation as a colour agreement, ``clip(ncc / AGREEMENT_NCC, 0, 1)``
        (0 when not checked); the scorer uses it where it beats the chromaticity agreement."""
        if not self.checked:
            return 0.0
        return float(np.clip(self.ncc / AGREEMENT_NCC, 0.0, 1.0))

    @property
    def factor(self) -> float:
        """Score factor in [:data:`FLOOR`, 1]: ``clip(ncc / FULL_NCC, FLOOR, 1)``, 1 when not checked."""
        if not self.checked:
            return 1.0
        return float(np.clip(self.ncc / FULL_NCC, FLOOR, 1.0))


def _facet_ncc(a: np.ndarray, b: np.ndarray, facet: np.ndarray) -> tuple[float, float]:
    """(correlation, texture) of (n, 3) colour pairs normalised per facet: each facet's pairs have
    their own mean removed and are scaled by their own spread, per channel (a facet keeps its
    lighting across the face: shading differs between the views, the print does not), then
    correlated; the facets' correlations are averaged weighted by their pairs. Facets with fewer
    than :data:`MIN_FACET_PIXELS` pairs are left out. ``texture``: the mean per-channel spread of
    ``a`` within its facets (0 for a uniformly coloured object)."""
    if len(facet) and np.any(np.diff(facet) < 0):
        order = np.argsort(facet, kind="stable")
        a, b, facet = a[order], b[order], facet[order]
    starts = np.flatnonzero(np.r_[True, np.diff(facet) != 0])
    counts = np.diff(np.r_[starts, len(facet)])
    big = counts >= MIN_FACET_PIXELS
    if counts[big].sum() < MIN_PIXELS:
        return 0.0, 0.0
    rows = np.repeat(big, counts)
    a, b, counts = a[rows], b[rows], counts[big]
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    # one pass of sums per facet: a, b, a^2, b^2, ab (each per channel)
    sums = np.add.reduceat(np.concatenate([a, b, a * a, b * b, a * b], axis=1), starts, axis=0)
    n = counts[:, None].astype(float)
    Sa, Sb, Saa, Sbb, Sab = (sums[:, 3 * k:3 * k + 3] for k in range(5))
    var_a = np.maximum(Saa - Sa * Sa / n, 0.0)
    var_b = np.maximum(Sbb - Sb * Sb / n, 0.0)
    cov = Sab - Sa * Sb / n
    per_facet = (cov / (np.sqrt(var_a * var_b) + 1e-9)).mean(axis=1)
    w = counts / counts.sum()
    return float(per_facet @ w), float(np.sqrt(var_a / n).mean(axis=1) @ w)


def check_appearance(T_obj2cam: np.ndarray, texture: ReferenceTexture, query_blur: np.ndarray, query_depth_m: np.ndarray,
                     query_mask: np.ndarray, intrinsics: CameraIntrinsics, tau: float) -> AppearanceCheck:
    """Pair the reference pixels the pose shows the query camera with the query's pixels (see
    module docstring). ``query_blur``: :func:`blurred_rgb01` of the query image."""
    n_ref = len(texture.points_obj)
    if n_ref == 0:
        return AppearanceCheck(0.0, 0, 0.0, False)
    seen, uc, vc = points_seen_in_frame(texture.points_obj, T_obj2cam, query_depth_m, query_mask, intrinsics, tau)
    n = int(np.count_nonzero(seen))
    share = n / n_ref
    if n < MIN_PIXELS:
        return AppearanceCheck(0.0, n, share, False)
    ncc, spread = _facet_ncc(texture.colors[seen], query_blur[vc[seen], uc[seen]].astype(np.float64), texture.facet[seen])
    return AppearanceCheck(ncc, n, share, share >= MIN_SHARE and spread >= MIN_TEXTURE)


def check_appearance_batch(Ts: np.ndarray, texture: ReferenceTexture, query_blur: np.ndarray, query_depth_m: np.ndarray,
                           query_mask: np.ndarray, intrinsics: CameraIntrinsics, tau: float) -> list[AppearanceCheck]:
    """:func:`check_appearance` of each (n, 4, 4) pose ``Ts`` (T_obj2cam, metres) at once.

    The reference pixels are sorted by facet, so every pose's per-facet sums are one
    ``np.add.reduceat`` over the pixels with the unseen ones zeroed (adding zeros changes no sum):
    the same checks as one call per pose, without a Python call per candidate (tested)."""
    Ts = np.asarray(Ts, dtype=np.float64).reshape(-1, 4, 4)
    n_T, n_ref = len(Ts), len(texture.points_obj)
    if n_ref == 0:
        return [AppearanceCheck(0.0, 0, 0.0, False) for _ in range(n_T)]
    P = texture.points_obj @ Ts[:, :3, :3].transpose(0, 2, 1) + Ts[:, None, :3, 3]  # (n, M, 3) camera frame
    z = P[..., 2]
    ahead = z > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        uf = intrinsics.fx * P[..., 0] / z + intrinsics.cx
        vf = intrinsics.fy * P[..., 1] / z + intrinsics.cy
    ahead &= np.isfinite(uf) & np.isfinite(vf)  # as points_seen_in_frame: NaN behind the camera
    u = np.round(np.where(ahead, uf, -1.0)).astype(np.int64)
    v = np.round(np.where(ahead, vf, -1.0)).astype(np.int64)
    W, H = intrinsics.width, intrinsics.height
    inside = ahead & (u >= 0) & (u < W) & (v >= 0) & (v < H)
    uc, vc = np.clip(u, 0, W - 1), np.clip(v, 0, H - 1)
    z_obs = query_depth_m[vc, uc]
    seen = inside & (np.asarray(query_mask)[vc, uc] > 0) & (z_obs > 0) & (np.abs(z_obs - z) < tau)
    n_seen = np.count_nonzero(seen, axis=1)
    facet = texture.facet
    starts = np.flatnonzero(np.r_[True, np.diff(facet) != 0])
    n_f = len(starts)
    # only the seen pairs: row-major nonzero keeps poses in order and, within a pose, the pixels
    # in facet order, so (pose, facet) groups are contiguous runs summed by one reduceat
    kk, ii = np.nonzero(seen)
    a = texture.colors[ii]
    b = query_blur[vc[kk, ii], uc[kk, ii]].astype(np.float64)
    gid = kk * n_f + np.searchsorted(facet[starts], facet[ii])  # (pose, facet) group of each pair
    sums = np.zeros((n_T * n_f, 15))
    counts = np.zeros(n_T * n_f, np.int64)
    if len(gid):
        first = np.flatnonzero(np.r_[True, np.diff(gid) != 0])
        sums[gid[first]] = np.add.reduceat(np.concatenate([a, b, a * a, b * b, a * b], axis=1), first, axis=0)
        counts[gid[first]] = np.diff(np.r_[first, len(gid)])
    sums, counts = sums.reshape(n_T, n_f, 15), counts.reshape(n_T, n_f)
    out = []
    for k in range(n_T):
        nk = int(n_seen[k])
        share = nk / n_ref
        if nk < MIN_PIXELS:
            out.append(AppearanceCheck(0.0, nk, share, False))
            continue
        big = counts[k] >= MIN_FACET_PIXELS
        if counts[k][big].sum() < MIN_PIXELS:
            ncc, spread = 0.0, 0.0
        else:
            cnt = counts[k][big]
            n = cnt[:, None].astype(float)
            sk = sums[k][big]
            Sa, Sb, Saa, Sbb, Sab = (sk[:, 3 * j:3 * j + 3] for j in range(5))
            var_a = np.maximum(Saa - Sa * Sa / n, 0.0)
            var_b = np.maximum(Sbb - Sb * Sb / n, 0.0)
            cov = Sab - Sa * Sb / n
            per_facet = (cov / (np.sqrt(var_a * var_b) + 1e-9)).mean(axis=1)
            w = cnt / cnt.sum()
            ncc, spread = float(per_facet @ w), float(np.sqrt(var_a / n).mean(axis=1) @ w)
        out.append(AppearanceCheck(ncc, nk, share, share >= MIN_SHARE and spread >= MIN_TEXTURE))
    return out
