"""Five-point (N-point) TCP calibration and tool orientation from points along the tool axes.

Convention
----------
Flange poses ``T_flange2base`` (metres). The tool point ``t`` is in the flange frame; with the tool
tip on one fixed point ``c`` (base frame) every pose satisfies ``R_i t + p_i = c``. Stacking
``[R_i  -I] [t; c] = -p_i`` gives a linear least-squares problem (>= 4 poses, large orientation
changes about different axes). The result is stored as ``T_flange2tool`` (maps flange points into
the tool frame); ``T_tool2flange = inv(T_flange2tool)`` has the tool point as its translation.

Orientation (vendor style, e.g. ABB "TCP & Z, X", KUKA "ABC 2-point"): with the tool orientation
held fixed, the operator moves the TCP from the reference point to a point on the wanted tool +Z
axis (and optionally to one on +X). The displacement of the TCP, expressed in the flange frame,
is the axis: ``z = normalize(R_ref^T (q_z - q_ref))``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.calibration.errors import (
    CalibrationError,
    DegenerateMotionError,
    ResultRejectedError,
    TooFewPosesError,
)
from sinref_app.calibration.pose_files import checked_poses
from sinref_app.errors import InputError
from sinref_app.geometry.transforms import check_T, invert_T, make_T, rotation_angle

MIN_TCP_POSES = 4
#: condition number of the stacked system above which the tool point is not determined
MAX_CONDITION = 1e3
#: orientation change (deg) between the reference and an axis pose tolerated as "held fixed"
MAX_ORIENTATION_CHANGE_DEG = 0.5
MIN_AXIS_TRAVEL_M = 0.005


@dataclass(frozen=True)
class TcpResult:
    """Tool point in the flange frame, the touched point in base, per-pose residuals (metres)."""

    tool_point_flange_m: NDArray[np.float64]
    fixed_point_base_m: NDArray[np.float64]
    residuals_m: NDArray[np.float64]
    condition: float
    max_rotation_deg: float
    T_flange2tool: NDArray[np.float64]
    orientation_source: str = "flange axes (no orientation points)"

    @property
    def T_tool2flange(self) -> NDArray[np.float64]:
        return invert_T(self.T_flange2tool)

    @property
    def rms_m(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_m ** 2)))

    def to_dict(self) -> dict:
        return {"T_flange2tool": self.T_flange2tool.tolist(), "T_tool2flange": self.T_tool2flange.tolist(),
                "tool_point_flange_m": self.tool_point_flange_m.tolist(),
                "fixed_point_base_m": self.fixed_point_base_m.tolist(),
                "residuals_mm": (self.residuals_m * 1e3).tolist(), "rms_mm": self.rms_m * 1e3,
                "max_mm": float(self.residuals_m.max() * 1e3), "condition": self.condition,
                "max_rotation_deg": self.max_rotation_deg, "orientation_source": self.orientation_source}


def solve_tool_point(T_flange2base: Sequence[ArrayLike]) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float, float]:
    """Least-squares tool point: ``(t_flange, c_base, residuals_m, condition, max_rotation_deg)``.

    Raises
    ------
    TooFewPosesError, DegenerateMotionError
    """
    Ts = checked_poses(T_flange2base, "T_flange2base")
    if len(Ts) < MIN_TCP_POSES:
        raise TooFewPosesError(f"TCP calibration needs at least {MIN_TCP_POSES} touch poses, got {len(Ts)}")
    max_rot = max(np.degrees(rotation_angle(a[:3, :3].T @ b[:3, :3])) for i, a in enumerate(Ts) for b in Ts[i + 1:])
    A = np.vstack([np.hstack([T[:3, :3], -np.eye(3)]) for T in Ts])
    bvec = -np.concatenate([T[:3, 3] for T in Ts])
    s = np.linalg.svd(A, compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    if cond > MAX_CONDITION:
        raise DegenerateMotionError(
            f"TCP poses are degenerate (condition {cond:.3g}, largest orientation change {max_rot:.1f} deg);"
            " touch the point with orientations 30-60 deg apart about different axes")
    x, *_ = np.linalg.lstsq(A, bvec, rcond=None)
    t, c = x[:3], x[3:]
    res = np.array([np.linalg.norm(T[:3, :3] @ t + T[:3, 3] - c) for T in Ts])
    return t, c, res, cond, float(max_rot)


def tool_rotation_from_axis_points(T_ref: ArrayLike, T_z: ArrayLike, tool_point_flange_m: ArrayLike,
                                   T_x: ArrayLike | None = None) -> NDArray[np.float64]:
    """Rotation ``R_tool2flange`` (columns = tool axes in the flange frame) from axis-point poses.

    ``T_ref``: flange pose with the TCP on the reference point; ``T_z`` (``T_x``): same orientation,
    TCP moved to a point on the tool's +Z (+X) axis. Without ``T_x``, the tool x axis is the flange
    x axis made orthogonal to z (as vendors' "TCP & Z" does).

    Raises
    ------
    CalibrationError
        if the orientation was not held, the travel is too short or +X is parallel to +Z.
    """
    t = np.asarray(tool_point_flange_m, float).ravel()
    Tr = check_T(T_ref, atol=1e-4)

    def axis(Tk: np.ndarray, name: str) -> np.ndarray:
        Tk = check_T(Tk, atol=1e-4)
        dr = np.degrees(rotation_angle(Tr[:3, :3].T @ Tk[:3, :3]))
        if dr > MAX_ORIENTATION_CHANGE_DEG:
            raise CalibrationError(f"tool orientation changed by {dr:.2f} deg between the reference and the {name}"
                                   f" point (max {MAX_ORIENTATION_CHANGE_DEG}); move linearly without rotating")
        d = (Tk[:3, :3] @ t + Tk[:3, 3]) - (Tr[:3, :3] @ t + Tr[:3, 3])
        if np.linalg.norm(d) < MIN_AXIS_TRAVEL_M:
            raise CalibrationError(f"the {name} point is only {np.linalg.norm(d) * 1e3:.1f} mm from the reference;"
                                   f" move at least {MIN_AXIS_TRAVEL_M * 1e3:.0f} mm")
        d = Tr[:3, :3].T @ d
        return d / np.linalg.norm(d)

    z = axis(T_z, "+Z")
    x0 = axis(T_x, "+X") if T_x is not None else np.array([1.0, 0.0, 0.0])
    x = x0 - (x0 @ z) * z
    if np.linalg.norm(x) < 0.1:
        raise CalibrationError("the +X direction is (nearly) parallel to +Z; pick a point across the tool axis")
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def calibrate_tcp(T_flange2base: Sequence[ArrayLike], *, T_ref: ArrayLike | None = None,
                  T_z: ArrayLike | None = None, T_x: ArrayLike | None = None) -> TcpResult:
    """Tool point from >= 4 touch poses and, given ``T_ref`` and ``T_z`` (+ ``T_x``), the tool axes.

    Without orientation poses the tool axes are the flange axes.
    """
    t, c, res, cond, max_rot = solve_tool_point(T_flange2base)
    if (T_ref is None) != (T_z is None):
        raise InputError("tool orientation needs both the reference pose and the +Z pose")
    if T_ref is not None:
        R = tool_rotation_from_axis_points(T_ref, T_z, t, T_x)
        src = "reference + Z + X points" if T_x is not None else "reference + Z point (x from flange x)"
    else:
        R, src = np.eye(3), "flange axes (no orientation points)"
    T_f2t = invert_T(make_T(R, t))
    for a in (t, c, res, T_f2t):
        a.setflags(write=False)
    return TcpResult(tool_point_flange_m=t, fixed_point_base_m=c, residuals_m=res, condition=cond,
                     max_rotation_deg=max_rot, T_flange2tool=T_f2t, orientation_source=src)


def check_tcp_acceptance(result: TcpResult, max_residual_m: float | None = 0.002) -> None:
    """Refuse a TCP whose worst per-pose residual exceeds ``max_residual_m``.

    Raises
    ------
    ResultRejectedError
    """
    worst = float(result.residuals_m.max())
    if max_residual_m is not None and worst > max_residual_m:
        k = int(np.argmax(result.residuals_m))
        raise ResultRejectedError(f"TCP rejected: pose {k} misses the fixed point by {worst * 1e3:.2f} mm"
                                  f" (limit {max_residual_m * 1e3:.2f} mm); re-teach that pose")
