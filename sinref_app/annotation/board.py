"""Board pose of the annotated frame with the calibration code, failures as annotator errors."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.calibration.board_pose import MIN_CORNERS, estimate_board_pose
from sinref_app.calibration.boards import BoardSpec
from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.charuco import detect_board
from sinref_app.calibration.errors import BadGeometryError, NoBoardError, TooFewCornersError
from sinref_app.errors import BoardNotVisibleError, CalibrationError
from sinref_app.geometry.camera import CameraIntrinsics

#: corners a pose needs: the calibration code's minimum (PnP needs 4; 6 leaves a check on the fit)
MIN_BOARD_CORNERS = MIN_CORNERS
#: a board pose fitting worse than this is refused (wrong intrinsics or a misdetection)
MAX_BOARD_RMS_PX = 2.0


@dataclass(frozen=True)
class BoardObservation:
    """``T_board2cam`` (metres, OpenCV board frame) of the annotated frame and its fit quality."""

    board: BoardSpec
    T_board2cam: np.ndarray
    n_corners: int
    rms_px: float

    def to_dict(self) -> dict:
        return {"board": self.board.name, "T_board2cam": np.asarray(self.T_board2cam).tolist(),
                "n_corners": self.n_corners, "rms_px": self.rms_px}


def observe_board(rgb: np.ndarray, intrinsics: CameraIntrinsics, board: BoardSpec,
                  dist: tuple[float, ...] = ()) -> BoardObservation:
    """Detect ``board`` in ``rgb`` and estimate its pose.

    Raises
    ------
    BoardNotVisibleError
        no board, too few corners, corners collinear, or a poor fit; the message says which.
    """
    cam = CameraModel(intrinsics, tuple(dist))
    try:
        det = detect_board(rgb, board, cam.K, cam.dist_array, what="annotated frame")
        pose = estimate_board_pose(det, cam, min_corners=MIN_BOARD_CORNERS, what="annotated frame")
    except (NoBoardError, TooFewCornersError, BadGeometryError) as e:
        raise BoardNotVisibleError(f"{e}; put the object on the board {board.name!r} with most of the board in view") from e
    except CalibrationError as e:
        raise BoardNotVisibleError(f"board pose failed: {e}") from e
    if pose.rms_px > MAX_BOARD_RMS_PX:
        raise BoardNotVisibleError(
            f"board {board.name!r} found but its pose fits poorly ({pose.rms_px:.1f} px rms > {MAX_BOARD_RMS_PX});"
            " check the intrinsics and the board definition")
    return BoardObservation(board, np.array(pose.T_board2cam), pose.n_corners, pose.rms_px)
