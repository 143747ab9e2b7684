"""Hand-eye calibration: eye-in-hand (``T_cam2flange``) and eye-to-hand (``T_cam2base``).

Convention
----------
Inputs are pairs of ``T_flange2base`` (robot forward kinematics) and ``T_board2cam`` (board pose
from PnP), metres. Both setups are written as one problem with a *mount* pose ``M_i`` (what OpenCV
calls gripper2base), the unknown camera pose ``X`` in the mount frame and the board pose ``Y`` in
the fixed frame::

    Y = M_i @ X @ C_i            C_i = T_board2cam_i

    eye-in-hand   M_i = T_flange2base_i        X = T_cam2flange   Y = T_board2base
    eye-to-hand   M_i = inv(T_flange2base_i)   X = T_cam2base     Y = T_board2flange

OpenCV's ``calibrateHandEye`` gets ``M_i`` and ``C_i`` and returns ``X``. The robot-world form
``A_i X' = Z B_i`` (``calibrateRobotWorldHandEye``, Shah / Li) gets ``A_i = C_i`` and
``B_i = inv(M_i)`` and returns ``X' = inv(Y)`` and ``Z = inv(X)``.

Every method's ``X`` gives per-pair ``Y_i = M_i X C_i``; the chosen result is the one whose ``Y_i``
scatter least (RMS distance of test points on the board mapped by ``Y_i`` and by their mean).
A joint least-squares refinement of ``X`` and ``Y`` (scipy) is added as candidate ``"refined"``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.calibration.errors import (
    CalibrationError,
    DegenerateMotionError,
    MismatchedInputsError,
    ResultRejectedError,
    TooFewPosesError,
)
from sinref_app.calibration.pose_files import checked_poses
from sinref_app.geometry.transforms import (
    R_to_rotvec,
    invert_T,
    make_T,
    orthonormalize,
    rotation_angle,
    rotvec_to_R,
)

SETUPS = ("eye-in-hand", "eye-to-hand")
HAND_EYE_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
ROBOT_WORLD_METHODS = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
ALL_METHODS = tuple(HAND_EYE_METHODS) + tuple(ROBOT_WORLD_METHODS)
#: a pair whose board-pose residual exceeds both limits is reported as an outlier
OUTLIER_FACTOR = 4.0
OUTLIER_MIN_M = 0.005

MIN_PAIRS = 3
#: below these the motion cannot determine X at all (error)
DEGENERATE_MAX_ANGLE_DEG = 2.0
DEGENERATE_AXIS_SPREAD_DEG = 1.0
#: below these the result is weakly determined (warning)
WEAK_MAX_ANGLE_DEG = 15.0
WEAK_AXIS_SPREAD_DEG = 10.0


_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MotionStats:
    """Rotation diversity of the robot motion (relative mount rotations over all pose pairs)."""

    max_rotation_deg: float
    median_rotation_deg: float
    axis_spread_deg: float
    max_translation_m: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Residuals:
    """Per-pair residuals of a candidate.

    ``rot_deg`` / ``trans_m``: scatter of ``Y_i`` around their mean (rotation angle, distance of the
    test-point centroid). These equal the error of the board pose predicted in the camera,
    ``inv(X) inv(M_i) Y``, against the measured ``C_i`` (the two differ by a rigid motion), which is
    what ROS-I industrial_calibration checks. ``points_rms_m``: RMS distance of the test points mapped
    by ``Y_i`` and by the mean ``Y``; the selection score.
    """

    rot_deg: NDArray[np.float64]
    trans_m: NDArray[np.float64]
    points_rms_m: float

    def summary(self) -> dict:
        def st(a: np.ndarray, scale: float = 1.0) -> dict:
            return {"median": float(np.median(a) * scale), "rms": float(np.sqrt(np.mean(a ** 2)) * scale),
                    "max": float(a.max() * scale)}

        return {"points_rms_mm": self.points_rms_m * 1e3,
                "rotation_deg": st(self.rot_deg), "translation_mm": st(self.trans_m, 1e3)}

    def per_pair(self) -> list[dict]:
        return [{"rotation_deg": float(a), "translation_mm": float(b) * 1e3} for a, b in zip(self.rot_deg, self.trans_m)]


@dataclass(frozen=True)
class HandEyeCandidate:
    """The result of one method: ``X`` (camera in mount), ``Y`` (board in fixed frame) and residuals."""

    method: str
    X: NDArray[np.float64]
    Y: NDArray[np.float64]
    residuals: Residuals

    @property
    def score_m(self) -> float:
        return self.residuals.points_rms_m


@dataclass(frozen=True)
class HandEyeResult:
    """Chosen hand-eye result with every candidate, motion statistics and warnings."""

    setup: str
    method: str
    X: NDArray[np.float64]
    Y: NDArray[np.float64]
    residuals: Residuals
    candidates: tuple[HandEyeCandidate, ...]
    motion: MotionStats
    n_pairs: int
    warnings: tuple[str, ...] = field(default=())
    refinement: dict = field(default_factory=dict)

    @property
    def T_cam2flange(self) -> NDArray[np.float64]:
        if self.setup != "eye-in-hand":
            raise AttributeError("T_cam2flange exists for eye-in-hand only; use T_cam2base")
        return self.X

    @property
    def T_cam2base(self) -> NDArray[np.float64]:
        if self.setup != "eye-to-hand":
            raise AttributeError("T_cam2base exists for eye-to-hand only; use T_cam2flange")
        return self.X

    @property
    def T_board2base(self) -> NDArray[np.float64]:
        if self.setup != "eye-in-hand":
            raise AttributeError("eye-to-hand: the board is on the flange, use T_board2flange")
        return self.Y

    @property
    def T_board2flange(self) -> NDArray[np.float64]:
        if self.setup != "eye-to-hand":
            raise AttributeError("eye-in-hand: the board is fixed in the base, use T_board2base")
        return self.Y

    @property
    def x_name(self) -> str:
        return "T_cam2flange" if self.setup == "eye-in-hand" else "T_cam2base"

    @property
    def y_name(self) -> str:
        return "T_board2base" if self.setup == "eye-in-hand" else "T_board2flange"

    def to_dict(self) -> dict:
        return {
            "setup": self.setup, "method": self.method, self.x_name: self.X.tolist(), self.y_name: self.Y.tolist(),
            "residuals": self.residuals.summary(), "per_pair": self.residuals.per_pair(),
            "candidates": {c.method: {"score_points_rms_mm": c.score_m * 1e3, self.x_name: c.X.tolist(),
                                      **{k: v for k, v in c.residuals.summary().items() if k != "points_rms_mm"}}
                           for c in self.candidates},
            "motion": self.motion.to_dict(), "n_pairs": self.n_pairs, "warnings": list(self.warnings),
            "refinement": dict(self.refinement),
        }


def mean_pose(Ts: Sequence[np.ndarray]) -> NDArray[np.float64]:
    """Chordal L2 mean of rigid transforms (SVD-projected rotation mean, arithmetic translation)."""
    R = orthonormalize(np.sum([T[:3, :3] for T in Ts], axis=0))
    return make_T(R, np.mean([T[:3, 3] for T in Ts], axis=0))


def motion_stats(mount_poses: Sequence[np.ndarray]) -> MotionStats:
    """Rotation diversity of the relative mount motions ``inv(M_i) M_j`` over all pairs i < j."""
    angles, axes, trans = [], [], []
    for i in range(len(mount_poses)):
        for j in range(i + 1, len(mount_poses)):
            A = invert_T(mount_poses[i]) @ mount_poses[j]
            rv = R_to_rotvec(A[:3, :3])
            ang = float(np.linalg.norm(rv))
            angles.append(np.degrees(ang))
            trans.append(float(np.linalg.norm(A[:3, 3])))
            if np.degrees(ang) > DEGENERATE_MAX_ANGLE_DEG:
                axes.append(rv / ang)
    spread = 0.0
    if len(axes) >= 2:
        # axes are sign-ambiguous; the singular values of the stacked unit axes measure how far
        # they leave a single line (s2 = 0 when all are parallel)
        s = np.linalg.svd(np.asarray(axes) / np.sqrt(len(axes)), compute_uv=False)
        spread = float(np.degrees(np.arctan2(s[1], s[0])))
    return MotionStats(max_rotation_deg=float(max(angles, default=0.0)),
                       median_rotation_deg=float(np.median(angles)) if angles else 0.0,
                       axis_spread_deg=spread, max_translation_m=float(max(trans, default=0.0)))


def default_test_points(scale_m: float = 0.1) -> NDArray[np.float64]:
    """Origin plus points ``scale_m`` along each axis: weighs rotation error at a 0.1 m lever arm."""
    return np.vstack([np.zeros(3), np.eye(3) * scale_m])


def evaluate(X: np.ndarray, mounts: Sequence[np.ndarray], cams: Sequence[np.ndarray],
             points_m: np.ndarray) -> tuple[NDArray[np.float64], Residuals]:
    """Mean ``Y`` and :class:`Residuals` of a candidate ``X``."""
    Ys = [M @ X @ C for M, C in zip(mounts, cams)]
    Y = mean_pose(Ys)
    P = np.asarray(points_m, float).reshape(-1, 3)
    c = P.mean(axis=0)
    pY = P @ Y[:3, :3].T + Y[:3, 3]
    rot, tr, d2 = [], [], []
    for Yi in Ys:
        rot.append(np.degrees(rotation_angle(Yi[:3, :3].T @ Y[:3, :3])))
        tr.append(np.linalg.norm((Yi[:3, :3] - Y[:3, :3]) @ c + Yi[:3, 3] - Y[:3, 3]))
        d2.append(np.sum((P @ Yi[:3, :3].T + Yi[:3, 3] - pY) ** 2, axis=1))
    res = Residuals(rot_deg=np.asarray(rot), trans_m=np.asarray(tr),
                    points_rms_m=float(np.sqrt(np.mean(np.concatenate(d2)))))
    return Y, res


#: length unit handed to OpenCV, per method (metres * scale). Li's and Andreff's linear methods mix
#: rotation and translation rows, so their result depends on the unit: on Tabb DS1 Li lands 55 mm
#: from the authors' solution in metres and 38 mm in millimetres. Daniilidis' dual quaternions
#: break down in millimetres (27 deg off), so the others stay in metres.
_CV_SCALE = {"li": 1000.0, "andreff": 1000.0}


@contextmanager
def _quiet_opencv():
    """OpenCV logs "[ERROR] ... Not enough informative motions" to stderr; we report it ourselves."""
    lg = cv2.utils.logging
    old = lg.getLogLevel()
    lg.setLogLevel(lg.LOG_LEVEL_SILENT)
    try:
        yield
    finally:
        lg.setLogLevel(old)


def _solve_hand_eye(method: str, mounts, cams) -> np.ndarray:
    k = _CV_SCALE.get(method, 1.0)
    R_g2b = [M[:3, :3] for M in mounts]
    t_g2b = [M[:3, 3].reshape(3, 1) * k for M in mounts]
    R_t2c = [C[:3, :3] for C in cams]
    t_t2c = [C[:3, 3].reshape(3, 1) * k for C in cams]
    R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=HAND_EYE_METHODS[method])
    return _finite_T(R, t, k)


def _solve_robot_world(method: str, mounts, cams) -> np.ndarray:
    k = _CV_SCALE.get(method, 1.0)
    B = [invert_T(M) for M in mounts]
    # OpenCV 5.1 asserts in gemm on (3,) translations: pass (3, 1)
    R_w2c = [C[:3, :3] for C in cams]
    t_w2c = [C[:3, 3].reshape(3, 1) * k for C in cams]
    R_b2g = [b[:3, :3] for b in B]
    t_b2g = [b[:3, 3].reshape(3, 1) * k for b in B]
    _R_b2w, _t_b2w, R_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(R_w2c, t_w2c, R_b2g, t_b2g,
                                                                    method=ROBOT_WORLD_METHODS[method])
    return invert_T(_finite_T(R_g2c, t_g2c, k))


class _NonFinite(Exception):
    """A solver returned NaN / inf (inconsistent pairs, e.g. a convention mistake)."""


def _finite_T(R, t, k: float) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).ravel()
    if R.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise _NonFinite("non-finite result")
    return make_T(orthonormalize(R), t / k)


def refine(X0: np.ndarray, Y0: np.ndarray, mounts, cams, points_m: np.ndarray) -> tuple[np.ndarray, dict]:
    """Jointly refine ``X`` and ``Y`` by least squares on ``|M_i X C_i p - Y p|`` (robust soft-L1 loss).

    Returns the refined ``X`` and ``{"converged", "status", "message", "nfev"}`` from scipy.
    """
    from scipy.optimize import least_squares

    P = np.asarray(points_m, float).reshape(-1, 3)
    scale = max(float(np.median([np.linalg.norm(C[:3, 3]) for C in cams])), 1e-3)

    def unpack(v):
        return (make_T(rotvec_to_R(v[:3]), v[3:6]) @ X0, make_T(rotvec_to_R(v[6:9]), v[9:12]) @ Y0)

    def fun(v):
        X, Y = unpack(v)
        out = []
        for M, C in zip(mounts, cams):
            Yi = M @ X @ C
            out.append((P @ Yi[:3, :3].T + Yi[:3, 3]) - (P @ Y[:3, :3].T + Y[:3, 3]))
        return np.concatenate(out).ravel()

    sol = least_squares(fun, np.zeros(12), loss="soft_l1", f_scale=0.01 * scale, x_scale="jac", max_nfev=200)
    info = {"converged": bool(sol.success and sol.status > 0), "status": int(sol.status),
            "message": str(sol.message), "nfev": int(sol.nfev)}
    return unpack(sol.x)[0], info


def _candidates(methods, mounts, cams, points) -> tuple[list[HandEyeCandidate], list[str]]:
    """Every method's candidate (and why the others failed); a solver that returns NaN, or pairs
    that make the SVD of a mean fail, count as that method failing, not as a traceback."""
    cands: list[HandEyeCandidate] = []
    failed = []
    for m in methods:
        try:
            with _quiet_opencv(), np.errstate(all="ignore"):
                X = _solve_hand_eye(m, mounts, cams) if m in HAND_EYE_METHODS else _solve_robot_world(m, mounts, cams)
                Y, res = evaluate(X, mounts, cams, points)
        except cv2.error as e:
            failed.append(f"{m}: {str(e).strip().splitlines()[-1]}")
            continue
        except (_NonFinite, np.linalg.LinAlgError, ValueError) as e:
            failed.append(f"{m}: {e or 'non-finite result'}")
            continue
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y)) and np.isfinite(res.points_rms_m)):
            failed.append(f"{m}: non-finite result")
            continue
        cands.append(HandEyeCandidate(m, X, Y, res))
    return cands, failed


#: a best candidate with a median residual beyond these has not fitted the pairs: look for a
#: convention mistake before reporting it (the acceptance defaults of :func:`check_acceptance`)
MISFIT_TRANS_M = 0.010
MISFIT_ROT_DEG = 2.0
#: another convention must fit this many times better (median translation residual) to be named
CONVENTION_MARGIN = 5.0
#: a camera further than this from the flange (eye-in-hand) or a board further than this from the
#: flange (eye-to-hand) is unusual: with robot and camera poses both inverted X and Y swap roles
FAR_FROM_FLANGE_M = 0.5


class PoseConventionError(CalibrationError):
    """The pose pairs fit only in another convention (inverted camera or robot poses, or the other setup)."""


def _misfit(c: HandEyeCandidate) -> bool:
    return float(np.median(c.residuals.trans_m)) > MISFIT_TRANS_M or float(np.median(c.residuals.rot_deg)) > MISFIT_ROT_DEG


def _medians(c: HandEyeCandidate) -> tuple[float, float]:
    return float(np.median(c.residuals.trans_m)), float(np.median(c.residuals.rot_deg))


def _check_convention(robot, cams, setup, methods, points, cands, failed) -> None:
    """Raise :class:`PoseConventionError` when the pairs, which do not fit as given, fit well with the
    camera poses inverted (``T_cam2board`` given for ``T_board2cam``: the camera in the board frame,
    a common way recorders write them), the robot poses inverted (``T_base2flange``), or both (which
    is the other setup). Real pairs tell these apart: only the right convention makes the board
    stay put (residuals of millimetres against decimetres)."""
    other = "eye-to-hand" if setup == "eye-in-hand" else "eye-in-hand"
    inv_cams = [invert_T(C) for C in cams]
    # inverting the robot poses and switching the setup give the same mounts: one alternative
    alternatives = (
        ("the camera poses are inverted: they look like T_cam2board (the camera in the board frame), not"
         " T_board2cam; invert them (T_board2cam = inv(T_cam2board))", robot, inv_cams, setup),
        (f"the robot poses are inverted (T_base2flange given for T_flange2base) or the setup is {other}, not {setup}",
         robot, cams, other),
        (f"the setup is {other}, not {setup}, and the camera poses are T_cam2board (the camera in the board frame)",
         robot, inv_cams, other),
    )
    # not an alternative: robot AND camera poses both inverted. Y = M X C gives X = inv(M) Y inv(C),
    # the same equation with X and Y swapped, so the residuals cannot tell it; calibrate_hand_eye
    # warns when the result's lever arm looks like a board pose instead (FAR_X_M)
    given = min(cands, key=lambda c: c.score_m) if cands else None
    given_t = _medians(given)[0] if given is not None else np.inf
    fits = []
    for text, rob, cam, stp in alternatives:
        mounts = rob if stp == "eye-in-hand" else [invert_T(T) for T in rob]
        alt, _ = _candidates(methods, mounts, cam, points)
        if not alt:
            continue
        best = min(alt, key=lambda c: c.score_m)
        t_med, r_med = _medians(best)
        if not _misfit(best) and t_med * CONVENTION_MARGIN < given_t:
            fits.append((t_med, r_med, text))
    if not fits:
        return
    t_med, r_med, text = min(fits)
    as_given = ("no method could solve them" + (f" ({'; '.join(failed)})" if failed else "")) if given is None else \
        f"median residual {given_t * 1e3:.1f} mm / {_medians(given)[1]:.2f} deg"
    raise PoseConventionError(
        f"the pose pairs do not fit as given ({as_given}) but fit well if {text} (median residual {t_med * 1e3:.1f} mm"
        f" / {r_med:.2f} deg); fix the pose convention and run again")


def calibrate_hand_eye(
    T_flange2base: Sequence[ArrayLike],
    T_board2cam: Sequence[ArrayLike],
    setup: str = "eye-in-hand",
    *,
    methods: Sequence[str] = ALL_METHODS,
    board_points_m: ArrayLike | None = None,
    do_refine: bool = True,
    pair_names: Sequence[str] | None = None,
) -> HandEyeResult:
    """Run every method, score each by the constancy of the board in the fixed frame, return the best.

    Parameters
    ----------
    T_flange2base, T_board2cam
        N >= 3 pairs, 4x4, metres.
    setup
        ``"eye-in-hand"`` (result ``T_cam2flange``) or ``"eye-to-hand"`` (result ``T_cam2base``).
    board_points_m
        (K, 3) test points in the board frame (e.g. the ChArUco corners) for the score; default the
        origin plus three points 0.1 m along the board axes.
    pair_names
        names for the pairs in messages (e.g. image file names); default ``pair <index>``.

    Raises
    ------
    TooFewPosesError, MismatchedInputsError, DegenerateMotionError, CalibrationError, InputError,
    PoseConventionError (the pairs fit only with the camera or robot poses inverted, or as the other setup)
    """
    if setup not in SETUPS:
        raise ValueError(f"setup must be one of {SETUPS}, got {setup!r}")
    if len(T_flange2base) != len(T_board2cam):
        raise MismatchedInputsError(
            f"{len(T_flange2base)} robot poses but {len(T_board2cam)} board poses; they must pair one to one")
    if len(T_flange2base) < MIN_PAIRS:
        raise TooFewPosesError(f"hand-eye needs at least {MIN_PAIRS} pose pairs, got {len(T_flange2base)}")
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown or not methods:
        raise ValueError(f"unknown hand-eye method(s) {unknown}; choose from {ALL_METHODS}")
    robot = checked_poses(T_flange2base, "T_flange2base")
    cams = checked_poses(T_board2cam, "T_board2cam")
    mounts = robot if setup == "eye-in-hand" else [invert_T(T) for T in robot]
    points = default_test_points() if board_points_m is None else np.asarray(board_points_m, float).reshape(-1, 3)

    stats = motion_stats(robot)
    if stats.max_rotation_deg < DEGENERATE_MAX_ANGLE_DEG:
        raise DegenerateMotionError(
            f"degenerate motion: the flange rotates at most {stats.max_rotation_deg:.2f} deg between poses;"
            " rotate the wrist by 20-60 deg about different axes")
    if stats.axis_spread_deg < DEGENERATE_AXIS_SPREAD_DEG:
        raise DegenerateMotionError(
            f"degenerate motion: all flange rotations are about one axis (spread {stats.axis_spread_deg:.2f} deg);"
            " rotate about at least two different axes")
    warns = []
    if stats.max_rotation_deg < WEAK_MAX_ANGLE_DEG:
        warns.append(f"little rotation: at most {stats.max_rotation_deg:.1f} deg between poses"
                     f" (want >= {WEAK_MAX_ANGLE_DEG:.0f}); the result is poorly determined")
    if stats.axis_spread_deg < WEAK_AXIS_SPREAD_DEG:
        warns.append(f"rotation axes nearly parallel (spread {stats.axis_spread_deg:.1f} deg,"
                     f" want >= {WEAK_AXIS_SPREAD_DEG:.0f}); the result is poorly determined")
    if len(robot) < 8:
        warns.append(f"only {len(robot)} pose pairs; 10-20 are recommended")

    cands, failed = _candidates(methods, mounts, cams, points)
    if not cands or _misfit(min(cands, key=lambda c: c.score_m)):
        _check_convention(robot, cams, setup, methods, points, cands, failed)
    if not cands:
        raise CalibrationError("every hand-eye method failed: " + "; ".join(failed))
    if failed:
        warns.append("methods failed: " + "; ".join(failed))
    best = min(cands, key=lambda c: c.score_m)
    refinement: dict = {"run": False}
    if do_refine:
        Xr, refinement = refine(best.X, best.Y, mounts, cams, points)
        refinement = {"run": True, "start": best.method, **refinement}
        if not refinement["converged"]:
            warns.append(f"refinement did not converge ({refinement['message']}); using the closed-form result")
        Yr, rr = evaluate(Xr, mounts, cams, points)
        cands.append(HandEyeCandidate("refined", Xr, Yr, rr))
        if refinement["converged"] and rr.points_rms_m < best.score_m:
            best = cands[-1]
    flange_arm = best.X if setup == "eye-in-hand" else best.Y  # the transform that lives on the flange
    if float(np.linalg.norm(flange_arm[:3, 3])) > FAR_FROM_FLANGE_M:
        what = "camera" if setup == "eye-in-hand" else "board"
        warns.append(f"the {what} comes out {np.linalg.norm(flange_arm[:3, 3]):.2f} m from the flange; if the robot and"
                     " the camera poses are both given inverted (T_base2flange, T_cam2board), the camera and board"
                     " poses swap roles and the residuals cannot show it: check the pose conventions")
    tr = best.residuals.trans_m
    med = float(np.median(tr))
    for k in np.flatnonzero((tr > OUTLIER_FACTOR * med) & (tr > OUTLIER_MIN_M)):
        name = pair_names[int(k)] if pair_names is not None and len(pair_names) == len(tr) else f"pair {int(k)}"
        warns.append(f"{name} is an outlier: board moved {tr[k] * 1e3:.1f} mm from its mean pose"
                     f" (median {med * 1e3:.1f} mm); check that its robot pose and image belong together")
    for w in warns:  # kept in the result for the UI / CLI; logged for the record
        _log.info("hand-eye warning: %s", w)
    for arr in (best.X, best.Y):
        arr.setflags(write=False)
    return HandEyeResult(setup=setup, method=best.method, X=best.X, Y=best.Y, residuals=best.residuals,
                         candidates=tuple(cands), motion=stats, n_pairs=len(robot), warnings=tuple(warns),
                         refinement=refinement)


def check_acceptance(result: HandEyeResult, *, max_median_trans_m: float | None = 0.010,
                     max_median_rot_deg: float | None = 2.0) -> None:
    """Refuse a result whose median per-pair residual exceeds the limits.

    Raises
    ------
    ResultRejectedError
    """
    s = result.residuals
    t_med, r_med = float(np.median(s.trans_m)), float(np.median(s.rot_deg))
    bad = []
    if max_median_trans_m is not None and t_med > max_median_trans_m:
        bad.append(f"median translation residual {t_med * 1e3:.2f} mm > {max_median_trans_m * 1e3:.2f} mm")
    if max_median_rot_deg is not None and r_med > max_median_rot_deg:
        bad.append(f"median rotation residual {r_med:.3f} deg > {max_median_rot_deg:.3f} deg")
    if bad:
        raise ResultRejectedError(f"hand-eye result ({result.method}) rejected: " + "; ".join(bad) +
                                  "; check the robot poses, the intrinsics and the board definition")
