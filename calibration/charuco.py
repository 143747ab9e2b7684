"""The ONLY module that touches ``cv2.aruco`` (its API changed in OpenCV 4.7; we need >= 4.8).

Board images, ChArUco detection and drawing. Everything else in the calibration package works on
the plain arrays in :class:`CharucoDetection`.

Convention
----------
Pixels ``(u, v)`` = (column, row), OpenCV sub-pixel convention. Object points are in the current
OpenCV board frame of :mod:`sinref_app.calibration.boards`, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from sinref_app.calibration.boards import BoardSpec
from sinref_app.calibration.errors import BoardDefinitionError, NoBoardError

_MIN_CV = (4, 8)


def _check_opencv() -> None:
    major, minor = (int(x) for x in cv2.__version__.split(".")[:2])
    if (major, minor) < _MIN_CV:  # 4.7.0 matchImagePoints returns marker corners (opencv PR #23138)
        raise RuntimeError(f"OpenCV >= 4.8 is required for ChArUco, found {cv2.__version__}")


@lru_cache(maxsize=32)
def cv_board(spec: BoardSpec) -> "cv2.aruco.CharucoBoard":
    """The OpenCV board object of ``spec`` (cached; lengths in metres)."""
    _check_opencv()
    dict_id = getattr(cv2.aruco, spec.dictionary, None)
    if dict_id is None:
        raise BoardDefinitionError(f"OpenCV has no ArUco dictionary {spec.dictionary!r}")
    dictionary = cv2.aruco.getPredefinedDictionary(dict_id)
    board = cv2.aruco.CharucoBoard((spec.squares_x, spec.squares_y), spec.square_length_m,
                                   spec.marker_length_m, dictionary)
    board.setLegacyPattern(bool(spec.legacy_pattern))
    return board


def render_board_image(spec: BoardSpec, px_per_square: int, margin_px: int = 0) -> NDArray[np.uint8]:
    """Grey uint8 image of the board, ``px_per_square`` pixels per square, white margin ``margin_px``.

    The chessboard occupies exactly ``squares * px_per_square`` pixels, so printing at
    ``px_per_square / square_length_m`` pixels per metre gives the true size.
    """
    if px_per_square < 8:
        raise ValueError(f"px_per_square must be >= 8, got {px_per_square}")
    w = spec.squares_x * px_per_square + 2 * margin_px
    h = spec.squares_y * px_per_square + 2 * margin_px
    img = cv_board(spec).generateImage((w, h), marginSize=margin_px, borderBits=1)
    return np.ascontiguousarray(img, dtype=np.uint8)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class CharucoDetection:
    """ChArUco detection in one image.

    corner_ids (N,) int, corners_px (N, 2) float64, object_points_m (N, 3) board frame metres,
    marker_ids (M,) int, marker_corners_px (M, 4, 2), image_size (width, height) pixels.
    """

    board: BoardSpec
    image_size: tuple[int, int]
    corner_ids: NDArray[np.int64]
    corners_px: NDArray[np.float64]
    object_points_m: NDArray[np.float64]
    marker_ids: NDArray[np.int64]
    marker_corners_px: NDArray[np.float64]

    @property
    def n_corners(self) -> int:
        return int(self.corner_ids.size)

    @property
    def n_markers(self) -> int:
        return int(self.marker_ids.size)

    @property
    def is_full_board(self) -> bool:
        """Every ChArUco corner and every marker found."""
        return self.n_corners == self.board.n_corners and self.n_markers == self.board.n_markers

    def summary(self) -> dict:
        return {"corners": self.n_corners, "corners_total": self.board.n_corners,
                "markers": self.n_markers, "markers_total": self.board.n_markers,
                "image_size": list(self.image_size)}


def _to_grey(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_RGBA2GRAY)
    raise ValueError(f"image must be (H, W) or (H, W, 3|4), got shape {img.shape}")


def _object_points(board, ch_corners, ids: np.ndarray) -> np.ndarray:
    """Board-frame points of the detected corners via ``matchImagePoints``, checked against the layout.

    OpenCV 4.7.0 returned marker corners here (PR #23138); the chessboard layout indexed by id is
    always right, so it wins whenever the two disagree.
    """
    layout = np.asarray(board.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)[ids]
    obj, _img = board.matchImagePoints(ch_corners, ids.reshape(-1, 1).astype(np.int32))
    obj = np.asarray(obj, dtype=np.float64).reshape(-1, 3) if obj is not None else np.zeros((0, 3))
    if obj.shape == layout.shape and np.allclose(obj, layout, atol=1e-6):
        return obj
    return layout


def detect_board(
    image: np.ndarray,
    spec: BoardSpec,
    camera_matrix: np.ndarray | None = None,
    dist_coeffs: np.ndarray | None = None,
    *,
    require: bool = True,
    what: str = "image",
) -> CharucoDetection:
    """Detect the ChArUco board ``spec`` in an RGB or grey uint8 image.

    With a camera matrix, OpenCV interpolates corners with the board pose (more robust under
    distortion). Object points come from ``board.matchImagePoints``, checked against
    ``board.getChessboardCorners()[ids]`` (which also works around the 4.7 bug).

    Raises
    ------
    NoBoardError
        if ``require`` and no ChArUco corner was found; the message says whether any marker of the
        dictionary was seen (none at all usually means a wrong dictionary / board definition).
    """
    grey = _to_grey(image)
    board = cv_board(spec)
    charuco_params = cv2.aruco.CharucoParameters()
    if camera_matrix is not None:
        charuco_params.cameraMatrix = np.asarray(camera_matrix, dtype=np.float64).reshape(3, 3)
        charuco_params.distCoeffs = (np.zeros(5) if dist_coeffs is None
                                     else np.asarray(dist_coeffs, dtype=np.float64).ravel())
    charuco_params.tryRefineMarkers = True
    detector = cv2.aruco.CharucoDetector(board, charuco_params, cv2.aruco.DetectorParameters(),
                                         cv2.aruco.RefineParameters())
    ch_corners, ch_ids, m_corners, m_ids = detector.detectBoard(grey)
    if ch_ids is None or len(ch_ids) == 0:
        ids = np.zeros(0, dtype=np.int64)
        corners = np.zeros((0, 2))
    else:
        ids = np.asarray(ch_ids, dtype=np.int64).ravel()
        corners = np.asarray(ch_corners, dtype=np.float64).reshape(-1, 2)
    if m_ids is None or len(m_ids) == 0:
        mids = np.zeros(0, dtype=np.int64)
        mcorners = np.zeros((0, 4, 2))
    else:
        mids = np.asarray(m_ids, dtype=np.int64).ravel()
        mcorners = np.asarray(m_corners, dtype=np.float64).reshape(-1, 4, 2)
    if require and ids.size == 0:
        if mids.size == 0:
            raise NoBoardError(f"{what}: no ChArUco board found (no {spec.dictionary} marker visible;"
                               f" wrong board definition or board not in view?)")
        raise NoBoardError(f"{what}: {mids.size} {spec.dictionary} markers but no ChArUco corner of board"
                           f" {spec.name!r} ({spec.squares_x}x{spec.squares_y}); wrong board size or legacy pattern?")
    obj = _object_points(board, ch_corners, ids) if ids.size else np.zeros((0, 3))
    return CharucoDetection(
        board=spec, image_size=(int(grey.shape[1]), int(grey.shape[0])), corner_ids=_frozen(ids),
        corners_px=_frozen(corners), object_points_m=_frozen(obj), marker_ids=_frozen(mids),
        marker_corners_px=_frozen(mcorners),
    )


def draw_detection(
    image: np.ndarray,
    detection: CharucoDetection,
    T_board2cam: np.ndarray | None = None,
    camera_matrix: np.ndarray | None = None,
    dist_coeffs: np.ndarray | None = None,
    axis_length_m: float | None = None,
) -> NDArray[np.uint8]:
    """Copy of the RGB image with markers, corners and (given a pose and camera) the board axes.

    Axes: x red, y green, z blue (drawn in RGB order), length defaults to two squares.
    """
    img = np.asarray(image)
    out = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR) if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    if detection.n_markers:
        cv2.aruco.drawDetectedMarkers(out, list(detection.marker_corners_px.astype(np.float32).reshape(-1, 1, 4, 2)),
                                      detection.marker_ids.reshape(-1, 1).astype(np.int32))
    if detection.n_corners:
        cv2.aruco.drawDetectedCornersCharuco(out, detection.corners_px.astype(np.float32).reshape(-1, 1, 2),
                                             detection.corner_ids.reshape(-1, 1).astype(np.int32), (0, 255, 255))
    if T_board2cam is not None and camera_matrix is not None:
        T = np.asarray(T_board2cam, dtype=np.float64)
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        length = axis_length_m or 2 * detection.board.square_length_m
        cv2.drawFrameAxes(out, np.asarray(camera_matrix, float).reshape(3, 3),
                          np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, float).ravel(),
                          rvec, T[:3, 3].reshape(3, 1), length, 2)
    return cv2.cvtColor(out, cv2.COLOR_BGR2RGB)
