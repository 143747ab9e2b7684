"""Pose-sampling plan for the hand-eye wizard: N robot poses around the board within limits.

Convention: all poses ``T_a2b`` in metres. Eye-in-hand plans place the *camera* on a spherical cap
in front of the board (looking at its centre, varied tilt and roll about the optical axis) and
return the flange poses ``T_flange2base = T_cam2base @ inv(T_cam2flange)``. Eye-to-hand plans
place the *board* in front of the fixed camera and return
``T_flange2base = T_board2base @ inv(T_board2flange)``.

The plan is a proposal: the robot controller's own safety limits and the operator's confirmation
still apply to every move (see the drivers' safety layer).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.calibration.boards import BoardSpec
from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.errors import CalibrationError
from sinref_app.calibration.handeye import MotionStats, motion_stats
from sinref_app.geometry.transforms import apply_T, check_T, compose, invert_T, look_at, make_T, rotvec_to_R


@dataclass(frozen=True)
class WorkspaceLimits:
    """Axis-aligned box in the robot base frame (metres) that the flange origin must stay inside."""

    xyz_min: tuple[float, float, float]
    xyz_max: tuple[float, float, float]

    def __post_init__(self) -> None:
        if any(a >= b for a, b in zip(self.xyz_min, self.xyz_max)):
            raise ValueError(f"workspace limits need min < max on every axis, got {self.xyz_min} / {self.xyz_max}")

    def contains(self, p: ArrayLike) -> bool:
        p = np.asarray(p, float).ravel()
        return bool(np.all(p >= self.xyz_min) and np.all(p <= self.xyz_max))


@dataclass(frozen=True)
class PosePlan:
    """Proposed flange poses, the matching camera (or board) poses and the plan's motion diversity."""

    setup: str
    T_flange2base: tuple[NDArray[np.float64], ...]
    T_board2cam: tuple[NDArray[np.float64], ...]
    motion: MotionStats
    n_rejected: int

    def to_dict(self) -> dict:
        return {"setup": self.setup, "T_flange2base": [T.tolist() for T in self.T_flange2base],
                "T_board2cam_expected": [T.tolist() for T in self.T_board2cam],
                "motion": self.motion.to_dict(), "n_rejected": self.n_rejected}


