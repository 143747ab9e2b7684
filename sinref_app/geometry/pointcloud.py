"""Point-cloud utilities in NumPy: voxel and farthest-point downsampling.

Convention: point arrays are (N, 3) float64 in metres; optional per-point attributes (colours,
features) are (N, C) arrays with the same row order and are subsampled with the same indices.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray


def voxel_downsample_indices(points: ArrayLike, voxel_size: float) -> NDArray[np.int64]:
    """Indices of one representative point per occupied voxel (the point nearest the voxel's mean).

    Deterministic: the result is sorted by index and does not depend on any RNG.
    """
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(P) == 0:
        return np.zeros(0, dtype=np.int64)
    keys = np.floor(P / voxel_size).astype(np.int64)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, P)
    means = sums / counts[:, None]
    dist = np.linalg.norm(P - means[inverse], axis=1)
    order = np.lexsort((dist, inverse))  # by voxel, then by distance to the voxel mean
    first = np.ones(len(order), dtype=bool)
    first[1:] = inverse[order][1:] != inverse[order][:-1]
    return np.sort(order[first])


def farthest_point_sample_indices(points: ArrayLike, n: int, start_index: int | None = None) -> NDArray[np.int64]:
    """Greedy farthest-point sampling of ``n`` indices.

    Deterministic: starts from ``start_index`` or, by default, from the point farthest from the
    centroid. If ``n >= len(points)`` all indices are returned (in FPS order) — no duplicates.
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    N = len(P)
    if N == 0 or n <= 0:
        return np.zeros(0, dtype=np.int64)
    n = min(n, N)
    if start_index is None:
        start_index = int(np.argmax(np.linalg.norm(P - P.mean(0), axis=1)))
    idx = np.empty(n, dtype=np.int64)
    idx[0] = start_index
    d2 = np.sum((P - P[start_index]) ** 2, axis=1)
    for i in range(1, n):
        j = int(np.argmax(d2))
        idx[i] = j
        d2 = np.minimum(d2, np.sum((P - P[j]) ** 2, axis=1))
    return idx


def sample_to_n_indices(points: ArrayLike, n: int, rng: np.random.Generator | None = None) -> NDArray[np.int64]:
    """Exactly ``n`` indices: FPS if there are more points, random repeats (from ``rng``) if fewer."""
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(P) == 0:
        raise ValueError("cannot sample from an empty point cloud")
    if len(P) >= n:
        return farthest_point_sample_indices(P, n)
    rng = rng or np.random.default_rng(0)
    extra = rng.choice(len(P), n - len(P), replace=True)
    return np.concatenate([np.arange(len(P)), extra])
