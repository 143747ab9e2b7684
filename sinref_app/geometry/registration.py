"""Weighted rigid registration (Kabsch / weighted SVD) in NumPy.

Convention: ``weighted_procrustes(src, dst, w)`` returns ``T_src2dst`` minimising
``sum_i w_i || R src_i + t - dst_i ||^2`` over proper rotations (det +1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.geometry.transforms import make_T


def weighted_procrustes(src: ArrayLike, dst: ArrayLike, weights: ArrayLike | None = None, eps: float = 1e-12) -> NDArray[np.float64]:
    """Best rigid ``T_src2dst`` for corresponding (N, 3) point sets with non-negative weights.

    Raises ``ValueError`` for mismatched shapes, fewer than 3 points or all-zero weights.
    """
    X = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    Y = np.asarray(dst, dtype=np.float64).reshape(-1, 3)
    if X.shape != Y.shape:
        raise ValueError(f"src and dst must have the same shape, got {X.shape} and {Y.shape}")
    if len(X) < 3:
        raise ValueError(f"need at least 3 correspondences, got {len(X)}")
    w = np.ones(len(X)) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    if w.shape != (len(X),) or np.any(w < 0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be one finite non-negative value per correspondence")
    s = w.sum()
    if s <= eps:
        raise ValueError("all correspondence weights are zero")
    w = w / s
    cx = w @ X
    cy = w @ Y
    H = (X - cx).T @ ((Y - cy) * w[:, None])  # 3x3 cross-covariance
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    D = np.diag([1.0, 1.0, d if d != 0 else 1.0])
    R = Vt.T @ D @ U.T
    return make_T(R, cy - R @ cx)
