"""The verifier's warp: reference points carried into the query crop by a pose, against hand-computed pixels."""

import numpy as np
import pytest

from sinref_app.errors import InvalidMaskError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.model.verifier_features import (
    CropWindow,
    QueryCrop,
    ReferencePoints,
    crop_window,
    pose_agreement,
    pose_channels,
    project_to_crop,
    zbuffer,
)

K = CameraIntrinsics(fx=100.0, fy=100.0, cx=10.0, cy=20.0, width=64, height=64)
# a quarter turn about z (x -> y) and 1 m along the optical axis
T = np.array([[0.0, -1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])


def test_projection_hits_the_hand_computed_cells():
    pts = np.array([[0.0, 0.0, 0.0],  # -> (0, 0, 1): u = cx = 10, v = cy = 20
                    [0.1, 0.0, 0.0],  # -> (0, 0.1, 1): u = 10, v = 100 * 0.1 + 20 = 30
                    [0.0, -0.1, 0.0],  # -> (0.1, 0, 1): u = 20, v = 20
                    [0.0, 0.0, -2.0]])  # -> z = -1: behind the camera
    rows, cols, z = project_to_crop(pts, T, K, CropWindow(0.0, 0.0, 48.0, 48))
    assert rows[:3].tolist() == [20, 30, 20]
    assert cols[:3].tolist() == [10, 10, 20]
    assert z.tolist()[:3] == [1.0, 1.0, 1.0]
    assert rows[3] == -1
    # a window from (2, 4) of 96 pixels at 48 cells: half a cell per pixel
    rows, cols, _ = project_to_crop(pts[:3], T, K, CropWindow(2.0, 4.0, 96.0, 48))
    assert rows.tolist() == [8, 13, 8]  # 0.5 * (20 - 4), 0.5 * (30 - 4), 0.5 * (20 - 4)
    assert cols.tolist() == [4, 4, 9]  # 0.5 * (10 - 2), 0.5 * (10 - 2), 0.5 * (20 - 2)


def test_zbuffer_keeps_the_nearest_point_per_cell():
    rows = np.array([5, 5, 5, 7, 60])  # the last one is outside an 8-cell crop... and a 48-cell one
    cols = np.array([3, 3, 3, 1, 2])
    z = np.array([1.5, 0.5, 0.9, 2.0, 1.0])
    index, depth = zbuffer(rows, cols, z, 8)
    assert index[5, 3] == 1 and depth[5, 3] == 0.5
    assert index[7, 1] == 3 and depth[7, 1] == 2.0
    assert np.count_nonzero(index >= 0) == 2
    assert depth[index < 0].max() == 0.0


def test_pose_channels_colours_masks_and_depth_difference():
    size = 48
    ref = ReferencePoints(points_obj=np.array([[0.0, 0.0, 0.5], [0.0, 0.0, -0.5], [0.1, 0.0, 0.0]]),
                          colors=np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], np.float32), diameter_m=0.2)
    qd = np.zeros((size, size), np.float32)
    qd[20, 10] = 0.6  # the query measures 0.6 m where the nearer point (z 0.5) lands
    qmask = np.zeros((size, size), np.float32)
    qmask[20, 10] = 1.0
    crop = QueryCrop(CropWindow(0.0, 0.0, 48.0, size), np.full((size, size, 3), 0.25, np.float32), qmask, qd, z_med=0.6)
    ch = pose_channels(ref, T, crop, K)
    assert ch.shape == (11, size, size)
    # points 0 and 1 land on (20, 10) at z 1.5 and 0.5: the nearer (green) one is kept
    assert ch[3:6, 20, 10].tolist() == [0.0, 1.0, 0.0]
    assert ch[3:6, 30, 10].tolist() == [0.0, 0.0, 1.0]  # point 2 -> (0, 0.1, 1)
    assert ch[7].sum() == 2.0 and ch[7, 20, 10] == 1.0 and ch[7, 30, 10] == 1.0
    assert ch[6, 20, 10] == 1.0 and ch[0:3, 0, 0].tolist() == [0.25, 0.25, 0.25]
    assert ch[10, 20, 10] == pytest.approx((0.6 - 0.5) / 0.2)  # query minus predicted depth over d
    assert ch[10, 30, 10] == 0.0  # no query depth there
    assert ch[9, 30, 10] == pytest.approx(1.0)  # (1.0 - 0.6) / 0.2 = 2, clipped to 1


def test_crop_window_centres_the_mask_and_rejects_an_empty_one():
    m = np.zeros((100, 100), bool)
    m[40:60, 30:50] = True  # 20 x 20 pixels, centre (39.5, 49.5)
    w = crop_window(m, size=48, margin=1.2)
    assert w.side == pytest.approx(24.0)
    cell = w.side / 48
    assert w.x0 + 23.5 * cell == pytest.approx(39.5) and w.y0 + 23.5 * cell == pytest.approx(49.5)
    with pytest.raises(InvalidMaskError):
        crop_window(np.zeros((10, 10), bool))


def test_pose_agreement_groups_near_poses():
    pts = np.random.default_rng(0).normal(size=(300, 3)) * 0.05
    T2 = T.copy()
    T2[:3, 3] += [0.005, 0, 0]  # 5 mm: agrees at d = 0.2 (threshold 20 mm)
    T3 = T.copy()
    T3[:3, 3] += [0.1, 0, 0]
    a = pose_agreement(np.stack([T, T2, T3]), pts, 0.2)
    assert a.tolist() == [[True, True, False], [True, True, False], [False, False, True]]
