"""Calibration wizards of the operator app, Qt-free: live board detection, hand-eye, TCP, intrinsics.

The window (``sinref_app.ui.calibration_section``) calls these on worker threads; the CLI and the
tests can call them directly. Every robot motion goes through the session's
:class:`~sinref_app.drivers.safety.SafeRobot` (its confirmation callback asks the operator before
each move). Frames: ``T_a2b`` maps points of frame a into frame b, metres and radians.

Hand-eye (eye-in-hand) wizard
    1. the board must be in view: :func:`detect_live` finds it in a captured frame and, with a first
       guess of the camera mount ``T_cam2flange`` (the CAD value, or an earlier calibration), places
       it in the base frame: ``T_board2base ~ T_flange2base . T_cam2flange_guess . T_board2cam``;
    2. :func:`plan_handeye` samples N flange poses around it
       (:func:`sinref_app.calibration.pose_plan.plan_eye_in_hand`) inside the workspace;
    3. :func:`run_handeye` visits them (each motion confirmed), captures, detects the board and its
       pose, then solves (:func:`sinref_app.calibration.handeye.calibrate_hand_eye`) and returns the
       result with its residuals and a calibration record the operator accepts (saved in the
       project) or rejects. A pose the arm cannot reach is skipped with its reason; a cancel stops
       between poses.

TCP five-point wizard
    :class:`TcpWizard` collects flange poses (the operator touches one fixed point with the tool
    tip from >= 4 orientations, then optionally the +Z and +X points) and solves
    :func:`sinref_app.calibration.tcp.calibrate_tcp`.

Intrinsics
    :func:`solve_intrinsics` calibrates the camera from the board views the hand-eye run collected
    (or any list of detections).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from sinref_app.calibration.boards import BoardSpec, load_board
from sinref_app.calibration.camera_model import CameraModel
from sinref_app.calibration.handeye import HandEyeResult
from sinref_app.errors import CalibrationError, DeviceFaultError, SafetyViolation, SinrefError

#: the board the simulated cell lies on the table (5 x 7 squares of 40 mm, DICT_6X6_250)
DEFAULT_BOARD = "opencv_tutorial_5x7"

Progress = Callable[[float, str], None]


def _noop(fraction: float, message: str) -> None:
    pass


@dataclass(frozen=True)
class BoardView:
    """The board in one frame: detection, pose (``T_board2cam``, None without enough corners),
    an RGB overlay image for the window, and the reason when no pose could be had."""

    n_corners: int
    T_board2cam: np.ndarray | None
    rms_px: float | None
    overlay: np.ndarray
    reason: str = ""
    detection: object | None = None


def camera_model(intrinsics) -> CameraModel:
    """A distortion-free :class:`CameraModel` for a device's (rectified) intrinsics."""
    return CameraModel(intrinsics)


def detect_live(frame, board: BoardSpec | str = DEFAULT_BOARD, camera: CameraModel | None = None) -> BoardView:
    """Detect ``board`` in an :class:`~sinref_app.drivers.interfaces.RGBDFrame`; never raises for a
    frame without a (usable) board: the view says why instead."""
    from sinref_app.calibration.board_pose import estimate_board_pose
    from sinref_app.calibration.charuco import detect_board, draw_detection

    spec = load_board(board) if isinstance(board, str) else board
    cam = camera or camera_model(frame.intrinsics)
    try:
        det = detect_board(frame.rgb, spec, cam.K, cam.dist_array, what="live frame")
    except CalibrationError as e:
        return BoardView(0, None, None, np.asarray(frame.rgb).copy(), str(e))
    try:
        pose = estimate_board_pose(det, cam, what="live frame")
    except CalibrationError as e:
        return BoardView(int(det.corner_ids.size), None, None, draw_detection(frame.rgb, det), str(e), det)
    overlay = draw_detection(frame.rgb, det, pose.T_board2cam, cam.K, cam.dist_array)
    return BoardView(int(det.corner_ids.size), pose.T_board2cam, float(pose.rms_px), overlay, "", det)


def board_in_base(T_flange2base: np.ndarray, T_cam2flange_guess: np.ndarray, T_board2cam: np.ndarray) -> np.ndarray:
    """``T_board2base = T_flange2base . T_cam2flange . T_board2cam`` (the first guess for the plan)."""
    return np.asarray(T_flange2base) @ np.asarray(T_cam2flange_guess) @ np.asarray(T_board2cam)


def plan_handeye(T_board2base: np.ndarray, board: BoardSpec | str, T_cam2flange_guess: np.ndarray, n: int, *,
                 workspace_lo: Sequence[float], workspace_hi: Sequence[float], camera: CameraModel | None = None,
                 distance_m: tuple[float, float] = (0.3, 0.5), max_tilt_deg: float = 30.0, seed: int = 0):
    """N flange poses looking at the board from varied directions, inside the workspace box
    (:func:`~sinref_app.calibration.pose_plan.plan_eye_in_hand`)."""
    from sinref_app.calibration.pose_plan import WorkspaceLimits, plan_eye_in_hand

    spec = load_board(board) if isinstance(board, str) else board
    return plan_eye_in_hand(T_board2base, spec, T_cam2flange_guess, n, distance_m=distance_m,
                            max_tilt_deg=max_tilt_deg, max_roll_deg=30.0,
                            limits=WorkspaceLimits(tuple(workspace_lo), tuple(workspace_hi)), camera=camera,
                            seed=seed)


