"""Board pose from a ChArUco detection: checks, PnP, refinement and reprojection error.

Convention: ``T_board2cam`` maps board-frame points (metres, current OpenCV board frame) into the
OpenCV camera frame (x right, y down, z forward, metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.charuco import CharucoDetection
from sinref_app.calibration.errors import BadGeometryError, CalibrationError, TooFewCornersError
from sinref_app.geometry.transforms import make_T

#: fewest corners accepted for a pose (PnP needs 4; 6 leaves a check on the fit)
MIN_CORNERS = 6
#: ratio of the 2nd to 1st singular value of the centred corner cloud below which corners are collinear
MIN_SPREAD_RATIO = 0.1


@dataclass(frozen=True)
class BoardPose:
    """Pose of the board in one image with its reprojection errors (pixels)."""

    T_board2cam: NDArray[np.float64]
    n_corners: int
    rms_px: float
    max_px: float
    errors_px: NDArray[np.float64]

    def to_dict(self) -> dict:
        return {"T_board2cam": self.T_board2cam.tolist(), "n_corners": self.n_corners,
                "rms_px": self.rms_px, "max_px": self.max_px}


def check_corner_geometry(detection: CharucoDetection, min_corners: int = MIN_CORNERS, what: str = "image") -> None:
    """Raise unless the corners are enough and span a 2-D area of the board.

    Raises
    ------
    TooFewCornersError, BadGeometryError
    """
    if detection.n_corners < min_corners:
        raise TooFewCornersError(
            f"{what}: only {detection.n_corners} ChArUco corners found, need at least {min_corners}")
    obj = detection.object_points_m[:, :2]
    s = np.linalg.svd(obj - obj.mean(axis=0), compute_uv=False)
    if s[0] <= 0 or s[1] / s[0] < MIN_SPREAD_RATIO:
        raise BadGeometryError(
            f"{what}: the {detection.n_corners} detected corners are (nearly) collinear"
            f" (spread ratio {s[1] / max(s[0], 1e-12):.3f} < {MIN_SPREAD_RATIO}); the pose is not determined")


def reprojection_errors(obj_m: np.ndarray, img_px: np.ndarray, T_board2cam: np.ndarray, camera: CameraModel) -> NDArray[np.float64]:
    """Per-point reprojection error (pixels) of board points under ``T_board2cam``."""
    rvec, _ = cv2.Rodrigues(np.asarray(T_board2cam, float)[:3, :3])
    proj, _ = cv2.projectPoints(np.asarray(obj_m, float).reshape(-1, 1, 3), rvec,
                                np.asarray(T_board2cam, float)[:3, 3].reshape(3, 1), camera.K, camera.dist_array)
    return np.linalg.norm(proj.reshape(-1, 2) - np.asarray(img_px, float).reshape(-1, 2), axis=1)


def estimate_board_pose(detection: CharucoDetection, camera: CameraModel, *, min_corners: int = MIN_CORNERS,
                        what: str = "image") -> BoardPose:
    """``T_board2cam`` by planar PnP (IPPE) refined with Levenberg-Marquardt.

    Raises
    ------
    TooFewCornersError, BadGeometryError
        from :func:`check_corner_geometry`.
    CalibrationError
        if PnP fails or puts the board behind the camera.
    """
    check_corner_geometry(detection, min_corners, what)
    if (detection.image_size[0], detection.image_size[1]) != (camera.intrinsics.width, camera.intrinsics.height):
        raise CalibrationError(
            f"{what}: image is {detection.image_size[0]}x{detection.image_size[1]} but the intrinsics are for"
            f" {camera.intrinsics.width}x{camera.intrinsics.height}")
    obj = detection.object_points_m.reshape(-1, 1, 3)
    img = detection.corners_px.reshape(-1, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist_array, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError(f"{what}: PnP failed for the board")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist_array, rvec, tvec)
    R, _ = cv2.Rodrigues(rvec)
    T = make_T(R, tvec.ravel())
    if T[2, 3] <= 0:
        raise CalibrationError(f"{what}: PnP puts the board behind the camera (z = {T[2, 3]:.3f} m)")
    err = reprojection_errors(detection.object_points_m, detection.corners_px, T, camera)
    err.setflags(write=False)
    T.setflags(write=False)
    return BoardPose(T_board2cam=T, n_corners=detection.n_corners, rms_px=float(np.sqrt(np.mean(err ** 2))),
                     max_px=float(err.max()), errors_px=err)
