"""Folder-level calibration workflows shared by the CLI and the app's wizard.

Images and robot poses pair by file stem: ``images/7.png`` goes with ``poses/7.yaml`` (or
``7.json``). Views whose board cannot be used (no board, too few or collinear corners) are skipped
and reported; the calibration fails only if too few usable views remain.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sinref_app.calibration.board_pose import MIN_CORNERS, BoardPose, estimate_board_pose
from sinref_app.calibration.boards import BoardSpec
from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.charuco import CharucoDetection, detect_board
from sinref_app.calibration.errors import MismatchedInputsError, TooFewPosesError
from sinref_app.calibration.handeye import HandEyeResult, calibrate_hand_eye
from sinref_app.calibration.intrinsics import IntrinsicsResult
from sinref_app.calibration.pose_files import read_pose_file
from sinref_app.calibration.store import make_record
from sinref_app.calibration.tcp import TcpResult
from sinref_app.errors import CalibrationError, MissingFileError
from sinref_app.io.images import read_rgb

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
POSE_SUFFIXES = (".yaml", ".yml", ".json")


def _natural_key(p: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", p.stem)]


def list_files(folder: str | os.PathLike, suffixes: Sequence[str], what: str) -> list[Path]:
    """Files with ``suffixes`` in ``folder`` (natural order), or the single file given."""
    f = Path(folder)
    if f.is_file():
        return [f]
    if not f.is_dir():
        raise MissingFileError(f"{what} folder not found: {f}")
    files = sorted((p for p in f.iterdir() if p.suffix.lower() in suffixes), key=_natural_key)
    if not files:
        raise MissingFileError(f"no {what} ({', '.join(suffixes)}) in {f}")
    return files


@dataclass(frozen=True)
class View:
    """One image's detection and pose, or the reason it was skipped."""

    name: str
    detection: CharucoDetection | None
    pose: BoardPose | None
    skipped: str = ""


def detect_views(images: Sequence[Path], board: BoardSpec, camera: CameraModel | None, *,
                 min_corners: int = MIN_CORNERS, progress: Callable[[float, str], None] | None = None) -> list[View]:
    """Detect the board (and its pose when ``camera`` is given) in every image; keep failures as skips.

    Raises
    ------
    IntrinsicsError
        if an image does not have the camera's size.
    """
    out = []
    for k, p in enumerate(images):
        img = read_rgb(p)
        if camera is not None:  # intrinsics for another resolution: an input error, not a skipped view
            camera.intrinsics.check_image(img, p.name)
        try:
            det = detect_board(img, board, None if camera is None else camera.K,
                               None if camera is None else camera.dist_array, what=p.name)
            pose = estimate_board_pose(det, camera, min_corners=min_corners, what=p.name) if camera else None
            out.append(View(p.name, det, pose))
        except CalibrationError as e:
            out.append(View(p.name, None, None, str(e)))
        if progress:
            progress((k + 1) / len(images), p.name)
    return out


def pair_images_and_poses(images_dir: str | os.PathLike, poses_dir: str | os.PathLike) -> list[tuple[Path, Path]]:
    """Pair image and pose files by stem; raises :class:`MismatchedInputsError` on any unpaired file."""
    imgs = {p.stem: p for p in list_files(images_dir, IMAGE_SUFFIXES, "images")}
    poses = {p.stem: p for p in list_files(poses_dir, POSE_SUFFIXES, "pose files")}
    only_i = sorted(set(imgs) - set(poses))
    only_p = sorted(set(poses) - set(imgs))
    if only_i or only_p:
        raise MismatchedInputsError(
            f"{len(imgs)} images but {len(poses)} pose files; unpaired images: {only_i[:5] or 'none'},"
            f" unpaired poses: {only_p[:5] or 'none'}")
    keys = sorted(imgs, key=lambda s: _natural_key(Path(s)))
    return [(imgs[k], poses[k]) for k in keys]


def handeye_from_folders(images_dir, poses_dir, board: BoardSpec, camera: CameraModel, setup: str, *,
                         methods: Sequence[str] | None = None, min_corners: int = MIN_CORNERS,
                         progress: Callable[[float, str], None] | None = None) -> tuple[HandEyeResult, list[View]]:
    """Detect the board in every image, pair with the robot poses, run :func:`calibrate_hand_eye`."""
    pairs = pair_images_and_poses(images_dir, poses_dir)
    robot = [read_pose_file(pp) for _, pp in pairs]
    views = detect_views([ip for ip, _ in pairs], board, camera, min_corners=min_corners, progress=progress)
    used = [(T, v) for T, v in zip(robot, views) if v.pose is not None]
    if len(used) < 3:
        reasons = "; ".join(v.skipped for v in views if v.skipped)[:300]
        raise TooFewPosesError(f"only {len(used)} of {len(views)} views have a usable board (need 3): {reasons}")
    kw = {} if methods is None else {"methods": methods}
    res = calibrate_hand_eye([T for T, _ in used], [v.pose.T_board2cam for _, v in used], setup,
                             board_points_m=board.corner_points(), pair_names=[v.name for _, v in used], **kw)
    return res, views


def handeye_record(res: HandEyeResult, inputs: dict) -> dict:
    d = res.to_dict()
    result = {"setup": res.setup, "method": res.method, res.x_name: res.X, res.y_name: res.Y}
    residuals = {**d["residuals"], "per_pair": d["per_pair"], "candidates": d["candidates"]}
    return make_record("hand_eye", result, residuals, {**inputs, "n_pairs": res.n_pairs, "motion": d["motion"]},
                       res.warnings)


def tcp_record(res: TcpResult, inputs: dict) -> dict:
    d = res.to_dict()
    result = {k: d[k] for k in ("T_flange2tool", "T_tool2flange", "tool_point_flange_m", "fixed_point_base_m",
                                "orientation_source")}
    residuals = {k: d[k] for k in ("residuals_mm", "rms_mm", "max_mm", "condition", "max_rotation_deg")}
    return make_record("tcp", result, residuals, inputs)


def intrinsics_record(res: IntrinsicsResult, inputs: dict) -> dict:
    d = res.to_dict()
    return make_record("intrinsics", {"camera": d["camera"]},
                       {"rms_px": d["rms_px"], "per_view_rms_px": d["per_view_rms_px"]},
                       {**inputs, "n_views": d["n_views"], "n_points": d["n_points"]})


def view_summary(views: Sequence[View]) -> list[dict]:
    out = []
    for v in views:
        d: dict = {"image": v.name}
        if v.detection is not None:
            d.update(v.detection.summary())
            d["full_board"] = v.detection.is_full_board
        if v.pose is not None:
            d.update({"rms_px": v.pose.rms_px, "max_px": v.pose.max_px,
                      "T_board2cam": np.asarray(v.pose.T_board2cam).tolist()})
        if v.skipped:
            d["skipped"] = v.skipped
        out.append(d)
    return out
