"""Synthetic ChArUco views at known poses (for tests, demos and wizard dry-runs).

The board image is warped into the camera with a homography ``H = K [r1 r2 t] A`` (``A`` maps
board-image pixels to board metres), then blurred and given Gaussian noise. Only pinhole cameras
(no distortion). Pixel convention as OpenCV: pixel centres at integers, so board x = 0 lies on
the left edge of board-image pixel ``margin``, i.e. at ``u = margin - 0.5``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from sinref_app.calibration.boards import BoardSpec
from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.charuco import render_board_image


@lru_cache(maxsize=8)
def _board_texture(board: BoardSpec, px_per_square: int, margin_px: int) -> NDArray[np.uint8]:
    img = render_board_image(board, px_per_square, margin_px)
    img.setflags(write=False)
    return img


@dataclass(frozen=True)
class RenderSettings:
    """Texture resolution, white margin (squares), background grey, blur sigma and noise (grey levels)."""

    px_per_square: int = 120
    margin_squares: float = 0.5
    background: int = 90
    blur_sigma_px: float = 0.7
    noise_sigma: float = 2.0


def render_board_view(board: BoardSpec, camera: CameraModel, T_board2cam: np.ndarray,
                      rng: np.random.Generator, settings: RenderSettings = RenderSettings()) -> NDArray[np.uint8]:
    """Grey uint8 image (H, W) of ``board`` seen at ``T_board2cam`` by a pinhole ``camera``."""
    if camera.dist:
        raise ValueError("render_board_view supports pinhole cameras without distortion only")
    pps = settings.px_per_square
    m = int(round(settings.margin_squares * pps))
    tex = _board_texture(board, pps, m)
    s = board.square_length_m / pps
    A = np.array([[s, 0, (0.5 - m) * s], [0, s, (0.5 - m) * s], [0, 0, 1.0]])
    T = np.asarray(T_board2cam, float)
    H = camera.K @ np.column_stack([T[:3, 0], T[:3, 1], T[:3, 3]]) @ A
    w, h = camera.intrinsics.width, camera.intrinsics.height
    # supersample 2x to anti-alias the warp, then area-average down
    S = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1.0]])
    big = cv2.warpPerspective(tex, S @ H, (2 * w, 2 * h), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=settings.background)
    # pixel-centre shift of the 2x grid: big pixel (2u + 0.5) is the centre of small pixel u
    img = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
    if settings.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), settings.blur_sigma_px)
    img += rng.normal(0.0, settings.noise_sigma, img.shape)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class SyntheticHandEye:
    """Ground truth and measured pairs of a simulated hand-eye session.

    ``X_true``/``Y_true`` follow :mod:`sinref_app.calibration.handeye` (eye-in-hand: T_cam2flange /
    T_board2base; eye-to-hand: T_cam2base / T_board2flange). ``T_board2cam`` are PnP estimates from
    rendered, noisy images; ``T_flange2base`` carry simulated robot noise.
    """

    setup: str
    board: BoardSpec
    camera: CameraModel
    X_true: NDArray[np.float64]
    Y_true: NDArray[np.float64]
    T_flange2base: tuple[NDArray[np.float64], ...]
    T_board2cam: tuple[NDArray[np.float64], ...]
    T_board2cam_true: tuple[NDArray[np.float64], ...]
    images: tuple[NDArray[np.uint8], ...]


def simulate_hand_eye(setup: str, board: BoardSpec, camera: CameraModel, X_true: np.ndarray, Y_true: np.ndarray,
                      n: int, *, seed: int = 0, robot_noise_m: float = 5e-5, robot_noise_rad: float = 1e-4,
                      settings: RenderSettings = RenderSettings(), **plan_kw) -> SyntheticHandEye:
    """Plan ``n`` poses, render the board at each, detect it and estimate its pose (PnP).

    The robot poses get Gaussian noise (``robot_noise_m`` per axis, ``robot_noise_rad`` rotation
    vector per axis) to mimic encoder/kinematic error.
    """
    from sinref_app.calibration.board_pose import estimate_board_pose
    from sinref_app.calibration.charuco import detect_board
    from sinref_app.calibration.pose_plan import plan_eye_in_hand, plan_eye_to_hand
    from sinref_app.geometry.transforms import make_T, rotvec_to_R

    rng = np.random.default_rng(seed)
    if setup == "eye-in-hand":
        plan = plan_eye_in_hand(Y_true, board, X_true, n, camera=camera, seed=seed, **plan_kw)
    elif setup == "eye-to-hand":
        plan = plan_eye_to_hand(X_true, board, Y_true, n, camera=camera, seed=seed, **plan_kw)
    else:
        raise ValueError(f"unknown setup {setup!r}")
    robot, meas, imgs = [], [], []
    for T_f, C in zip(plan.T_flange2base, plan.T_board2cam):
        img = render_board_view(board, camera, C, rng, settings)
        det = detect_board(img, board, camera.K, camera.dist_array)
        meas.append(estimate_board_pose(det, camera).T_board2cam)
        noise = make_T(rotvec_to_R(rng.normal(0, robot_noise_rad, 3)), rng.normal(0, robot_noise_m, 3))
        robot.append(T_f @ noise)
        imgs.append(img)
    return SyntheticHandEye(setup, board, camera, np.asarray(X_true, float), np.asarray(Y_true, float),
                            tuple(robot), tuple(meas), tuple(plan.T_board2cam), tuple(imgs))
