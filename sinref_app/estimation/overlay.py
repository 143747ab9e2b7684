"""Pose overlays: the posed reference points and the annotated box drawn over the query image."""

from __future__ import annotations

import itertools

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics, project_points
from sinref_app.geometry.transforms import apply_T


def box_corners(box_size_m: np.ndarray) -> np.ndarray:
    """(8, 3) corners of a box of full side lengths ``box_size_m`` centred at the origin."""
    h = np.asarray(box_size_m, dtype=float) / 2
    return np.array([[sx * h[0], sy * h[1], sz * h[2]] for sx, sy, sz in itertools.product((-1, 1), repeat=3)])


def draw_pose_overlay(
    rgb: np.ndarray,
    intrinsics: CameraIntrinsics,
    T_obj2cam: np.ndarray,
    points_obj: np.ndarray,
    box_size_m: np.ndarray | None = None,
    box_center_obj: np.ndarray | None = None,
    color=(0, 255, 0),
) -> np.ndarray:
    """Copy of ``rgb`` with the object-frame ``points_obj`` and optional box drawn at ``T_obj2cam``,
    plus the object axes (x red, y green, z blue)."""
    import cv2

    img = np.ascontiguousarray(rgb.copy())
    uv = project_points(apply_T(T_obj2cam, points_obj), intrinsics)
    ok = np.all(np.isfinite(uv), axis=1)
    for u, v in uv[ok].astype(int)[:: max(1, ok.sum() // 1500)]:
        if 0 <= u < img.shape[1] and 0 <= v < img.shape[0]:
            cv2.circle(img, (int(u), int(v)), 1, color, -1)
    if box_size_m is not None:
        c = np.zeros(3) if box_center_obj is None else np.asarray(box_center_obj, float)
        corners = box_corners(box_size_m) + c
        cuv = project_points(apply_T(T_obj2cam, corners), intrinsics)
        if np.all(np.isfinite(cuv)):
            for i, j in itertools.combinations(range(8), 2):
                if bin(i ^ j).count("1") == 1:  # corners differing in one coordinate share an edge
                    cv2.line(img, tuple(int(x) for x in cuv[i]), tuple(int(x) for x in cuv[j]), color, 1, cv2.LINE_AA)
    L = float(np.linalg.norm(box_size_m)) / 3 if box_size_m is not None else 0.05
    axes = project_points(apply_T(T_obj2cam, np.array([[0, 0, 0], [L, 0, 0], [0, L, 0], [0, 0, L]])), intrinsics)
    if np.all(np.isfinite(axes)):
        o = tuple(int(x) for x in axes[0])
        for k, col in zip(range(1, 4), [(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
            cv2.line(img, o, tuple(int(x) for x in axes[k]), col, 2, cv2.LINE_AA)
    return img
