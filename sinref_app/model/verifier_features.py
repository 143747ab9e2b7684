"""What the pose verifier sees (numpy only): for one reference record and one candidate pose, the
reference's pixels carried into the query view by that pose next to the query crop.

The reference's masked pixels are lifted into the object frame once (:meth:`ReferenceRecord.cloud_obj`,
``P^o = R_r^T (P_r - t_r)``, with their colours). A candidate ``T_obj2cam`` moves them into the
query camera, the query intrinsics project them (pixel centres at integer coordinates,
``u = fx X / Z + cx``), and a z-buffer keeps the nearest point per cell of a fixed ``CROP_PX`` x
``CROP_PX`` crop: the square around the query mask's bounding box grown by :data:`CROP_MARGIN`,
the same window for every candidate of a query. Crop cell ``(i, j)`` covers the query pixels
whose centre maps to ``round(s (u - x0), s (v - y0)) = (j, i)`` with ``s = CROP_PX / side``.

Channels (float32, ``CHANNELS`` x ``CROP_PX`` x ``CROP_PX``):

0-2  query RGB in [0, 1] (area-averaged),
3-5  the reference's RGB where the pose puts its points (0 elsewhere),
6    query mask, 7 predicted mask (a reference point lands there),
8    query depth, 9 predicted depth: both ``(z - z_med) / d`` clipped to [-1, 1], where ``z_med``
     is the query mask's median depth and ``d`` the reference's diameter (0 where unknown),
10   ``(query depth - predicted depth) / d`` clipped to [-1, 1] where both are known, else 0.

Scalars (:func:`pose_scalars`, ``N_SCALARS``): the :class:`PoseScore` terms scaled to ~[0, 1],
the hand-set rank and its position, and how many other candidates agree with the pose.
Units: metres, pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics

CROP_PX = 48
CROP_MARGIN = 1.3  # side of the crop / longest side of the query mask's bounding box
MAX_REF_POINTS = 4000  # reference points carried per candidate (evenly strided)
CHANNELS = 11
N_SCALARS = 16
RANK_SCALAR = 11  # column of the scalars holding the candidate's hand-set rank (what the ranking rule weighs)
AGREE_D = 0.1  # two candidates agree when their mean point distance is below this share of d


@dataclass(frozen=True)
class CropWindow:
    """A square window of the query image, ``side`` pixels from ``(x0, y0)``, sampled at ``size`` cells."""

    x0: float
    y0: float
    side: float
    size: int = CROP_PX

    @property
    def scale(self) -> float:
        """Crop cells per query pixel."""
        return self.size / self.side

    def affine(self) -> np.ndarray:
        """2x3 map from query pixel coordinates to crop coordinates (for ``cv2.warpAffine``)."""
        s = self.scale
        return np.array([[s, 0.0, -s * self.x0], [0.0, s, -s * self.y0]])


def crop_window(mask: np.ndarray, size: int = CROP_PX, margin: float = CROP_MARGIN) -> CropWindow:
    """The square window around the mask's bounding box (pixel centres), grown by ``margin``."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        from sinref_app.errors import InvalidMaskError

        raise InvalidMaskError("query mask is empty")
    cx, cy = (xs.min() + xs.max()) / 2.0, (ys.min() + ys.max()) / 2.0
    side = max(float(max(xs.max() - xs.min(), ys.max() - ys.min()) + 1) * margin, 8.0)
    half_cell = 0.5 * side / size  # cell centres sit symmetrically about the box centre
    return CropWindow(cx - side / 2.0 + half_cell, cy - side / 2.0 + half_cell, side, size)


