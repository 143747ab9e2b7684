"""Viewpoint matching (issue 36): the camera pose that sees an object as its reference did, the
nearest acceptable one on the viewing sphere, the viewpoint gap, and which estimate is kept."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.app.find import FoundPose
from sinref_app.app.pick import _level
from sinref_app.app.look_again import LookAgainPolicy, LookRecord, pick_estimate, why_look_again
from sinref_app.geometry.transforms import invert_T, make_T, random_rotation, rotvec_to_R
from sinref_app.grasping.viewpoint import (
    camera_clearance_ok,
    matching_camera_pose,
    nearest_acceptable_view,
    viewing_direction_obj,
    viewing_sphere_poses,
    viewpoint_gap_deg,
)

#: the reference camera 0.4 m straight above the object, looking down (OpenCV: z forward, y down)
T_REF = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.4])
T_OBJ = make_T(np.eye(3), [0.5, 0.0, 0.1])


def test_matching_pose_hand_computed():
    T_cam2base = matching_camera_pose(T_OBJ, T_REF)
    # by hand: inv(T_REF) = [diag(1,-1,-1), (0, 0, 0.4)], so the camera sits 0.4 m above the object
    np.testing.assert_allclose(T_cam2base[:3, 3], [0.5, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(T_cam2base[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    # and from there the object is seen with the reference's T_obj2cam
    np.testing.assert_allclose(invert_T(T_cam2base) @ T_OBJ, T_REF, atol=1e-12)


def test_matching_pose_reproduces_reference_for_any_object_pose():
    rng = np.random.default_rng(3)
    for _ in range(20):
        T_obj = make_T(random_rotation(rng), rng.uniform(-0.5, 0.5, 3))
        T_ref = make_T(random_rotation(rng), rng.uniform([-0.1, -0.1, 0.3], [0.1, 0.1, 0.6]))
        np.testing.assert_allclose(invert_T(matching_camera_pose(T_obj, T_ref)) @ T_obj, T_ref, atol=1e-9)


def test_viewing_direction_and_gap():
    np.testing.assert_allclose(viewing_direction_obj(T_REF), [0.0, 0.0, 1.0], atol=1e-12)  # from above
    assert viewpoint_gap_deg(T_REF, T_REF) == pytest.approx(0.0, abs=1e-6)
    # the object turned by 70 degrees about x in front of the same camera: seen 70 degrees off
    T_q = T_REF @ make_T(rotvec_to_R([np.radians(70.0), 0.0, 0.0]), [0.0, 0.0, 0.0])
    assert viewpoint_gap_deg(T_REF, T_q) == pytest.approx(70.0, abs=1e-6)
    # turning about the viewing direction itself changes no side seen
    T_roll = T_REF @ make_T(rotvec_to_R([0.0, 0.0, np.radians(120.0)]), [0.0, 0.0, 0.0])
    assert viewpoint_gap_deg(T_REF, T_roll) == pytest.approx(0.0, abs=1e-6)


def test_sphere_poses_keep_distance_and_look_at_the_object():
    c = np.array([0.0, 0.0, 0.02])
    views = viewing_sphere_poses(T_OBJ, T_REF, c)
    assert views[0].off_deg == 0.0 and views[0].roll_deg == 0.0
    centre = T_OBJ[:3, 3] + c
    d_exact = np.linalg.norm(matching_camera_pose(T_OBJ, T_REF)[:3, 3] - centre)
    offs = [v.off_deg for v in views]
    assert offs == sorted(offs)  # nearest first
    for v in views:
        T_q = invert_T(v.T_cam2base) @ T_OBJ
        assert np.linalg.norm(v.T_cam2base[:3, 3] - centre) == pytest.approx(d_exact, abs=1e-9)
        assert viewpoint_gap_deg(T_REF, T_q, c) == pytest.approx(v.off_deg, abs=1e-6)
        # the box centre stays where the reference's camera saw it (rotations about the centre,
        # rolls about the line through the centre and the camera)
        p_ref = T_REF[:3, :3] @ c + T_REF[:3, 3]
        np.testing.assert_allclose(T_q[:3, :3] @ c + T_q[:3, 3], p_ref, atol=1e-9)


def test_nearest_reachable_view_when_the_exact_one_is_out_of_reach():
    """The arm reaches no camera further than x = 0.45 m: the exact view (x = 0.5) is refused, the
    chosen one is the least tilted that is reachable, and nothing nearer was reachable."""
    views = viewing_sphere_poses(T_OBJ, T_REF)
    ok = (lambda T: T[0, 3] <= 0.45)
    best = nearest_acceptable_view(views, ok)
    assert best is not None and best.off_deg > 0.0
    assert ok(best.T_cam2base)
    assert not any(ok(v.T_cam2base) for v in views if v.off_deg < best.off_deg)
    assert nearest_acceptable_view(views, lambda T: False) is None
    assert nearest_acceptable_view(views, ok, max_checks=1) is None  # the budget of checks holds


def test_camera_clearance():
    T_down = matching_camera_pose(T_OBJ, T_REF)
    assert camera_clearance_ok(T_down, None)
    assert not camera_clearance_ok(T_down, np.array([[0.5, 0.0, 0.47]]))  # a point 3 cm from the camera
    T_low = T_down.copy()
    T_low[2, 3] = 0.05
    assert not camera_clearance_ok(T_low, None)  # below the minimum height above the table
    T_up = make_T(np.diag([1.0, 1.0, 1.0]), [0.5, 0.0, 0.5])  # optical axis pointing up
    assert not camera_clearance_ok(T_up, None)


def test_level_points_the_approach_down_by_the_smallest_turn():
    R_tilt = rotvec_to_R([np.radians(30.0), 0.0, 0.0]) @ np.diag([1.0, -1.0, -1.0])  # 30 deg off straight down
    R = _level(R_tilt)
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, -1.0], atol=1e-9)
    turn = np.degrees(np.arccos(np.clip((np.trace(R @ R_tilt.T) - 1) / 2, -1, 1)))
    assert turn == pytest.approx(30.0, abs=1e-6)
    np.testing.assert_allclose(_level(np.diag([1.0, -1.0, -1.0])), np.diag([1.0, -1.0, -1.0]), atol=1e-12)


def _fo(T, score, accepted, gap):
    return FoundPose("a", found=True, score=score, T_obj2base=T, accepted=accepted, gap_deg=gap)


def test_when_to_look_again():
    pol = LookAgainPolicy(gap_deg=40.0, low_score=0.3)
    assert why_look_again(None, pol) is None
    assert why_look_again(FoundPose("a"), pol) is None  # no pose to look from
    assert "rejected" in why_look_again(_fo(T_OBJ, 0.0, False, 10.0), pol)
    assert "low score" in why_look_again(_fo(T_OBJ, 0.2, True, 10.0), pol)
    assert "off the reference" in why_look_again(_fo(T_OBJ, 0.8, True, 75.0), pol)
    assert why_look_again(_fo(T_OBJ, 0.8, True, 20.0), pol) is None


class _Rec:
    box_center_m = np.zeros(3)


def test_which_estimate_is_kept():
    pol = LookAgainPolicy()
    far = make_T(rotvec_to_R([0.0, 0.0, np.radians(90.0)]), [0.6, 0.0, 0.1])
    first_bad = _fo(T_OBJ, 0.0, False, 80.0)
    assert pick_estimate(first_bad, _fo(far, 0.7, True, 5.0), _Rec(), pol, LookRecord("a", "")) == "second"
    assert pick_estimate(first_bad, _fo(far, 0.01, False, 5.0), _Rec(), pol, LookRecord("a", "")) == "none"
    assert pick_estimate(first_bad, None, _Rec(), pol, LookRecord("a", "")) == "none"
    first_ok = _fo(T_OBJ, 0.6, True, 60.0)
    rec = LookRecord("a", "")
    assert pick_estimate(first_ok, _fo(far, 0.02, False, 5.0), _Rec(), pol, rec) == "first"
    assert rec.apart_mm == pytest.approx(100.0, abs=1e-6) and rec.apart_deg == pytest.approx(90.0, abs=1e-6)
    # the second view sees it as the reference did: it wins even at a lower score
    assert pick_estimate(first_ok, _fo(far, 0.4, True, 10.0), _Rec(), pol, LookRecord("a", "")) == "second"
    # seen from even further off and scored lower: the first stays
    assert pick_estimate(first_ok, _fo(far, 0.4, True, 70.0), _Rec(), pol, LookRecord("a", "")) == "first"
