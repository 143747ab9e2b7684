import numpy as np
import pytest

from sinref_app.errors import IntrinsicsError, InvalidDepthError, InvalidMaskError
from sinref_app.geometry import (
    CameraIntrinsics, backproject_depth, depth_to_metres, farthest_point_sample_indices, masked_point_cloud,
    project_points, sample_to_n_indices, voxel_downsample_indices,
)

K = CameraIntrinsics(600.0, 610.0, 320.0, 240.0, 640, 480)


def test_backproject_then_project_returns_the_pixels():
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.3, 2.0, size=(480, 640))
    xyz = backproject_depth(depth, K)
    v, u = 123, 456
    uv = project_points(xyz[v, u][None], K)[0]
    np.testing.assert_allclose(uv, [u, v], atol=1e-9)
    assert xyz[v, u, 2] == pytest.approx(depth[v, u])


def test_depth_units_are_explicit():
    raw = np.array([[1000, 0], [65535, 500]], dtype=np.uint16)
    d = depth_to_metres(raw, 1e-3)
    np.testing.assert_allclose(d, [[1.0, 0.0], [65.535, 0.5]])
    nan = np.array([[np.nan, -1.0], [np.inf, 2.0]])
    np.testing.assert_allclose(depth_to_metres(nan, 1.0), [[0, 0], [0, 2.0]])
    with pytest.raises(InvalidDepthError):
        depth_to_metres(raw, 0.0)
    with pytest.raises(InvalidDepthError):
        depth_to_metres(np.zeros((2, 2, 3)), 1.0)


def test_intrinsics_validation():
    with pytest.raises(IntrinsicsError, match="outside"):
        CameraIntrinsics(600, 600, 640.0, 360.0, 640, 480)  # 1280x720 principal point on a VGA image
    with pytest.raises(IntrinsicsError, match="positive"):
        CameraIntrinsics(-1, 600, 320, 240, 640, 480)
    with pytest.raises(IntrinsicsError, match="640x480"):
        K.check_image(np.zeros((720, 1280)))
    K2 = CameraIntrinsics.from_K(K.K, 640, 480)
    assert K2 == K
    assert CameraIntrinsics.from_dict(K.to_dict()) == K


def test_masked_point_cloud_colours_and_errors():
    depth = np.zeros((480, 640))
    mask = np.zeros((480, 640), bool)
    mask[100:110, 200:220] = True
    depth[100:110, 200:210] = 1.0  # only half of the mask has depth
    rgb = np.zeros((480, 640, 3), np.uint8)
    rgb[..., 0] = 255
    cloud = masked_point_cloud(depth, mask, K, rgb)
    assert len(cloud) == 100
    np.testing.assert_allclose(cloud.colors, np.tile([1.0, 0, 0], (100, 1)))
    np.testing.assert_allclose(cloud.points[:, 2], 1.0)
    with pytest.raises(InvalidMaskError, match="empty"):
        masked_point_cloud(depth, np.zeros_like(mask), K)
    with pytest.raises(InvalidMaskError, match="only 100"):
        masked_point_cloud(depth, mask, K, min_points=500)


def test_farthest_point_sampling_is_deterministic_and_spread():
    rng = np.random.default_rng(0)
    P = rng.normal(size=(2000, 3))
    a = farthest_point_sample_indices(P, 64)
    b = farthest_point_sample_indices(P, 64)
    np.testing.assert_array_equal(a, b)
    assert len(set(a.tolist())) == 64
    # FPS spreads points: min pairwise distance is larger than for the first 64 points
    def min_dist(Q):
        d = np.linalg.norm(Q[:, None] - Q[None], axis=-1)
        return d[np.triu_indices(len(Q), 1)].min()

    assert min_dist(P[a]) > 2 * min_dist(P[:64])
    idx = sample_to_n_indices(P[:10], 25)
    assert len(idx) == 25 and set(idx.tolist()) == set(range(10))


def test_voxel_downsample_one_point_per_voxel():
    P = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.51, 0.0, 0.0], [0.52, 0.01, 0.0]])
    idx = voxel_downsample_indices(P, 0.1)
    assert len(idx) == 2
    with pytest.raises(ValueError):
        voxel_downsample_indices(P, 0)


def test_points_seen_in_frame_need_mask_depth_and_the_camera_in_front():
    from sinref_app.geometry.camera import CameraIntrinsics, points_seen_in_frame
    from sinref_app.geometry import make_T

    K = CameraIntrinsics(100.0, 100.0, 32.0, 24.0, 64, 48)
    depth = np.full((48, 64), 1.0)
    depth[:, :8] = 0.0  # no depth on the left edge
    mask = np.zeros((48, 64), bool)
    mask[10:40, :40] = True
    T = make_T(np.eye(3), [0.0, 0.0, 1.0])  # object frame 1 m in front of the camera
    pts = np.array([
        [0.0, 0.0, 0.0],      # on the measured surface, in the mask: seen
        [0.0, 0.0, 0.2],      # 20 cm behind it: hidden
        [0.1, 0.0, 0.0],      # pixel (42, 24): outside the mask
        [-0.3, 0.0, 0.0],     # pixel (2, 24): in the mask, no depth
        [0.0, 0.0, -2.0],     # behind the camera
        [5.0, 0.0, 0.0],      # beyond the image border
    ])
    seen, u, v = points_seen_in_frame(pts, T, depth, mask, K, 0.01)
    assert seen.tolist() == [True, False, False, False, False, False]
    assert u.min() >= 0 and u.max() < 64 and v.min() >= 0 and v.max() < 48
    assert (u[0], v[0]) == (32, 24)
