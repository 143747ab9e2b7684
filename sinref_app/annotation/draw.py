"""Image overlays of the annotation (OpenCV, Qt-free): projected box, object axes, mask tint."""

from __future__ import annotations

import cv2
import numpy as np

from sinref_app.annotation.box import BOX_EDGES, Box
from sinref_app.geometry.camera import CameraIntrinsics, project_points
from sinref_app.geometry.transforms import apply_T


def draw_annotation(rgb: np.ndarray, intrinsics: CameraIntrinsics, T_board2cam: np.ndarray, box: Box,
                    mask: np.ndarray | None = None, color=(255, 210, 0)) -> np.ndarray:
    """Copy of ``rgb`` with the mask tinted, the box's 12 edges (top face brighter) and the object
    axes at the box centre (x red, y green, z blue, half the box's sides long)."""
    img = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    if mask is not None and mask.any():
        tint = img[mask].astype(np.float32) * 0.6 + np.array([0, 90, 255], np.float32) * 0.4
        img[mask] = tint.astype(np.uint8)
    T = box.T_obj2cam(T_board2cam)
    corners = apply_T(T, box.corners_obj())
    uv = project_points(corners, intrinsics)
    lw = max(1, int(round(intrinsics.width / 320)))
    for a, b in BOX_EDGES:
        if np.isfinite(uv[[a, b]]).all():
            top = (a & 4) and (b & 4)
            cv2.line(img, tuple(np.round(uv[a]).astype(int)), tuple(np.round(uv[b]).astype(int)),
                     (255, 255, 255) if top else color, lw, cv2.LINE_AA)
    h = box.size / 2
    axes = apply_T(T, np.array([[0, 0, 0], [h[0], 0, 0], [0, h[1], 0], [0, 0, h[2]]]))
    a_uv = project_points(axes, intrinsics)
    if np.isfinite(a_uv).all():
        o = tuple(np.round(a_uv[0]).astype(int))
        for k, col in zip((1, 2, 3), ((255, 40, 40), (40, 220, 40), (60, 120, 255))):
            cv2.line(img, o, tuple(np.round(a_uv[k]).astype(int)), col, lw + 1, cv2.LINE_AA)
    return img
