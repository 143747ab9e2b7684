import numpy as np
import pytest

from sinref_app.estimation.loop import focalise
from sinref_app.geometry import apply_T, make_T, random_rotation, rotation_error_deg, rotvec_to_R
from sinref_app.geometry.registration import point_to_plane_step, tukey_weights, weighted_procrustes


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


def _sphere_patch(rng, n=400):
    P = rng.normal(size=(n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    return 0.05 * P, P.copy()  # 5 cm sphere: points (m) and outward normals


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_point_to_plane_step_converges_in_a_few_iterations(seed):
    rng = np.random.default_rng(seed)
    Q, N = _sphere_patch(rng)
    Q = Q + [0.0, 0.0, 0.6]  # in front of a camera
    T_true = make_T(rotvec_to_R(rng.normal(size=3) * 0.06), rng.normal(size=3) * 0.006)  # ~6 deg, ~1 cm
    src = apply_T(np.linalg.inv(T_true), Q)  # T_true maps src onto Q
    T = np.eye(4)
    for _ in range(3):
        T = point_to_plane_step(apply_T(T, src), Q, N, np.ones(len(Q))) @ T
    assert np.abs(apply_T(T, src) - Q).max() < 1e-5  # Gauss-Newton: quadratic convergence
    # at the solution the step is the identity
    assert np.allclose(point_to_plane_step(Q, Q, N, np.ones(len(Q))), np.eye(4), atol=1e-9)


def test_point_to_plane_step_is_conditioned_on_a_flat_view_and_rejects_bad_input():
    rng = np.random.default_rng(3)
    Q = np.c_[rng.uniform(-0.05, 0.05, (300, 2)), np.full(300, 0.5)]  # a plane: sliding is free
    N = np.tile([0.0, 0.0, -1.0], (300, 1))
    src = Q + [0.004, -0.003, 0.01]
    T = point_to_plane_step(src, Q, N, np.ones(300), point_weight=0.1)
    assert np.isfinite(T).all()
    moved = apply_T(T, src)
    assert np.abs(moved[:, 2] - 0.5).max() < 1e-6  # the plane term is solved exactly
    assert np.abs(moved[:, :2] - Q[:, :2]).max() < 0.005  # and the point term damps the sliding
    with pytest.raises(ValueError):
        point_to_plane_step(src[:3], Q[:3], N[:3], np.ones(3))
    with pytest.raises(ValueError):
        point_to_plane_step(src, Q, N, np.ones(5))


def test_point_to_plane_step_anchors_fix_the_turn_geometry_leaves_free():
    """A cylinder turned about its axis fits its own surface: only the anchor pairs (texture
    matches) say by how much it turned."""
    from sinref_app.geometry import rotvec_to_R

    rng = np.random.default_rng(4)
    phi, z = rng.uniform(0, 2 * np.pi, 600), rng.uniform(-0.05, 0.05, 600)
    Q = np.c_[0.04 * np.cos(phi), 0.04 * np.sin(phi), z] + [0.1, 0.0, 0.6]
    N = np.c_[np.cos(phi), np.sin(phi), np.zeros(600)]
    axis_point = np.array([0.1, 0.0, 0.6])
    R = rotvec_to_R([0.0, 0.0, 0.15])  # 8.6 degrees about the cylinder's axis
    T_true = make_T(R, axis_point - R @ axis_point)
    src = apply_T(np.linalg.inv(T_true), Q)
    anchors_src, anchors_dst = src[:8], Q[:8]
    T = np.eye(4)
    for _ in range(4):
        moved = apply_T(T, src)
        T = point_to_plane_step(moved, Q, N, np.ones(600), point_weight=0.0,
                                anchors=(apply_T(T, anchors_src), anchors_dst, np.full(8, 50.0))) @ T
    assert rotation_error_deg(T[:3, :3], R) < 0.05 and np.abs(apply_T(T, src) - Q).max() < 1e-4


def _dense_step(X, Y, N, w, point_weight, anchors):
    """The Gauss-Newton step written out as one stacked least-squares problem (the definition)."""
    from sinref_app.geometry import rotvec_to_R
    from sinref_app.geometry.transforms import skew

    c = (w @ X) / w.sum()
    rows, res = [], []
    for x, y, n, wi in zip(X - c, Y - c, N, w):  # plane rows: n . (x + omega x x + t - y)
        rows.append(np.sqrt(wi) * np.r_[np.cross(x, n), n])
        res.append(np.sqrt(wi) * n @ (x - y))
    point_rows = [(x, y, point_weight * wi) for x, y, wi in zip(X - c, Y - c, w)]
    point_rows += [(x - c, y - c, wi) for x, y, wi in zip(*anchors)]
    for x, y, wi in point_rows:  # point rows: x + omega x x + t - y
        rows.extend(np.sqrt(wi) * np.c_[-skew(x), np.eye(3)])
        res.extend(np.sqrt(wi) * (x - y))
    sol = np.linalg.lstsq(np.array(rows), -np.array(res), rcond=None)[0]
    R = rotvec_to_R(sol[:3])
    return make_T(R, c + sol[3:] - R @ c)


def test_grouped_point_to_plane_steps_solve_each_problem_as_written_out():
    """Several ICP problems solved in one call (rows of the groups interleaved, anchors on some)
    give each problem's own least-squares step."""
    from sinref_app.geometry.registration import point_to_plane_steps

    rng = np.random.default_rng(5)
    n_groups, n = 4, 240
    g = rng.permutation(np.repeat(np.arange(n_groups), n // n_groups))  # interleaved on purpose
    X = rng.normal(size=(n, 3)) * 0.05 + [0.0, 0.0, 0.6]
    N = rng.normal(size=(n, 3))
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    Y = X + rng.normal(size=(n, 3)) * 0.004
    w = rng.uniform(0.1, 1.0, n)
    ga = np.array([1, 1, 3, 3, 3])  # groups 0 and 2 have no anchors
    Xa, Ya = rng.normal(size=(5, 3)) * 0.05, rng.normal(size=(5, 3)) * 0.05
    wa = rng.uniform(1.0, 5.0, 5)
    T = point_to_plane_steps(g, n_groups, X, Y, N, w, 0.1, (ga, Xa, Ya, wa))
    assert T.shape == (n_groups, 4, 4)
    for k in range(n_groups):
        sel, sel_a = g == k, ga == k
        expected = _dense_step(X[sel], Y[sel], N[sel], w[sel], 0.1, (Xa[sel_a], Ya[sel_a], wa[sel_a]))
        np.testing.assert_allclose(T[k], expected, atol=1e-9)
        single = point_to_plane_step(X[sel], Y[sel], N[sel], w[sel], 0.1, (Xa[sel_a], Ya[sel_a], wa[sel_a]))
        np.testing.assert_allclose(single, expected, atol=1e-9)
    with pytest.raises(ValueError, match="at least 6"):  # a group with too few rows
        point_to_plane_steps(np.r_[g[:-3], [4, 4, 4]], 5, X, Y, N, w)
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        point_to_plane_steps(np.r_[g[:-1], [7]], 4, X, Y, N, w)


def test_tukey_weights_fall_from_one_to_zero_at_the_scale():
    w = tukey_weights([0.0, 0.5, 1.0, 2.0], 1.0)
    np.testing.assert_allclose(w, [1.0, 0.5625, 0.0, 0.0])