def _visible(camera: CameraModel | None, T_board2cam: np.ndarray, board: BoardSpec, margin_px: float) -> bool:
    if camera is None:
        return True
    w, h = board.size_m
    outline = np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], float)
    pc = apply_T(T_board2cam, outline)
    if np.any(pc[:, 2] <= 0.05):
        return False
    K = camera.K
    uv = (pc[:, :2] / pc[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    i = camera.intrinsics
    return bool(np.all(uv >= margin_px) and np.all(uv[:, 0] <= i.width - margin_px) and np.all(uv[:, 1] <= i.height - margin_px))


def _cap_directions(n: int, max_tilt_rad: float, rng: np.random.Generator) -> list[tuple[float, float]]:
    """(tilt, azimuth) pairs spread over a cap by a golden-angle spiral with a random phase."""
    phase = rng.uniform(0, 2 * np.pi)
    out = []
    for k in range(n):
        f = (k + 0.5) / n
        tilt = max_tilt_rad * np.sqrt(f)  # equal-area in the cap's projection
        out.append((tilt, phase + k * np.pi * (3 - np.sqrt(5))))
    return out


def _candidate_order(n: int, n_try: int, rng: np.random.Generator) -> list[int]:
    """Indices into an ``n_try``-point spiral: ``n`` evenly spread ones first, then the rest shuffled.

    Taking the spiral in order would give ``n`` small tilts only (it starts at the cap's centre).
    """
    first = sorted({min(n_try - 1, int((j + 0.5) * n_try / n)) for j in range(n)})
    rest = [i for i in range(n_try) if i not in set(first)]
    rng.shuffle(rest)
    return first + rest


def plan_eye_in_hand(T_board2base: ArrayLike, board: BoardSpec, T_cam2flange: ArrayLike, n: int, *,
                     distance_m: tuple[float, float] = (0.35, 0.6), max_tilt_deg: float = 35.0,
                     max_roll_deg: float = 60.0, limits: WorkspaceLimits | None = None,
                     camera: CameraModel | None = None, margin_px: float = 20.0, seed: int = 0) -> PosePlan:
    """Propose ``n`` flange poses that look at the fixed board from varied directions.

    Raises
    ------
    CalibrationError
        if fewer than ``n`` poses satisfy the limits and the visibility check.
    """
    Y = check_T(T_board2base)
    X = check_T(T_cam2flange)
    if n < 3:
        raise ValueError(f"a plan needs n >= 3 poses, got {n}")
    rng = np.random.default_rng(seed)
    centre = apply_T(Y, board.centre_m())[0]
    normal = -Y[:3, 2]  # board z points into the board: the camera sits on the -z side
    up_hint = Y[:3, 1] * -1.0
    n_try = max(20 * n, 200)
    flanges, cams, rejected = [], [], 0
    dirs = _cap_directions(n_try, np.radians(max_tilt_deg), rng)
    for k in _candidate_order(n, n_try, rng):
        tilt, az = dirs[k]
        if len(flanges) == n:
            break
        # direction on the cap around the board normal
        a = Y[:3, 0] * np.cos(az) + Y[:3, 1] * np.sin(az)
        d = np.cos(tilt) * normal + np.sin(tilt) * a
        dist = rng.uniform(*distance_m)
        T_cam2base = look_at(centre + dist * d, centre, up=up_hint)
        roll = np.radians(max_roll_deg) * np.sin(1.7 * k + rng.uniform(0, 0.5))
        T_cam2base = T_cam2base @ make_T(rotvec_to_R([0, 0, roll]), [0, 0, 0])
        T_f = T_cam2base @ invert_T(X)
        C = invert_T(T_cam2base) @ Y
        if (limits is not None and not limits.contains(T_f[:3, 3])) or not _visible(camera, C, board, margin_px):
            rejected += 1
            continue
        flanges.append(T_f)
        cams.append(C)
    if len(flanges) < n:
        raise CalibrationError(
            f"only {len(flanges)} of {n} planned poses fit the workspace limits and keep the board in view;"
            " widen the limits, the distance range or the tilt")
    return PosePlan("eye-in-hand", tuple(flanges), tuple(cams), motion_stats(flanges), rejected)


def plan_eye_to_hand(T_cam2base: ArrayLike, board: BoardSpec, T_board2flange: ArrayLike, n: int, *,
                     distance_m: tuple[float, float] = (0.5, 0.9), max_tilt_deg: float = 35.0,
                     max_offaxis_deg: float = 8.0, max_roll_deg: float = 60.0,
                     limits: WorkspaceLimits | None = None, camera: CameraModel | None = None,
                     margin_px: float = 20.0, seed: int = 0) -> PosePlan:
    """Propose ``n`` flange poses that show the wrist-mounted board to the fixed camera.

    Raises
    ------
    CalibrationError
        if fewer than ``n`` poses satisfy the limits and the visibility check.
    """
    Tc = check_T(T_cam2base)
    Z = check_T(T_board2flange)
    if n < 3:
        raise ValueError(f"a plan needs n >= 3 poses, got {n}")
    rng = np.random.default_rng(seed)
    n_try = max(20 * n, 200)
    offs = _cap_directions(n_try, np.radians(max_offaxis_deg), rng)
    tilts = _cap_directions(n_try, np.radians(max_tilt_deg), np.random.default_rng(seed + 1))
    flanges, cams, rejected = [], [], 0
    c_board = board.centre_m()
    for k in _candidate_order(n, n_try, rng):
        if len(flanges) == n:
            break
        (oa, oaz), (tl, taz) = offs[k], tilts[(k * 7) % n_try]
        dirc = np.array([np.sin(oa) * np.cos(oaz), np.sin(oa) * np.sin(oaz), np.cos(oa)])
        centre_cam = rng.uniform(*distance_m) * dirc
        # board facing the camera (board z along the viewing ray), then tilted and rolled
        T_view = look_at(np.zeros(3), centre_cam, up=(0.0, -1.0, 0.0))  # z along the ray
        R = T_view[:3, :3] @ rotvec_to_R([np.sin(taz) * tl, np.cos(taz) * tl, 0.0]) \
            @ rotvec_to_R([0, 0, np.radians(max_roll_deg) * np.sin(1.3 * k)])
        C = make_T(R, centre_cam - R @ c_board)
        T_board2base = Tc @ C
        T_f = compose(T_board2base, invert_T(Z))
        if (limits is not None and not limits.contains(T_f[:3, 3])) or not _visible(camera, C, board, margin_px):
            rejected += 1
            continue
        flanges.append(T_f)
        cams.append(C)
    if len(flanges) < n:
        raise CalibrationError(
            f"only {len(flanges)} of {n} planned poses fit the workspace limits and keep the board in view;"
            " widen the limits, the distance range or the tilt")
    return PosePlan("eye-to-hand", tuple(flanges), tuple(cams), motion_stats(flanges), rejected)
