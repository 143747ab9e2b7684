"""Rigid transforms in NumPy.

Convention
----------
``T_a2b`` is a 4x4 homogeneous matrix that maps points expressed in frame ``a`` into frame
``b``: ``p_b = R_a2b @ p_a + t_a2b``. Composition reads right to left:
``T_a2c = compose(T_b2c, T_a2b)``. Point arrays are row-major ``(N, 3)``. Translations are in
metres, angles in radians unless a name ends in ``_deg``. Quaternions are written ``quat_xyzw``
(scalar last, as ROS / scipy) wherever they appear.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def make_T(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """4x4 transform from a 3x3 rotation ``R`` and translation ``t`` (3,), metres."""
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def identity() -> FloatArray:
    """The identity transform."""
    return np.eye(4)


def check_T(T: ArrayLike, *, atol: float = 1e-5) -> FloatArray:
    """Return ``T`` as float64 4x4 after checking it is a proper rigid transform.

    Raises
    ------
    ValueError
        if the shape is wrong, values are not finite, the last row is not ``[0, 0, 0, 1]`` or the
        rotation block is not orthonormal with determinant +1 (within ``atol``).
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"transform must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError("transform contains NaN or infinite values")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=atol):
        raise ValueError(f"last row of transform must be [0 0 0 1], got {T[3]}")
    R = T[:3, :3]
    # entries of a rotation lie in [-1, 1]: refusing larger ones first keeps R @ R.T from overflowing
    if np.any(np.abs(R) > 1.0 + atol) or not np.allclose(R @ R.T, np.eye(3), atol=atol) or abs(np.linalg.det(R) - 1) > atol:
        raise ValueError("rotation block of transform is not orthonormal with det +1")
    return T


def invert_T(T_a2b: ArrayLike) -> FloatArray:
    """Inverse rigid transform ``T_b2a`` (uses R^T, never a general matrix inverse)."""
    T = np.asarray(T_a2b, dtype=np.float64)
    R = T[:3, :3]
    t = T[:3, 3]
    return make_T(R.T, -R.T @ t)


def compose(*transforms: ArrayLike) -> FloatArray:
    """Matrix product of transforms, right to left: ``compose(T_b2c, T_a2b) == T_a2c``."""
    out = np.eye(4)
    for T in transforms:
        out = out @ np.asarray(T, dtype=np.float64)
    return out


def apply_T(T_a2b: ArrayLike, points_a: ArrayLike) -> FloatArray:
    """Map ``(N, 3)`` points from frame a into frame b."""
    T = np.asarray(T_a2b, dtype=np.float64)
    P = np.asarray(points_a, dtype=np.float64).reshape(-1, 3)
    return P @ T[:3, :3].T + T[:3, 3]


def orthonormalize(R: ArrayLike) -> FloatArray:
    """Nearest rotation matrix (Frobenius norm) to ``R`` via SVD, with det +1.

    Annotated datasets (e.g. LM-O) store slightly non-orthonormal rotations; call this before
    comparing rotations tightly.
    """
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64).reshape(3, 3))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_angle(R: ArrayLike) -> float:
    """Rotation angle of ``R`` in radians, in [0, pi]."""
    R = np.asarray(R, dtype=np.float64)
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


def rotation_error_deg(R_est: ArrayLike, R_gt: ArrayLike) -> float:
    """Geodesic angle between two rotations, degrees: angle of ``R_est^T R_gt``."""
    R_est = np.asarray(R_est, dtype=np.float64)
    R_gt = np.asarray(R_gt, dtype=np.float64)
    return float(np.degrees(rotation_angle(R_est.T @ R_gt)))


def rotation_errors_deg(R_ests: ArrayLike, R_gt: ArrayLike) -> FloatArray:
    """(n,) geodesic angles (degrees) between each of the (n, 3, 3) ``R_ests`` and ``R_gt``, as
    :func:`rotation_error_deg` (the trace of ``R_est^T R_gt`` is the sum of the elementwise product)."""
    R_ests = np.asarray(R_ests, dtype=np.float64).reshape(-1, 3, 3)
    c = (np.einsum("nij,ij->n", R_ests, np.asarray(R_gt, dtype=np.float64)) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def translation_error(t_est: ArrayLike, t_gt: ArrayLike) -> float:
    """Euclidean distance between translations, in the translations' unit."""
    return float(np.linalg.norm(np.asarray(t_est, float).ravel() - np.asarray(t_gt, float).ravel()))


def _one_vector(v: ArrayLike) -> FloatArray:
    a = np.asarray(v, dtype=np.float64).ravel()
    if a.shape != (3,):
        raise ValueError(f"expected a 3-vector, got {a.size} values")
    return a


def skew(v: ArrayLike) -> FloatArray:
    """Cross-product matrix ``[v]_x`` with ``[v]_x @ w == cross(v, w)``."""
    return skews(_one_vector(v))[0]


def rotvec_to_R(rotvec: ArrayLike) -> FloatArray:
    """Rotation matrix from an axis-angle vector (axis * angle, radians), Rodrigues' formula."""
    return rotvecs_to_R(_one_vector(rotvec))[0]


def skews(v: ArrayLike) -> FloatArray:
    """(n, 3, 3) cross-product matrices of (n, 3) vectors (the batched :func:`skew`)."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S


def rotvecs_to_R(rotvecs: ArrayLike) -> FloatArray:
    """(n, 3, 3) rotation matrices of (n, 3) axis-angle vectors (axis * angle, radians), Rodrigues'
    formula; below 1e-12 rad its first-order form."""
    v = np.asarray(rotvecs, dtype=np.float64).reshape(-1, 3)
    theta = np.linalg.norm(v, axis=1)
    small = theta < 1e-12
    K = skews(v / np.where(small, 1.0, theta)[:, None])
    s = np.where(small, 1.0, np.sin(theta))[:, None, None]
    c = np.where(small, 0.0, 1 - np.cos(theta))[:, None, None]
    R = np.eye(3) + s * K + c * (K @ K)
    R[small] = np.eye(3) + skews(v[small])
    return R


def R_to_rotvec(R: ArrayLike) -> FloatArray:
    """Axis-angle vector (radians) of a rotation matrix; stable near 0 and pi."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(orthonormalize(R)).as_rotvec()


def quat_xyzw_to_R(quat_xyzw: ArrayLike) -> FloatArray:
    """Rotation matrix from a unit quaternion in (x, y, z, w) order (normalised first)."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(quat_xyzw, dtype=np.float64).ravel()
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-12:
        raise ValueError(f"quaternion must be 4 finite values with non-zero norm, got {q}")
    return Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()


def R_to_quat_xyzw(R: ArrayLike) -> FloatArray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, with w >= 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(orthonormalize(R)).as_quat()
    return q if q[3] >= 0 else -q


def random_rotation(rng: np.random.Generator) -> FloatArray:
    """Uniformly distributed random rotation (Haar measure) from ``rng``."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return quat_xyzw_to_R(q)


def look_at(eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0)) -> FloatArray:
    """``T_cam2world`` of an OpenCV camera (x right, y down, z forward) at ``eye`` looking at ``target``."""
    eye = np.asarray(eye, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along `up`: pick any perpendicular
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)