def project_to_crop(points_obj: np.ndarray, T_obj2cam: np.ndarray, intrinsics: CameraIntrinsics,
                    window: CropWindow) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rows, cols, z): the crop cell of each point in front of the camera, and its camera depth (m).

    Points behind the camera (z <= 1 mm) get row -1."""
    P = np.asarray(points_obj, np.float64) @ T_obj2cam[:3, :3].T + T_obj2cam[:3, 3]
    z = P[:, 2]
    ok = z > 1e-3
    zs = np.where(ok, z, 1.0)
    u = intrinsics.fx * P[:, 0] / zs + intrinsics.cx
    v = intrinsics.fy * P[:, 1] / zs + intrinsics.cy
    s = window.scale
    cols = np.rint(s * (u - window.x0)).astype(np.int64)
    rows = np.rint(s * (v - window.y0)).astype(np.int64)
    rows = np.where(ok, rows, -1)
    return rows, cols, z


def zbuffer(rows: np.ndarray, cols: np.ndarray, z: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """(index image (size, size) int64, -1 = empty; depth image, 0 = empty): the nearest point per cell."""
    inside = (rows >= 0) & (rows < size) & (cols >= 0) & (cols < size)
    idx = np.nonzero(inside)[0]
    cell = rows[idx] * size + cols[idx]
    order = np.lexsort((z[idx], cell))  # by cell, nearest first
    cell_sorted = cell[order]
    first = np.ones(len(order), bool)
    first[1:] = cell_sorted[1:] != cell_sorted[:-1]
    keep = idx[order[first]]
    index = np.full(size * size, -1, np.int64)
    index[cell_sorted[first]] = keep
    depth = np.zeros(size * size, np.float64)
    depth[cell_sorted[first]] = z[keep]
    return index.reshape(size, size), depth.reshape(size, size)


@dataclass(frozen=True)
class QueryCrop:
    """The query's channels in the crop (RGB, mask, depth) and what normalises the depths."""

    window: CropWindow
    rgb: np.ndarray  # (size, size, 3) float32 [0, 1]
    mask: np.ndarray  # (size, size) float32 {0, 1} (area share, thresholded at 0.5)
    depth_m: np.ndarray  # (size, size) float32, 0 = unknown
    z_med: float  # median query depth inside the mask, metres


