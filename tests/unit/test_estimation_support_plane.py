"""The support plane and the resting-pose hypotheses built on it (synthetic, exact geometry)."""

import numpy as np
import pytest

from sinref_app.estimation.support_plane import (
    Plane, box_face_down, box_face_hypotheses, box_resting_hypotheses, fit_support_plane, fit_visible_face,
    resting_pose_hypotheses, rotation_between,
)
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import make_T, rotation_error_deg, rotvec_to_R

K = CameraIntrinsics(600.0, 600.0, 320.0, 240.0, 640, 480)
NORMAL = np.array([0.0, -0.6, -0.8])  # towards the camera (which looks down onto the table)
POINT_ON_TABLE = np.array([0.0, 0.1, 0.6])
PLANE = Plane(NORMAL, float(NORMAL @ POINT_ON_TABLE), 1.0)
BOX_CENTER = np.array([0.005, -0.01, 0.02])
BOX_HALF = np.array([0.03, 0.05, 0.08])
BOX_CORNERS = BOX_CENTER + BOX_HALF * np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])  # object frame


def _plane_depth() -> np.ndarray:
    """Depth image (metres) of the table plane alone."""
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u)], axis=-1)
    return PLANE.offset / (rays @ NORMAL)  # n . (z ray) = offset


def _visible_box_points(T_obj2cam: np.ndarray, per_face: int = 400, seed: int = 0) -> np.ndarray:
    """Points (camera frame) on the box faces that face the camera, as a depth camera would see them."""
    rng = np.random.default_rng(seed)
    out = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            n_obj = np.zeros(3)
            n_obj[axis] = sign
            P = BOX_CENTER + rng.uniform(-1, 1, (per_face, 3)) * BOX_HALF
            P[:, axis] = BOX_CENTER[axis] + sign * BOX_HALF[axis]
            Pc = P @ T_obj2cam[:3, :3].T + T_obj2cam[:3, 3]
            n_cam = T_obj2cam[:3, :3] @ n_obj
            if n_cam @ Pc.mean(axis=0) < 0:  # the face is turned towards the camera
                out.append(Pc)
    return np.concatenate(out)


def _box_on_table(down_axis: int, down_sign: float, yaw: float, offset_in_plane: np.ndarray) -> np.ndarray:
    """T_obj2cam of the box resting on PLANE on the face ``down_sign * e[down_axis]``."""
    down = np.zeros(3)
    down[down_axis] = down_sign
    R = rotvec_to_R(NORMAL * yaw) @ rotation_between(-down, NORMAL)
    height = down_sign * BOX_CENTER[down_axis] + BOX_HALF[down_axis]
    t = (height + PLANE.offset) * NORMAL + offset_in_plane - (offset_in_plane @ NORMAL) * NORMAL
    return make_T(R, t)


def test_fit_support_plane_recovers_the_table_around_a_mask():
    depth = _plane_depth()
    mask = np.zeros(depth.shape, bool)
    mask[200:260, 300:360] = True
    depth[mask] -= 0.03  # the object sits in front of the table
    plane = fit_support_plane(depth, mask, K, object_size=0.1)
    assert plane is not None
    assert np.degrees(np.arccos(np.clip(plane.normal @ NORMAL, -1, 1))) < 0.5
    assert plane.offset == pytest.approx(PLANE.offset, abs=1e-3)
    assert plane.height(np.zeros(3)) > 0  # the camera is above the table


def test_fit_support_plane_without_depth_around_the_mask_is_none():
    depth = np.zeros((K.height, K.width))
    mask = np.zeros(depth.shape, bool)
    mask[200:260, 300:360] = True
    assert fit_support_plane(depth, mask, K, object_size=0.1) is None


def test_resting_hypotheses_keep_the_reference_face_down_and_its_height():
    up_obj = np.array([0.0, 0.0, 1.0])
    Ts = resting_pose_hypotheses(up_obj, 0.04, np.zeros(3), PLANE, np.array([0.0, 0.05, 0.55]), n_yaw=8)
    assert len(Ts) == 8
    for T in Ts:
        assert T[:3, :3] @ up_obj == pytest.approx(NORMAL, abs=1e-9)
        assert PLANE.height(T[:3, 3]) == pytest.approx(0.04, abs=1e-9)


@pytest.mark.parametrize("down_axis,down_sign", [(0, 1.0), (1, -1.0), (2, 1.0), (2, -1.0)])
def test_box_resting_hypotheses_contain_a_box_turned_onto_any_face(down_axis, down_sign):
    yaw_step = 2 * np.pi / 24
    T_gt = _box_on_table(down_axis, down_sign, 5 * yaw_step, np.array([0.03, -0.02, 0.0]))
    Q = _visible_box_points(T_gt)
    Ts = box_resting_hypotheses(BOX_CENTER, BOX_HALF, PLANE, Q, n_yaw=24, edge_percentile=0.0)
    assert len(Ts) == 6 * 24
    rot = np.array([rotation_error_deg(T[:3, :3], T_gt[:3, :3]) for T in Ts])
    best = int(np.argmin(rot))
    assert rot[best] < 1e-6
    # the near faces are put at the points' edges: the box lands where it is, to the sampling
    assert np.linalg.norm(Ts[best][:3, 3] - T_gt[:3, 3]) < 2e-3
    # every hypothesis rests on the plane: its lowest box corner touches it
    for T in Ts:
        assert PLANE.height(BOX_CORNERS @ T[:3, :3].T + T[:3, 3]).min() == pytest.approx(0.0, abs=1e-9)


