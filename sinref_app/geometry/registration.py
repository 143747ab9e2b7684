"""Weighted rigid registration (Kabsch / weighted SVD) in NumPy.

Convention: ``weighted_procrustes(src, dst, w)`` returns ``T_src2dst`` minimising
``sum_i w_i || R src_i + t - dst_i ||^2`` over proper rotations (det +1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.geometry.transforms import make_T, rotvecs_to_R, skews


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


def point_to_plane_step(src: ArrayLike, dst: ArrayLike, dst_normals: ArrayLike, weights: ArrayLike,
                        point_weight: float = 0.1, anchors: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
                        ) -> NDArray[np.float64]:
    """One Gauss-Newton step of robust point-to-plane ICP: the small rigid ``T`` (4x4, applied on
    the left of the current pose) that best moves (N, 3) ``src`` onto the tangent planes of their
    partners ``dst`` with unit normals ``dst_normals``.

    Minimises ``sum w ((R src + t - dst) . n)^2 + point_weight sum w |R src + t - dst|^2`` with R
    linearised about the identity (the rotation vector is then applied exactly). Unlike matching
    foot points with Procrustes, the plane term lets surfaces slide along each other, so ICP
    converges in a few iterations instead of dozens; the small point term keeps flat views (one
    normal direction, sliding unconstrained) well conditioned. ``anchors`` = (src (M, 3), dst
    (M, 3), weights (M,)) adds point-to-point pairs, e.g. texture matches that fix what geometry
    leaves free (a can's turn about its axis). Units: those of the points.
    """
    X = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    anchor_groups = None
    if anchors is not None:
        Xa = np.asarray(anchors[0], dtype=np.float64).reshape(-1, 3)
        anchor_groups = (np.zeros(len(Xa), np.int64), Xa, anchors[1], anchors[2])
    return point_to_plane_steps(np.zeros(len(X), np.int64), 1, X, dst, dst_normals, weights, point_weight, anchor_groups)[0]


def point_to_plane_steps(groups: ArrayLike, n_groups: int, src: ArrayLike, dst: ArrayLike, dst_normals: ArrayLike,
                         weights: ArrayLike, point_weight: float = 0.1,
                         anchors: tuple[ArrayLike, ArrayLike, ArrayLike, ArrayLike] | None = None,
                         ) -> NDArray[np.float64]:
    """:func:`point_to_plane_step` for ``n_groups`` independent problems at once: row ``i`` of the
    (N, 3) arrays belongs to problem ``groups[i]`` (ints in [0, n_groups)); returns the
    (n_groups, 4, 4) steps. ``anchors`` = (groups (M,), src (M, 3), dst (M, 3), weights (M,)).

    One vectorised solve instead of a Python loop over ICP runs: the seeds of one query are
    refined side by side, which removes the per-step interpreter overhead that dominated the
    estimator's time. Raises ``ValueError`` unless every problem has at least 6 correspondences
    with positive total weight.
    """
    g = np.asarray(groups, dtype=np.int64).ravel()
    X = np.asarray(src, dtype=np.float64).reshape(-1, 3)
    Y = np.asarray(dst, dtype=np.float64).reshape(-1, 3)
    N = np.asarray(dst_normals, dtype=np.float64).reshape(-1, 3)
    w = np.asarray(weights, dtype=np.float64).ravel()
    if not (X.shape == Y.shape == N.shape) or w.shape != (len(X),) or g.shape != (len(X),):
        raise ValueError("src, dst, dst_normals and weights must describe the same N correspondences")
    if len(g) and (g.min() < 0 or g.max() >= n_groups):
        raise ValueError(f"group indices must lie in [0, {n_groups})")
    counts = np.bincount(g, minlength=n_groups)
    wsum = np.bincount(g, weights=w, minlength=n_groups)
    if np.any(counts < 6) or np.any(wsum <= 0):
        raise ValueError(f"need at least 6 weighted correspondences per problem, got {counts.min() if n_groups else 0}")
    c = np.stack([np.bincount(g, weights=w * X[:, k], minlength=n_groups) for k in range(3)], axis=1) / wsum[:, None]
    Xc, Yc = X - c[g], Y - c[g]  # linearise about the weighted centroid: better conditioned
    J = np.concatenate([_cross_rows(Xc, N), N], axis=1)  # (N, 6): d(residual)/d(omega, t)
    r = np.einsum("ij,ij->i", Xc - Yc, N)
    G = _grouped_gram(g, n_groups, _gram_columns(Xc, Yc, J, r), w)
    A = G[:, :6, :6].copy()  # sum w J J^T
    b = -G[:, :6, 6]  # -sum w J r
    if point_weight > 0:
        _add_point_terms(A, b, G, point_weight)
    if anchors is not None and np.size(anchors[0]):
        ga = np.asarray(anchors[0], dtype=np.int64).ravel()
        Xa = np.asarray(anchors[1], dtype=np.float64).reshape(-1, 3) - c[ga]
        Ya = np.asarray(anchors[2], dtype=np.float64).reshape(-1, 3) - c[ga]
        Ga = _grouped_gram(ga, n_groups, _gram_columns(Xa, Ya), np.asarray(anchors[3], dtype=np.float64).ravel())
        _add_point_terms(A, b, Ga, 1.0)
    trace = np.trace(A, axis1=1, axis2=2)
    x = np.linalg.solve(A + 1e-12 * trace[:, None, None] * np.eye(6), b[..., None])[..., 0]
    R = rotvecs_to_R(x[:, :3])
    # the step rotates about c: p -> R (p - c) + c + t
    T = np.tile(np.eye(4), (n_groups, 1, 1))
    T[:, :3, :3] = R
    T[:, :3, 3] = c + x[:, 3:] - np.einsum("gij,gj->gi", R, c)
    return T


# Columns of the per-correspondence rows whose weighted Gram matrix holds every sum the normal
# equations need: J (0:6), r (6), X (7:10), d = X - Y (10:13), X x d (13:16), 1 (16).
_J, _R, _X, _D, _XD, _ONE = slice(0, 6), 6, slice(7, 10), slice(10, 13), slice(13, 16), 16


def _gram_columns(X: np.ndarray, Y: np.ndarray, J: np.ndarray | None = None, r: np.ndarray | None = None) -> np.ndarray:
    """(N, 17) rows [J, r, X, X - Y, X x (X - Y), 1] (J and r zero for point-only terms)."""
    F = np.zeros((len(X), 17))
    if J is not None:
        F[:, _J], F[:, _R] = J, r
    d = X - Y
    F[:, _X], F[:, _D], F[:, _XD], F[:, _ONE] = X, d, _cross_rows(X, d), 1.0
    return F


def _grouped_gram(groups: np.ndarray, n_groups: int, F: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(G, k, k) ``sum_{i in group} w_i F_i F_i^T`` of (N, k) rows, as one batched matmul of the
    rows padded per group (no (N, k, k) intermediate, no Python loop over groups)."""
    order = np.argsort(groups, kind="stable")
    gs = groups[order]
    counts = np.bincount(gs, minlength=n_groups)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pos = np.arange(len(gs)) - starts[gs]
    padded = np.zeros((n_groups, max(int(counts.max(initial=0)), 1), F.shape[1]))
    padded[gs, pos] = F[order]
    weighted = np.zeros(padded.shape[:2])
    weighted[gs, pos] = w[order]
    return np.matmul(np.transpose(padded * weighted[..., None], (0, 2, 1)), padded)


def _add_point_terms(A: np.ndarray, b: np.ndarray, G: np.ndarray, scale: float) -> None:
    """Add ``scale sum w |X + omega x X + t - Y|^2`` (Jacobian ``[-[X]x, I]``) to the (G, 6, 6)
    normal equations, reading the sums from the grouped Gram matrices of :func:`_gram_columns` rows."""
    Sxx = G[:, _X, _X]
    Sx = G[:, _X, _ONE]
    A[:, :3, :3] += scale * (np.trace(Sxx, axis1=1, axis2=2)[:, None, None] * np.eye(3) - Sxx)  # sum w [X]x^T [X]x
    A_rt = scale * skews(Sx)  # sum w (-[X]x)^T = [sum w X]x
    A[:, :3, 3:] += A_rt
    A[:, 3:, :3] += np.transpose(A_rt, (0, 2, 1))
    A[:, 3:, 3:] += scale * G[:, _ONE, _ONE][:, None, None] * np.eye(3)
    b[:, :3] -= scale * G[:, _XD, _ONE]
    b[:, 3:] -= scale * G[:, _D, _ONE]


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (N, 3) arrays: ``np.cross`` without its axis shuffling, which
    dominates for the few hundred points of an ICP step (called ~50 000 times per benchmark pass)."""
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def tukey_weights(distances: ArrayLike, scale: float) -> NDArray[np.float64]:
    """Tukey biweight ``(1 - (d / scale)^2)^2`` of residual distances, 0 beyond ``scale``."""
    d = np.asarray(distances, dtype=np.float64)
    return np.clip(1.0 - (d / scale) ** 2, 0.0, None) ** 2


def batched_kabsch(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(B, 4, 4) rigid transforms mapping (B, k, 3) ``X`` onto ``Y`` (unweighted, det +1)."""
    cx = X.mean(axis=1, keepdims=True)
    cy = Y.mean(axis=1, keepdims=True)
    H = (X - cx).transpose(0, 2, 1) @ (Y - cy)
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
    res = np.linalg.norm(X @ Ts[:, :3, :3].transpose(0, 2, 1) + Ts[:, None, :3, 3] - Y[None], axis=2)
    counts = (res < inlier_dist).sum(axis=1)
    best = int(np.argmax(counts))
    inl = res[best] < inlier_dist
    if inl.sum() < min_inliers:
        return None, np.zeros(n, dtype=bool)
    T = weighted_procrustes(X[inl], Y[inl])
    inl = np.linalg.norm(X @ T[:3, :3].T + T[:3, 3] - Y, axis=1) < inlier_dist
    return T, inl