@dataclass
class HandEyeRun:
    """What a hand-eye run collected and solved; ``record`` is what gets saved on accept."""

    T_flange2base: list[np.ndarray] = field(default_factory=list)
    views: list[BoardView] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    result: HandEyeResult | None = None
    record: dict | None = None
    cancelled: bool = False

    def summary(self) -> str:
        if self.result is None:
            return f"{len(self.views)} views, {len(self.skipped)} skipped; not solved"
        r = self.result.residuals.summary()
        parts = [f"{k} {v:.3g}" for k, v in r.items() if isinstance(v, (int, float))]
        return (f"{self.result.method}: {len(self.views)} views ({len(self.skipped)} skipped); " + ", ".join(parts[:4]))


def run_handeye(robot, capture: Callable[[], object], board: BoardSpec | str, plan, *, speed: float = 0.15,
                camera: CameraModel | None = None, progress: Progress = _noop,
                cancel: threading.Event | None = None, T_return: np.ndarray | None = None) -> HandEyeRun:
    """Visit the plan's poses through ``robot`` (a SafeRobot), capture and detect, then solve.

    Raises :class:`CalibrationError` (too few usable views) only after the arm is back at
    ``T_return`` (when given); the run's views stay available in ``error.run``.
    """
    from sinref_app.calibration.handeye import calibrate_hand_eye
    from sinref_app.calibration.workflows import handeye_record

    spec = load_board(board) if isinstance(board, str) else board
    run = HandEyeRun()
    poses = list(plan.T_flange2base)
    for k, T in enumerate(poses):
        if cancel is not None and cancel.is_set():
            run.cancelled = True
            break
        progress(k / (len(poses) + 1), f"pose {k + 1} of {len(poses)}")
        try:
            robot.move_linear(T, speed, 1.0)
        except (DeviceFaultError, SafetyViolation) as e:
            if "operator declined" in str(e) or (cancel is not None and cancel.is_set()):
                run.cancelled = True
                run.skipped.append(f"pose {k + 1}: {e}")
                break
            run.skipped.append(f"pose {k + 1}: {e}")
            if getattr(robot, "fault", None):  # refused before motion (no IK): allow the next pose
                robot.acknowledge_fault()
            continue
        if cancel is not None and cancel.is_set():  # STOP during the move: the pose is not trusted
            run.cancelled = True
            break
        frame = capture()
        view = detect_live(frame, spec, camera)
        if view.T_board2cam is None:
            run.skipped.append(f"pose {k + 1}: {view.reason}")
            continue
        run.T_flange2base.append(np.asarray(robot.T_flange2base(), float))
        run.views.append(view)
    if T_return is not None and not run.cancelled:
        try:
            robot.move_linear(T_return, speed, 1.0)
        except SinrefError as e:
            run.skipped.append(f"return: {e}")
    if run.cancelled:
        return run
    progress(len(poses) / (len(poses) + 1), "solving")
    if len(run.views) < 3:
        err = CalibrationError(f"only {len(run.views)} usable views (need 3): " + "; ".join(run.skipped)[:300])
        err.run = run  # type: ignore[attr-defined]
        raise err
    res = calibrate_hand_eye(run.T_flange2base, [v.T_board2cam for v in run.views], "eye-in-hand",
                             board_points_m=spec.corner_points(),
                             pair_names=[f"view {i + 1}" for i in range(len(run.views))])
    run.result = res
    run.record = handeye_record(res, {"board": spec.name, "source": "app hand-eye wizard",
                                      "skipped": list(run.skipped)})
    progress(1.0, "solved")
    return run


def solve_intrinsics(views: Sequence[BoardView], n_dist: int = 5):
    """``(IntrinsicsResult, record)`` from the board views (>= 3 with corners)."""
    from sinref_app.calibration.intrinsics import calibrate_intrinsics
    from sinref_app.calibration.workflows import intrinsics_record

    dets = [v.detection for v in views if v.detection is not None]
    res = calibrate_intrinsics(dets, n_dist=n_dist, names=[f"view {i + 1}" for i in range(len(dets))])
    return res, intrinsics_record(res, {"source": "app intrinsics wizard", "n_dist": n_dist})


@dataclass
class TcpWizard:
    """Five-point TCP: >= 4 touch poses of one fixed point, then optionally the reference, +Z and +X
    poses for the tool axes (see :func:`sinref_app.calibration.tcp.calibrate_tcp`)."""

    touch: list[np.ndarray] = field(default_factory=list)
    T_ref: np.ndarray | None = None
    T_z: np.ndarray | None = None
    T_x: np.ndarray | None = None

    def record_touch(self, T_flange2base: np.ndarray) -> int:
        self.touch.append(np.asarray(T_flange2base, float).copy())
        return len(self.touch)

    def record_axis(self, which: str, T_flange2base: np.ndarray) -> None:
        if which not in ("ref", "z", "x"):
            raise ValueError(f"axis point must be ref, z or x, got {which!r}")
        setattr(self, {"ref": "T_ref", "z": "T_z", "x": "T_x"}[which], np.asarray(T_flange2base, float).copy())

    def clear(self) -> None:
        self.touch.clear()
        self.T_ref = self.T_z = self.T_x = None

    def solve(self):
        """``(TcpResult, record)``; raises :class:`CalibrationError` / InputError with the reason."""
        from sinref_app.calibration.tcp import calibrate_tcp
        from sinref_app.calibration.workflows import tcp_record

        if len(self.touch) < 4:
            raise CalibrationError(f"the tool point needs >= 4 touch poses of one fixed point, have {len(self.touch)}")
        res = calibrate_tcp(self.touch, T_ref=self.T_ref, T_z=self.T_z, T_x=self.T_x)
        return res, tcp_record(res, {"source": "app TCP wizard", "n_touch": len(self.touch)})


__all__ = ["BoardView", "HandEyeRun", "TcpWizard", "detect_live", "board_in_base", "plan_handeye", "run_handeye",
           "solve_intrinsics", "camera_model", "DEFAULT_BOARD"]