def test_box_resting_hypotheses_off_the_yaw_grid_are_within_half_a_step():
    T_gt = _box_on_table(0, -1.0, 0.37, np.zeros(3))
    Ts = box_resting_hypotheses(BOX_CENTER, BOX_HALF, PLANE, _visible_box_points(T_gt), n_yaw=24)
    rot = min(rotation_error_deg(T[:3, :3], T_gt[:3, :3]) for T in Ts)
    assert rot <= 7.5 + 1e-6


def _box_in_the_air(rotvec) -> np.ndarray:
    """T_obj2cam of the box tilted by ``rotvec`` (no table under it: stacked, leaning, held)."""
    return make_T(rotvec_to_R(np.asarray(rotvec, float)), np.array([0.02, -0.03, 0.55]))


def test_fit_visible_face_finds_the_face_the_camera_sees_most_of():
    T_gt = _box_in_the_air([0.2, 1.3, 0.1])  # the large +x face seen most, two others at a slant
    # faces sampled by area (a depth camera sees more points on a larger face)
    rng = np.random.default_rng(1)
    pts, best_face, best_count = [], None, 0
    for axis in range(3):
        for sign in (1.0, -1.0):
            n_obj = np.zeros(3)
            n_obj[axis] = sign
            n_cam = T_gt[:3, :3] @ n_obj
            centre = T_gt[:3, :3] @ (BOX_CENTER + BOX_HALF[axis] * n_obj) + T_gt[:3, 3]  # the face's centre
            if n_cam @ centre >= 0:
                continue  # turned away
            others = [j for j in range(3) if j != axis]
            count = int(4e5 * BOX_HALF[others[0]] * BOX_HALF[others[1]] * -(n_cam @ centre) / np.linalg.norm(centre))
            P = BOX_CENTER + rng.uniform(-1, 1, (count, 3)) * BOX_HALF
            P[:, axis] = BOX_CENTER[axis] + sign * BOX_HALF[axis]
            pts.append(P @ T_gt[:3, :3].T + T_gt[:3, 3])
            if count > best_count:
                best_face, best_count = (n_cam, centre), count
    Q = np.concatenate(pts)
    assert best_count > 0.6 * len(Q)
    face = fit_visible_face(Q, object_size=0.2)
    assert face is not None
    n_cam, centre = best_face
    assert np.degrees(np.arccos(np.clip(face.normal @ n_cam, -1, 1))) < 1.0
    assert face.height(centre) == pytest.approx(0.0, abs=1e-3)
    assert face.height(np.zeros(3)) > 0  # the normal points towards the camera
    assert fit_visible_face(Q[:20], object_size=0.2) is None  # too few points to tell
    blob = np.random.default_rng(2).normal(size=(500, 3)) * 0.05 + [0, 0, 0.6]
    assert fit_visible_face(blob, object_size=0.2) is None  # no face dominates a round blob
    line = np.linspace([0.0, 0.0, 0.5], [0.1, 0.02, 0.6], 200)
    assert fit_visible_face(line, object_size=0.2) is None  # collinear points (a one-pixel-wide mask)


@pytest.mark.parametrize("rotvec", [[0.4, -0.3, 0.2], [2.5, 0.3, -0.4], [0.1, 1.4, 0.9]])
def test_box_face_hypotheses_place_a_box_off_the_table_behind_its_seen_face(rotvec):
    """No table under the box: putting each box face onto the seen face (yaw sampled) and the box
    behind it contains the truth within half a yaw step, its box centre within 12 mm (the points'
    edges are robust percentiles, the depth behind the face follows from the box)."""
    T_gt = _box_in_the_air(rotvec)
    Q = _visible_box_points(T_gt, per_face=1500)
    face = fit_visible_face(Q, object_size=0.2)
    assert face is not None
    Ts = box_face_hypotheses(BOX_CENTER, BOX_HALF, face, Q, n_yaw=24)
    assert len(Ts) == 6 * 24
    cost = [rotation_error_deg(T[:3, :3], T_gt[:3, :3]) + 1e3 * np.linalg.norm(T[:3, 3] - T_gt[:3, 3]) for T in Ts]
    T = Ts[int(np.argmin(cost))]
    assert rotation_error_deg(T[:3, :3], T_gt[:3, :3]) <= 7.5 + 1.0
    # the box centre: behind the face by the half size, in the face from the points' edges
    c, c_gt = T[:3, :3] @ BOX_CENTER + T[:3, 3], T_gt[:3, :3] @ BOX_CENTER + T_gt[:3, 3]
    assert np.linalg.norm(c - c_gt) < 0.012
    # every hypothesis keeps the whole box behind the seen face (away from the camera)
    for T in Ts:
        assert face.height(BOX_CORNERS @ T[:3, :3].T + T[:3, 3]).max() == pytest.approx(0.0, abs=1e-9)


def test_box_face_down_names_the_face_each_hypothesis_rests_on():
    T_gt = _box_on_table(1, -1.0, 0.3, np.zeros(3))
    Ts = box_resting_hypotheses(BOX_CENTER, BOX_HALF, PLANE, _visible_box_points(T_gt), n_yaw=8)
    assert [box_face_down(T, PLANE) for T in Ts] == [i // 8 for i in range(6 * 8)]
    assert box_face_down(np.stack(Ts), PLANE).tolist() == [i // 8 for i in range(6 * 8)]  # batched
    assert box_face_down(T_gt, PLANE) == 2 * 1 + 1  # resting on its -y face
