import numpy as np
import pytest

from sinref_app.geometry import CameraIntrinsics, make_T, random_rotation, rotvec_to_R
from sinref_app.metrics.pose_errors import add, add_or_adds, adds, auc, mspd, mssd, recall_at

rng = np.random.default_rng(0)
PTS = rng.uniform(-0.05, 0.05, size=(300, 3))
T_GT = make_T(random_rotation(rng), [0.02, -0.01, 0.6])
K = CameraIntrinsics(600, 600, 320, 240, 640, 480).K


def test_hand_computed_add():
    pts = np.array([[0.0, 0, 0], [1, 0, 0]])
    T_est = make_T(np.eye(3), [0.0, 0.0, 0.3])
    assert add(T_est, np.eye(4), pts) == pytest.approx(0.3)
    # a 180 degree turn about z of [1,0,0] moves it by 2, the origin stays: mean = 1
    assert add(make_T(rotvec_to_R([0, 0, np.pi]), [0, 0, 0]), np.eye(4), pts) == pytest.approx(1.0)


def test_errors_are_zero_at_ground_truth():
    assert add(T_GT, T_GT, PTS) == pytest.approx(0)
    assert adds(T_GT, T_GT, PTS) == pytest.approx(0)
    assert mssd(T_GT, T_GT, PTS, [np.eye(4)]) == pytest.approx(0)
    assert mspd(T_GT, T_GT, PTS, K, [np.eye(4)]) == pytest.approx(0)


def test_symmetry_invariance():
    # a body symmetric under 180 degrees about z: each point has its rotated twin
    half = rng.uniform(-0.05, 0.05, size=(150, 3))
    S = make_T(rotvec_to_R([0, 0, np.pi]), [0, 0, 0])
    pts = np.concatenate([half, half @ S[:3, :3].T])
    T_sym = T_GT @ S
    assert add(T_sym, T_GT, pts) > 0.01  # ADD punishes the symmetric pose
    assert adds(T_sym, T_GT, pts) == pytest.approx(0, abs=1e-12)
    assert add_or_adds(T_sym, T_GT, pts, symmetric=True) == pytest.approx(0, abs=1e-12)
    assert mssd(T_sym, T_GT, pts, [np.eye(4), S]) == pytest.approx(0, abs=1e-12)
    assert mspd(T_sym, T_GT, pts, K, [np.eye(4), S]) == pytest.approx(0, abs=1e-9)
    assert mssd(T_sym, T_GT, pts, [np.eye(4)]) > 0.05


def test_mssd_is_max_distance_and_mspd_in_pixels():
    T_est = T_GT.copy()
    T_est[2, 3] += 0.01  # 1 cm along the optical axis
    assert mssd(T_est, T_GT, PTS, [np.eye(4)]) == pytest.approx(0.01)
    T_est = T_GT.copy()
    T_est[0, 3] += 0.001  # 1 mm sideways at 0.6 m with f = 600 px: about 1 px
    assert mspd(T_est, T_GT, PTS, K, [np.eye(4)]) == pytest.approx(1.0, rel=0.15)


def test_auc_and_recall():
    assert auc([0.0] * 10) == pytest.approx(100, abs=1.01)
    assert auc([np.inf] * 10) == 0
    assert 45 < auc([0.05] * 4) < 55  # accuracy jumps at 5 cm -> half the area
    assert recall_at([0.1, 0.3, np.inf], [0.2, 0.4]) == pytest.approx((1 / 3 + 2 / 3) / 2)