def query_crop(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray, size: int = CROP_PX) -> QueryCrop:
    import cv2

    win = crop_window(mask, size)
    M = win.affine()
    img = rgb.astype(np.float32) / 255.0 if rgb.dtype == np.uint8 else rgb.astype(np.float32)
    # warpAffine does not area-average; blur by the cell's reach first when shrinking
    if win.scale < 0.5:
        img = cv2.GaussianBlur(img, (0, 0), 0.5 / win.scale)
    c_rgb = cv2.warpAffine(img, M, (size, size), flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
    m = (np.asarray(mask) > 0).astype(np.float32)
    c_mask = (cv2.warpAffine(m, M, (size, size), flags=cv2.INTER_LINEAR) >= 0.5).astype(np.float32)
    d = np.nan_to_num(np.asarray(depth_m, np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    c_depth = cv2.warpAffine(d, M, (size, size), flags=cv2.INTER_NEAREST)
    valid = (np.asarray(mask) > 0) & (d > 0)
    z_med = float(np.median(d[valid])) if np.any(valid) else float(np.median(d[d > 0])) if np.any(d > 0) else 1.0
    return QueryCrop(win, c_rgb, c_mask, c_depth, z_med)


@dataclass(frozen=True)
class ReferencePoints:
    """The reference's pixels in the object frame (metres) with colours in [0, 1] and its size ``d``."""

    points_obj: np.ndarray
    colors: np.ndarray
    diameter_m: float


def reference_points(reference, max_points: int = MAX_REF_POINTS) -> ReferencePoints:
    """Lift a :class:`ReferenceRecord`'s masked pixels into the object frame (evenly strided)."""
    pts, cols = reference.cloud_obj(min_points=1)
    step = max(1, int(np.ceil(len(pts) / max_points)))
    cols = np.asarray(cols, np.float32)
    if cols.max(initial=0.0) > 1.0:
        cols = cols / 255.0
    return ReferencePoints(np.asarray(pts[::step], np.float64), cols[::step], reference.diameter_m)


def pose_channels(ref: ReferencePoints, T_obj2cam: np.ndarray, query: QueryCrop,
                  intrinsics: CameraIntrinsics) -> np.ndarray:
    """(CHANNELS, size, size) float32 for one candidate pose (see the module docstring)."""
    size = query.window.size
    rows, cols, z = project_to_crop(ref.points_obj, T_obj2cam, intrinsics, query.window)
    index, depth = zbuffer(rows, cols, z, size)
    hit = index >= 0
    out = np.zeros((CHANNELS, size, size), np.float32)
    out[0:3] = query.rgb.transpose(2, 0, 1)
    out[3:6][:, hit] = ref.colors[index[hit]].T
    out[6] = query.mask
    out[7] = hit
    d = max(ref.diameter_m, 1e-3)
    qd = query.depth_m
    qk = qd > 0
    out[8] = np.where(qk, np.clip((qd - query.z_med) / d, -1, 1), 0)
    out[9] = np.where(hit, np.clip((depth - query.z_med) / d, -1, 1), 0)
    both = qk & hit
    out[10] = np.where(both, np.clip((qd - depth) / d, -1, 1), 0)
    return out


def pose_agreement(Ts: np.ndarray, points_obj: np.ndarray, diameter_m: float) -> np.ndarray:
    """(K, K) bool: candidates whose RMS distance over (a subsample of) ``points_obj`` is below ``AGREE_D x d``."""
    pts = points_obj[:: max(1, len(points_obj) // 200)]
    P = np.einsum("kij,nj->kni", Ts[:, :3, :3], pts) + Ts[:, None, :3, 3]  # (K, n, 3)
    flat = P.reshape(len(Ts), -1)
    sq = np.sum(flat**2, 1)
    d2 = np.maximum(sq[:, None] + sq[None] - 2 * flat @ flat.T, 0.0) / len(pts)
    return np.sqrt(d2) < AGREE_D * diameter_m


def pose_scalars(candidates: list[dict], agree: np.ndarray) -> np.ndarray:
    """(K, N_SCALARS) float32: per candidate the :class:`PoseScore` terms scaled to ~[0, 1], the
    hand-set rank (absolute, relative to the best, position) and the share of candidates agreeing."""
    K = len(candidates)
    out = np.zeros((K, N_SCALARS), np.float32)
    ranks = np.array([float(c["rank"]) for c in candidates])
    best = max(ranks.max(initial=0.0), 1e-6)
    w = ranks / best
    for k, c in enumerate(candidates):
        s = c["score"]
        n = max(s.n_points, 1)
        out[k] = (
            s.score, s.support / n, s.violations / n, s.expected / n, s.color, min(s.residual, 2.0) / 2.0,
            s.hull_violations / max(s.n_query, 1), min(s.keypoint_inliers, 40) / 40.0, s.view_prior,
            s.appearance_ncc, min(s.appearance_pixels, 1500) / 1500.0, ranks[k], w[k], k / 32.0,
            agree[k].sum() / K, float(np.sum(w * agree[k]) / max(np.sum(w), 1e-6)),
        )
    return out


def candidate_features(reference_pts: ReferencePoints, candidates: list[dict], rgb: np.ndarray, depth_m: np.ndarray,
                       intrinsics: CameraIntrinsics, mask: np.ndarray, size: int = CROP_PX) -> tuple[np.ndarray, np.ndarray]:
    """(images (K, CHANNELS, size, size) float32, scalars (K, N_SCALARS) float32) for a query's
    candidates (records of ``PoseEstimate.details["candidates"]``: ``rank``, ``T_obj2cam``, ``score``)."""
    crop = query_crop(rgb, depth_m, mask, size)
    imgs = np.stack([pose_channels(reference_pts, np.asarray(c["T_obj2cam"]), crop, intrinsics) for c in candidates])
    Ts = np.stack([np.asarray(c["T_obj2cam"], np.float64) for c in candidates])
    agree = pose_agreement(Ts, reference_pts.points_obj, reference_pts.diameter_m)
    return imgs, pose_scalars(candidates, agree)
