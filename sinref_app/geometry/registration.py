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


def batched_kabsch(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(B, 4, 4) rigid transforms mapping (B, k, 3) ``X`` onto ``Y`` (unweighted, det +1)."""
    cx = X.mean(axis=1, keepdims=True)
    cy = Y.mean(axis=1, keepdims=True)
    H = np.einsum("bki,bkj->bij", X - cx, Y - cy)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("bji,bkj->bik", Vt, U)))  # det(V U^T)
    D = np.tile(np.eye(3), (len(X), 1, 1))
    D[:, 2, 2] = np.where(d == 0, 1.0, d)
    R = np.einsum("bji,bjk,blk->bil", Vt, D, U)  # V D U^T
    T = np.tile(np.eye(4), (len(X), 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = cy[:, 0] - np.einsum("bij,bj->bi", R, cx[:, 0])
    return T


def ransac_rigid(
    src: ArrayLike,
    dst: ArrayLike,
    inlier_dist: float,
    rng: np.random.Generator,
    n_hypotheses: int = 2000,
    edge_ratio: float = 0.9,
    min_inliers: int = 3,
) -> tuple[NDArray[np.float64] | None, NDArray[np.bool_]]:
    """Deterministic 3-point RANSAC over putative correspondences ``src[i] <-> dst[i]``.

    Samples triplets from ``rng``, rejects those whose edge lengths disagree by more than
    ``edge_ratio`` (a rigid motion keeps lengths), solves all hypotheses at once, keeps the one
    with most correspondences within ``inlier_dist`` (metres) and refits it on its inliers.
    Returns ``(T_src2dst, inlier_mask)`` or ``(None, empty mask)`` if fewer than
    ``min_inliers`` agree.
    """
    X = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    Y = np.asarray(dst, dtype=np.float64).reshape(-1, 3)
    n = len(X)
    if n < 3:
        return None, np.zeros(n, dtype=bool)
    idx = np.stack([rng.choice(n, 3, replace=False) for _ in range(n_hypotheses)]) if n < 8 else rng.integers(0, n, size=(n_hypotheses, 3))
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])]
    Xs, Ys = X[idx], Y[idx]  # (B, 3, 3)
    ex = np.linalg.norm(Xs - np.roll(Xs, 1, axis=1), axis=2)
    ey = np.linalg.norm(Ys - np.roll(Ys, 1, axis=1), axis=2)
    ok = np.all((np.minimum(ex, ey) >= edge_ratio * np.maximum(ex, ey)) & (ex > 1e-9), axis=1)
    if not ok.any():
        return None, np.zeros(n, dtype=bool)
    Ts = batched_kabsch(Xs[ok], Ys[ok])
    res = np.linalg.norm(np.einsum("bij,nj->bni", Ts[:, :3, :3], X) + Ts[:, None, :3, 3] - Y[None], axis=2)
    counts = (res < inlier_dist).sum(axis=1)
    best = int(np.argmax(counts))
    inl = res[best] < inlier_dist
    if inl.sum() < min_inliers:
        return None, np.zeros(n, dtype=bool)
    T = weighted_procrustes(X[inl], Y[inl])
    inl = np.linalg.norm(X @ T[:3, :3].T + T[:3, 3] - Y, axis=1) < inlier_dist
    return T, inl
