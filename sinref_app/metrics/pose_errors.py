"""Pose error functions (pure NumPy), following bop_toolkit's ``pose_error.py``.

All inputs in metres; ``T_est`` / ``T_gt`` are 4x4 ``T_obj2cam``; ``model_pts`` are (N, 3)
object-frame model points. Symmetries are 4x4 ``T_obj2obj`` transforms (including identity).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sinref_app.geometry.camera import project_points
from sinref_app.geometry.transforms import apply_T


def add(T_est: np.ndarray, T_gt: np.ndarray, model_pts: np.ndarray) -> float:
    """ADD: mean distance between corresponding model points under the two poses (metres)."""
    return float(np.mean(np.linalg.norm(apply_T(T_est, model_pts) - apply_T(T_gt, model_pts), axis=1)))


def adds(T_est: np.ndarray, T_gt: np.ndarray, model_pts: np.ndarray) -> float:
    """ADD-S (ADI): mean distance from each GT-posed point to the nearest estimated-posed point."""
    from scipy.spatial import cKDTree

    est = apply_T(T_est, model_pts)
    gt = apply_T(T_gt, model_pts)
    d, _ = cKDTree(est).query(gt, k=1)
    return float(np.mean(d))


def mssd(T_est: np.ndarray, T_gt: np.ndarray, model_pts: np.ndarray, symmetries: Sequence[np.ndarray]) -> float:
    """Maximum Symmetry-aware Surface Distance (metres): min over symmetries of the max vertex distance."""
    est = apply_T(T_est, model_pts)
    best = np.inf
    for S in symmetries:
        gt_sym = apply_T(np.asarray(T_gt) @ np.asarray(S), model_pts)
        best = min(best, float(np.max(np.linalg.norm(est - gt_sym, axis=1))))
    return best


def mspd(T_est: np.ndarray, T_gt: np.ndarray, model_pts: np.ndarray, K: np.ndarray, symmetries: Sequence[np.ndarray]) -> float:
    """Maximum Symmetry-aware Projection Distance (pixels): min over symmetries of the max 2-D distance."""
    proj_est = project_points(apply_T(T_est, model_pts), K)
    best = np.inf
    for S in symmetries:
        proj_gt = project_points(apply_T(np.asarray(T_gt) @ np.asarray(S), model_pts), K)
        e = np.linalg.norm(proj_est - proj_gt, axis=1)
        if np.any(~np.isfinite(e)):  # a point behind the camera: projection error is unbounded
            e = np.where(np.isfinite(e), e, np.inf)
        best = min(best, float(np.max(e)))
    return best


def add_or_adds(T_est: np.ndarray, T_gt: np.ndarray, model_pts: np.ndarray, symmetric: bool) -> float:
    """ADD(-S): ADD-S for objects marked symmetric, ADD otherwise (metres)."""
    return adds(T_est, T_gt, model_pts) if symmetric else add(T_est, T_gt, model_pts)


def auc(errors: Sequence[float], max_threshold: float = 0.10, step: float = 0.001) -> float:
    """Area under the accuracy-vs-threshold curve on [0, max_threshold], in percent (YCB-V / PoseCNN).

    Missing estimates are passed as ``inf``. Trapezoid rule on thresholds every ``step``.
    """
    e = np.asarray(list(errors), dtype=np.float64)
    if e.size == 0:
        return float("nan")
    ths = np.arange(0.0, max_threshold + step / 2, step)
    acc = np.array([(e < th).mean() for th in ths])
    return float(np.trapezoid(acc, ths) / max_threshold * 100.0)


#: BOP 19 correctness thresholds
MSSD_THRESHOLDS = tuple(np.round(np.arange(0.05, 0.51, 0.05), 2))  # fractions of the diameter
MSPD_THRESHOLDS_PX = tuple(float(x) for x in np.arange(5, 51, 5))  # pixels at 640 px width


def recall_at(errors: Sequence[float], thresholds: Sequence[float]) -> float:
    """Mean over thresholds of the fraction of errors strictly below each (BOP average recall)."""
    e = np.asarray(list(errors), dtype=np.float64)
    if e.size == 0:
        return float("nan")
    return float(np.mean([(e < th).mean() for th in thresholds]))
