import numpy as np
import pytest

from sinref_app.estimation.loop import focalise
from sinref_app.geometry import apply_T, make_T, random_rotation, rotation_error_deg
from sinref_app.geometry.registration import weighted_procrustes


def test_weighted_procrustes_recovers_transform_and_ignores_zero_weight_outliers():
    rng = np.random.default_rng(3)
    T = make_T(random_rotation(rng), rng.normal(size=3))
    src = rng.normal(size=(50, 3))
    dst = apply_T(T, src)
    dst[:10] += rng.normal(scale=5.0, size=(10, 3))  # outliers
    w = np.ones(50)
    w[:10] = 0
    est = weighted_procrustes(src, dst, w)
    np.testing.assert_allclose(est, T, atol=1e-9)
    assert rotation_error_deg(weighted_procrustes(src, dst)[:3, :3], T[:3, :3]) > 0.5  # outliers hurt unweighted


def test_weighted_procrustes_never_returns_a_reflection():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(20, 3))
    dst = src * [1, 1, -1]  # a mirrored copy: the best proper rotation is still a rotation
    T = weighted_procrustes(src, dst)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_weighted_procrustes_rejects_bad_input():
    with pytest.raises(ValueError, match="at least 3"):
        weighted_procrustes(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="zero"):
        weighted_procrustes(np.eye(3), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="same shape"):
        weighted_procrustes(np.zeros((4, 3)), np.zeros((5, 3)))


def test_focalise_is_the_inverse_pose():
    rng = np.random.default_rng(5)
    T = make_T(random_rotation(rng), rng.normal(size=3))
    P_obj = rng.normal(size=(10, 3))
    np.testing.assert_allclose(focalise(apply_T(T, P_obj), T), P_obj, atol=1e-12)


def test_ransac_rigid_finds_the_motion_among_outliers_and_is_deterministic():
    from sinref_app.geometry.registration import batched_kabsch, ransac_rigid

    rng = np.random.default_rng(7)
    T = make_T(random_rotation(rng), rng.normal(size=3) * 0.1)
    src = rng.uniform(-0.1, 0.1, size=(200, 3))
    dst = apply_T(T, src) + rng.normal(scale=0.001, size=(200, 3))
    outliers = rng.random(200) < 0.7  # 70 % wrong matches
    dst[outliers] = rng.uniform(-0.3, 0.3, size=(outliers.sum(), 3))
    T1, inl = ransac_rigid(src, dst, 0.005, np.random.default_rng(0))
    T2, _ = ransac_rigid(src, dst, 0.005, np.random.default_rng(0))
    np.testing.assert_array_equal(T1, T2)
    assert rotation_error_deg(T1[:3, :3], T[:3, :3]) < 1.0 and np.linalg.norm(T1[:3, 3] - T[:3, 3]) < 0.003
    assert inl[~outliers].mean() > 0.95 and inl[outliers].mean() < 0.05
    # batched Kabsch agrees with the weighted one
    X = rng.normal(size=(5, 4, 3))
    Y = np.stack([apply_T(T, x) for x in X])
    np.testing.assert_allclose(batched_kabsch(X, Y), np.stack([T] * 5), atol=1e-9)
    assert ransac_rigid(src[:2], dst[:2], 0.005, np.random.default_rng(0))[0] is None
