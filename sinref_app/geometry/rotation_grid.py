"""Near-uniform deterministic rotation sets (super-Fibonacci spirals, M. Alexa, CVPR 2022)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from sinref_app.geometry.transforms import quat_xyzw_to_R


def super_fibonacci_rotations(n: int) -> np.ndarray:
    """(n, 3, 3) rotations spread near-uniformly over SO(3); deterministic for a given ``n``.

    With n = 300 a rotation's nearest neighbour in the set is roughly 20-30 degrees away.
    Computed once per ``n`` (a fresh copy is returned, so callers may modify it).
    """
    return _super_fibonacci(int(n)).copy()


@lru_cache(maxsize=8)
def _super_fibonacci(n: int) -> np.ndarray:
    phi = np.sqrt(2.0)
    psi = 1.533751168755204288118041
    i = np.arange(n) + 0.5
    s = i / n
    r, r2 = np.sqrt(s), np.sqrt(1.0 - s)
    alpha = 2 * np.pi * i / phi
    beta = 2 * np.pi * i / psi
    q = np.stack([r * np.sin(alpha), r * np.cos(alpha), r2 * np.sin(beta), r2 * np.cos(beta)], axis=1)
    return np.stack([quat_xyzw_to_R(x) for x in q])
