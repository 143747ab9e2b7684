"""Camera intrinsics from ChArUco views (for cameras without factory intrinsics).

Convention: pixels (u, v); distortion in OpenCV order k1 k2 p1 p2 k3; board poses ``T_board2cam``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from sinref_app.calibration.board_pose import check_corner_geometry, reprojection_errors
from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.charuco import CharucoDetection
from sinref_app.calibration.errors import CalibrationError, MismatchedInputsError, TooFewPosesError
from sinref_app.geometry.transforms import make_T

MIN_VIEWS = 3


@dataclass(frozen=True)
class IntrinsicsResult:
    """Calibrated camera, overall RMS and per-view RMS reprojection error (pixels)."""

    camera: CameraModel
    rms_px: float
    per_view_rms_px: tuple[float, ...]
    T_board2cam: tuple[NDArray[np.float64], ...]
    n_views: int
    n_points: int

    def to_dict(self) -> dict:
        return {"camera": self.camera.to_dict(), "rms_px": self.rms_px,
                "per_view_rms_px": list(self.per_view_rms_px), "n_views": self.n_views, "n_points": self.n_points}


def calibrate_intrinsics(detections: Sequence[CharucoDetection], *, n_dist: int = 5, min_corners: int = 8,
                         names: Sequence[str] | None = None) -> IntrinsicsResult:
    """``cv2.calibrateCamera`` on the ChArUco corners of >= 3 views of one board.

    Views with too few or collinear corners are refused (not silently dropped) so the operator
    knows which image to retake. ``n_dist``: 0 (none), 4, 5 or 8 distortion terms.

    Raises
    ------
    TooFewPosesError, MismatchedInputsError, TooFewCornersError, BadGeometryError, CalibrationError
    """
    if len(detections) < MIN_VIEWS:
        raise TooFewPosesError(f"intrinsics need at least {MIN_VIEWS} board views, got {len(detections)}")
    names = list(names) if names is not None else [f"view {i}" for i in range(len(detections))]
    sizes = {d.image_size for d in detections}
    if len(sizes) != 1:
        raise MismatchedInputsError(f"all views must have the same image size, got {sorted(sizes)}")
    for d, n in zip(detections, names):
        check_corner_geometry(d, min_corners, n)
    w, h = sizes.pop()
    obj = [d.object_points_m.astype(np.float32).reshape(-1, 1, 3) for d in detections]
    img = [d.corners_px.astype(np.float32).reshape(-1, 1, 2) for d in detections]
    flags = 0
    if n_dist == 0:
        flags |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_FIX_K3 | cv2.CALIB_ZERO_TANGENT_DIST
    elif n_dist == 4:
        flags |= cv2.CALIB_FIX_K3
    elif n_dist == 8:
        flags |= cv2.CALIB_RATIONAL_MODEL
    elif n_dist != 5:
        raise ValueError(f"n_dist must be 0, 4, 5 or 8, got {n_dist}")
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), None, None, flags=flags)
    except cv2.error as e:
        raise CalibrationError(f"camera calibration failed: {e}") from e
    dist = np.asarray(dist, float).ravel()[: (8 if n_dist == 8 else 5)]
    if n_dist == 0:
        dist = np.zeros(0)
    try:
        camera = CameraModel.from_K(K, w, h, dist)
    except Exception as e:
        raise CalibrationError(f"camera calibration gave invalid intrinsics: {e}") from e
    poses, per_view = [], []
    for d, r, t in zip(detections, rvecs, tvecs):
        T = make_T(cv2.Rodrigues(r)[0], np.asarray(t).ravel())
        poses.append(T)
        e = reprojection_errors(d.object_points_m, d.corners_px, T, camera)
        per_view.append(float(np.sqrt(np.mean(e ** 2))))
    return IntrinsicsResult(camera=camera, rms_px=float(rms), per_view_rms_px=tuple(per_view),
                            T_board2cam=tuple(poses), n_views=len(detections),
                            n_points=int(sum(d.n_corners for d in detections)))
