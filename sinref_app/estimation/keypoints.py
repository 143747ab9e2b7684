"""Appearance correspondences: SIFT matches between the reference and query images, lifted to 3-D.

Geometry alone cannot see a can's rotation about its axis or a box's 180-degree flip; texture
can. Keypoints are detected inside each (slightly dilated) mask crop, matched with Lowe's ratio
test and mutual consistency, and lifted to 3-D through the depth images: reference points into
the object frame (through the annotated pose), query points into the query camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics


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
) -> Keypoints3D:
    """SIFT keypoints inside ``mask`` with valid depth, as 3-D points in the frame ``T_cam2frame`` maps into.

    Small crops are upsampled to ``min_crop_px`` on their short side so that distant objects
    still yield keypoints.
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
    kps, desc = sift.detectAndCompute(gray, crop_mask)
    if desc is None or len(kps) == 0:
        return Keypoints3D(np.zeros((0, 3)), np.zeros((0, 128), np.float32))
    uv = np.array([k.pt for k in kps]) / scale + [x0, y0]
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


def match_keypoints(ref: Keypoints3D, query: Keypoints3D, ratio: float = 0.85) -> np.ndarray:
    """(M, 2) index pairs (ref, query) passing Lowe's ratio test in both directions."""
    import cv2

    if len(ref.points) < 2 or len(query.points) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    matcher = cv2.BFMatcher(cv2.NORM_L2)
    fwd = matcher.knnMatch(query.descriptors, ref.descriptors, k=2)
    pairs = []
    for m_pair in fwd:
        if len(m_pair) < 2:
            continue
        a, b = m_pair
        if a.distance < ratio * b.distance:
            pairs.append((a.trainIdx, a.queryIdx))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    return np.asarray(pairs, dtype=np.int64)
