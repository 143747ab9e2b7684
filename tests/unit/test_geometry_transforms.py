import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sinref_app.geometry import (
    R_to_quat_xyzw, R_to_rotvec, apply_T, check_T, compose, invert_T, look_at, make_T, orthonormalize,
    quat_xyzw_to_R, random_rotation, rotation_error_deg, rotation_errors_deg, rotvec_to_R, translation_error,
)

seeds = st.integers(min_value=0, max_value=2**31 - 1)


def random_T(rng):
    return make_T(random_rotation(rng), rng.normal(size=3))


@given(seeds)
@settings(max_examples=40, deadline=None)
def test_inverse_round_trip(seed):
    rng = np.random.default_rng(seed)
    T = random_T(rng)
    np.testing.assert_allclose(compose(T, invert_T(T)), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(invert_T(T), np.linalg.inv(T), atol=1e-10)


@given(seeds)
@settings(max_examples=40, deadline=None)
def test_compose_is_right_to_left(seed):
    rng = np.random.default_rng(seed)
    T_a2b, T_b2c = random_T(rng), random_T(rng)
    p_a = rng.normal(size=(5, 3))
    np.testing.assert_allclose(apply_T(compose(T_b2c, T_a2b), p_a), apply_T(T_b2c, apply_T(T_a2b, p_a)), atol=1e-12)


@given(seeds)
@settings(max_examples=40, deadline=None)
def test_rotvec_and_quaternion_round_trips(seed):
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    np.testing.assert_allclose(rotvec_to_R(R_to_rotvec(R)), R, atol=1e-9)
    q = R_to_quat_xyzw(R)
    assert q[3] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(quat_xyzw_to_R(q), R, atol=1e-12)


def test_quaternion_convention_is_xyzw():
    # 90 degrees about z: (x, y, z, w) = (0, 0, sin 45, cos 45)
    R = quat_xyzw_to_R([0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


@given(seeds)
@settings(max_examples=30, deadline=None)
def test_rotation_error_is_invariant_and_symmetric(seed):
    rng = np.random.default_rng(seed)
    A, B, C = random_rotation(rng), random_rotation(rng), random_rotation(rng)
    e = rotation_error_deg(A, B)
    assert e == pytest.approx(rotation_error_deg(B, A), abs=1e-6)
    assert e == pytest.approx(rotation_error_deg(C @ A, C @ B), abs=1e-6)  # left invariance
    assert e == pytest.approx(rotation_error_deg(A @ C, B @ C), abs=1e-6)  # right invariance
    assert 0 <= e <= 180


@given(seeds)
@settings(max_examples=20, deadline=None)
def test_batched_rotation_errors_match_the_single_ones(seed):
    rng = np.random.default_rng(seed)
    Rs = np.stack([random_rotation(rng) for _ in range(5)] + [np.eye(3)])
    R = random_rotation(rng)
    expected = [rotation_error_deg(A, R) for A in Rs]
    np.testing.assert_allclose(rotation_errors_deg(Rs, R), expected, atol=1e-6)
    assert rotation_errors_deg(R[None], R)[0] == pytest.approx(0.0, abs=1e-5)


def test_rotation_error_known_value():
    assert rotation_error_deg(np.eye(3), rotvec_to_R([0, 0, np.radians(30)])) == pytest.approx(30)
    assert translation_error([0, 0, 0], [3, 4, 0]) == pytest.approx(5)


def test_orthonormalize_fixes_lmo_like_rotation():
    rng = np.random.default_rng(0)
    R_true = random_rotation(rng)
    Ro = orthonormalize(R_true + 2e-3 * rng.normal(size=(3, 3)))
    np.testing.assert_allclose(Ro @ Ro.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(Ro) == pytest.approx(1)
    assert rotation_error_deg(Ro, R_true) < 0.5


def test_check_T_rejects_bad_transforms():
    with pytest.raises(ValueError, match="4x4"):
        check_T(np.eye(3))
    bad = np.eye(4)
    bad[0, 0] = 2
    with pytest.raises(ValueError, match="orthonormal"):
        check_T(bad)
    refl = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(ValueError, match="det"):
        check_T(refl)
    nan = np.eye(4)
    nan[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        check_T(nan)


def test_look_at_points_the_optical_axis_at_the_target():
    T_cam2world = look_at([1.0, 0.5, 1.0], [0, 0, 0])
    z_world = T_cam2world[:3, :3] @ [0, 0, 1]
    d = -np.array([1.0, 0.5, 1.0]) / np.linalg.norm([1.0, 0.5, 1.0])
    np.testing.assert_allclose(z_world, d, atol=1e-12)
    check_T(T_cam2world)
    # the target lies on the optical axis in front of the camera
    p = apply_T(invert_T(T_cam2world), [[0, 0, 0]])[0]
    assert p[2] > 0 and abs(p[0]) < 1e-12 and abs(p[1]) < 1e-12


def test_batched_rodrigues_and_cross_matrices():
    """rotvecs_to_R / skews over many vectors: proper rotations by the right angle about the
    right axis (zero and tiny angles included), cross products; the single forms check sizes."""
    from sinref_app.geometry.transforms import skew, skews, rotvecs_to_R

    rng = np.random.default_rng(3)
    v = np.r_[rng.normal(size=(5, 3)), [[0.0, 0.0, 0.0], [1e-14, 0.0, 0.0]]]
    R = rotvecs_to_R(v)
    for vi, Ri in zip(v, R):
        np.testing.assert_allclose(Ri @ Ri.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(Ri) == pytest.approx(1.0)
        np.testing.assert_allclose(Ri @ vi, vi, atol=1e-12)  # the axis stays put
        angle = np.degrees(np.linalg.norm(vi)) % 360.0
        assert rotation_error_deg(np.eye(3), Ri) == pytest.approx(min(angle, 360.0 - angle), abs=1e-6)
        np.testing.assert_allclose(rotvec_to_R(vi), Ri)
    w = rng.normal(size=3)
    for vi, Si in zip(v, skews(v)):
        np.testing.assert_allclose(Si @ w, np.cross(vi, w), atol=1e-12)
        np.testing.assert_allclose(skew(vi), Si)
    with pytest.raises(ValueError, match="3-vector"):
        rotvec_to_R([1.0, 2.0])
    with pytest.raises(ValueError, match="3-vector"):
        skew(np.zeros(6))
