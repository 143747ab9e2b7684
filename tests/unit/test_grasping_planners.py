"""Each rule of the paper's grasp strategy, and the pose planner's choice on hand-made boxes."""

import numpy as np
import pytest

from sinref_app.geometry.transforms import make_T, rotvec_to_R
from sinref_app.grasping.planners import (
    INWARD,
    PAPER_RAISE_M,
    GripperModel,
    angle_deg,
    clamp_tilt,
    collision_points,
    order_by_depth,
    plan_paper,
    plan_pose,
    waypoints,
)

G = GripperModel()  # 80 mm stroke, fingers along the TCP's y
CAM = np.array([0.3, 0.0, 0.6])  # camera above and behind the objects


def Rx(deg):
    return rotvec_to_R([np.radians(deg), 0.0, 0.0])


def Rz(deg):
    return rotvec_to_R([0.0, 0.0, np.radians(deg)])


def box_points_top(T, size, n=9):
    """Points on the box's top face (base frame): what a camera above sees."""
    s = np.asarray(size) / 2
    u, v = np.meshgrid(np.linspace(-s[0], s[0], n), np.linspace(-s[1], s[1], n))
    P = np.stack([u.ravel(), v.ravel(), np.full(u.size, s[2])], axis=1)
    return P @ T[:3, :3].T + T[:3, 3]


def fingers_along(plan):
    """The base-frame direction the fingers close along (the TCP's y)."""
    return plan.T_grasp[:3, 1]


def test_rule1_objects_ordered_by_camera_depth():
    items = [("far", 0.62), ("near", 0.41), ("mid", 0.5)]
    assert [n for n, _ in order_by_depth(items, lambda it: it[1])] == ["near", "mid", "far"]


def test_rules_2_and_5_grasp_point_is_the_centre_at_least_2cm_above_the_table():
    # object tilted 40 deg about x (inside [20, 60]: no clamp); box centre offset from the origin
    size = (0.05, 0.06, 0.03)  # shallow: the palm clearance does not move the point
    T = make_T(Rx(40), [0.5, 0.0, 0.05])
    centre_obj = np.array([0.0, 0.0, 0.01])
    plan = plan_paper("o", T, size, centre_obj, box_points_top(T, size), CAM, gripper=G)
    c = T[:3, :3] @ centre_obj + T[:3, 3]
    np.testing.assert_allclose(plan.T_grasp[:3, 3], c, atol=1e-12)  # the centre, already above 2 cm
    # a centre 1.2 cm above the table is raised to 2 cm (thin short fingers: the finger-table
    # clearance, checked separately below, does not raise it further)
    thin = GripperModel(finger_tip_m=0.0, finger_half_width_m=0.001, finger_thickness_m=0.001)
    T_low = make_T(Rx(40), [0.5, 0.0, 0.012])
    plan_low = plan_paper("o", T_low, size, np.zeros(3), box_points_top(T_low, size), CAM, gripper=thin)
    np.testing.assert_allclose(plan_low.T_grasp[:3, 3], [0.5, 0.0, PAPER_RAISE_M], atol=1e-12)
    # with the real fingers the point rises until their lowest corner clears the table by 3 mm
    from sinref_app.grasping.planners import lowest_z

    plan_f = plan_paper("o", T_low, size, np.zeros(3), box_points_top(T_low, size), CAM, gripper=G)
    assert plan_f.T_grasp[2, 3] > PAPER_RAISE_M and lowest_z(plan_f.T_grasp, G, G.stroke_m) == pytest.approx(0.003)


def test_rule3_approach_along_object_z_from_the_visible_side():
    # object z tilted 45 deg: approach must be along -z_obj (the top is visible, the centre below it)
    T = make_T(Rx(45), [0.5, 0.0, 0.05])
    size = (0.05, 0.06, 0.08)
    plan = plan_paper("o", T, size, np.zeros(3), box_points_top(T, size), CAM, gripper=G)
    approach = plan.T_grasp[:3, 2]
    np.testing.assert_allclose(approach, -T[:3, 2], atol=1e-9)
    # upside down (z pointing 45 deg below the horizon towards the table): approach along +z_obj
    T2 = make_T(Rx(180 - 45), [0.5, 0.0, 0.05])
    pts = box_points_top(make_T(Rx(180 - 45) @ Rx(180), [0.5, 0.0, 0.05]), size)  # the face now on top
    plan2 = plan_paper("o", T2, size, np.zeros(3), pts, CAM, gripper=G)
    np.testing.assert_allclose(plan2.T_grasp[:3, 2], T2[:3, 2], atol=1e-9)


def test_rule4_fingers_close_along_object_x():
    T = make_T(Rz(25) @ Rx(40), [0.5, 0.05, 0.05])
    size = (0.05, 0.09, 0.08)
    plan = plan_paper("o", T, size, np.zeros(3), box_points_top(T, size), CAM, gripper=G)
    f = fingers_along(plan)
    x_perp = T[:3, 0] - np.dot(T[:3, 0], plan.T_grasp[:3, 2]) * plan.T_grasp[:3, 2]
    assert abs(np.dot(f, x_perp / np.linalg.norm(x_perp))) == pytest.approx(1.0, abs=1e-9)
    assert plan.width_m == pytest.approx(0.05)
    # a box whose x does not fit the stroke closes along y (and says so)
    plan_w = plan_paper("o", T, (0.12, 0.05, 0.08), np.zeros(3), box_points_top(T, (0.12, 0.05, 0.08)), CAM, gripper=G)
    assert abs(np.dot(fingers_along(plan_w), T[:3, 1])) > 0.99 and any("closing along y" in n for n in plan_w.notes)
    # neither fits: no grasp, with the reason
    plan_n = plan_paper("o", T, (0.12, 0.10, 0.08), np.zeros(3), None, CAM, gripper=G)
    assert not plan_n.ok and "stroke" in plan_n.reason


@pytest.mark.parametrize("tilt, expected", [(0.0, 30.0), (19.5, 30.0), (20.5, 20.5), (45.0, 45.0), (59.5, 59.5), (60.5, 30.0),
                                            (89.0, 30.0), (120.0, 30.0)])  # off the exact bounds: no rounding
def test_rule6_tilt_clamped_to_30_outside_20_60(tilt, expected):
    a = Rx(tilt) @ INWARD
    out, clamped = clamp_tilt(a, radial_hint=(1.0, 0.0, 0.0))
    assert angle_deg(out, INWARD) == pytest.approx(expected, abs=1e-6)
    assert clamped == (expected != tilt)
    if clamped and tilt > 0:  # turned in the vertical plane through the approach
        assert abs(np.dot(np.cross(a, INWARD), out)) < 1e-9


def test_rule6_in_a_full_plan_upright_object():
    # an upright object (z up) would be grasped straight down: the paper clamps it to 30 deg
    T = make_T(np.eye(3), [0.5, 0.0, 0.04])
    size = (0.05, 0.06, 0.08)
    plan = plan_paper("o", T, size, np.zeros(3), box_points_top(T, size), CAM, gripper=G)
    assert angle_deg(plan.T_grasp[:3, 2], INWARD) == pytest.approx(30.0, abs=1e-6)
    assert any("clamped" in n for n in plan.notes)


def test_waypoints_back_along_the_approach_and_straight_up():
    T = make_T(Rx(150), [0.5, 0.0, 0.05])
    pre, lift = waypoints(T)
    np.testing.assert_allclose(pre[:3, 3], T[:3, 3] - 0.10 * T[:3, 2], atol=1e-12)
    np.testing.assert_allclose(lift[:3, 3], T[:3, 3] + [0, 0, 0.15], atol=1e-12)


# ---------------------------------------------------------------------------------------------- pose planner

def test_pose_planner_closes_across_the_side_that_fits():
    # a 120 x 50 x 60 mm box lying flat: only y (50) fits the stroke well; top-down is the easiest approach
    T = make_T(Rz(30), [0.5, 0.0, 0.03])
    plan = plan_pose("b", T, (0.12, 0.05, 0.06), np.zeros(3), None, gripper=G)
    assert plan.ok
    assert abs(np.dot(fingers_along(plan), T[:3, 1])) == pytest.approx(1.0, abs=1e-9)
    assert angle_deg(plan.T_grasp[:3, 2], INWARD) < 1e-6  # straight down
    assert plan.width_m == pytest.approx(0.05)


def test_pose_planner_avoids_a_neighbour_in_the_finger_path():
    # a 50 x 50 x 80 mm box: x and y fit equally; a tall neighbour stands 4 cm beside it along world x
    T = make_T(np.eye(3), [0.5, 0.0, 0.04])
    yy, zz = np.meshgrid(np.linspace(-0.03, 0.03, 13), np.linspace(0.005, 0.12, 24))
    wall = np.stack([np.full(yy.size, 0.5 + 0.025 + 0.012), yy.ravel(), zz.ravel()], axis=1)  # 12 mm from the box side
    clear = plan_pose("b", T, (0.05, 0.05, 0.08), np.zeros(3), None, gripper=G)
    blocked = plan_pose("b", T, (0.05, 0.05, 0.08), np.zeros(3), wall, gripper=G)
    assert clear.ok and blocked.ok
    # with the wall beside x, the fingers must not close along x (a finger would sit in the wall)
    assert abs(np.dot(fingers_along(blocked), [1.0, 0.0, 0.0])) < 0.2
    assert collision_points(blocked.T_grasp, G, 0.08, wall) == 0


def test_pose_planner_takes_the_first_reachable_candidate():
    T = make_T(np.eye(3), [0.5, 0.0, 0.04])
    # a robot that only reaches grasps whose approach has a +x component (it stands on the -x side... of a wall)
    reach = (lambda T_tcp: T_tcp[0, 2] > 0.1)
    plan = plan_pose("b", T, (0.05, 0.05, 0.08), np.zeros(3), None, gripper=G, reachable=reach)
    assert plan.ok and plan.T_grasp[0, 2] > 0.1
    none = plan_pose("b", T, (0.05, 0.05, 0.08), np.zeros(3), None, gripper=G, reachable=lambda T_tcp: False)
    assert not none.ok and "reachable" in none.reason


def test_pose_planner_refuses_a_box_wider_than_the_stroke():
    plan = plan_pose("b", np.eye(4), (0.09, 0.10, 0.12), np.zeros(3), None, gripper=G)
    assert not plan.ok and "stroke" in plan.reason


def test_pose_planner_keeps_fingers_above_the_table():
    # a flat 30 mm tall box: the grasp point rises so that the finger tips stay above the table
    T = make_T(np.eye(3), [0.5, 0.0, 0.015])
    plan = plan_pose("b", T, (0.05, 0.15, 0.03), np.zeros(3), None, gripper=G)
    from sinref_app.grasping.planners import lowest_z

    assert plan.ok and lowest_z(plan.T_grasp, G, 0.08) >= 0.003 - 1e-9


# ---------------------------------------------------------------------------------------------- widths

def test_widest_side_is_the_open_gap_less_the_box_and_pose_errors():
    # 78 mm between the pads fully open, less 6 mm (annotated box short) and 3 mm (pose slack)
    assert G.open_gap_m == pytest.approx(0.078)
    assert G.max_width_m == pytest.approx(0.069)
    assert G.fits(0.069) and not G.fits(0.0695)
    narrow = GripperModel(stroke_m=0.060)
    assert narrow.fits(0.049) and not narrow.fits(0.050)


def test_a_68mm_can_on_its_side_is_grasped_by_both_planners():
    # the tomato soup can's annotated box (68 x 64 x 102 mm) lying on its side (y down): a 62 mm
    # limit left no side; now both close across a 64 / 68 mm side, never across the 102 mm axis
    size = (0.068, 0.064, 0.102)
    T = make_T(Rx(90), [0.5, 0.0, 0.032])  # Rx(90): the 64 mm y side vertical, the 102 mm z horizontal
    for planner in ("paper", "pose"):
        if planner == "paper":
            plan = plan_paper("can", T, size, np.zeros(3), box_points_top(T, size), CAM, gripper=G)
        else:
            plan = plan_pose("can", T, size, np.zeros(3), None, gripper=G)
        assert plan.ok, (planner, plan.reason)
        assert plan.width_m in (0.068, 0.064)
        assert abs(np.dot(fingers_along(plan), T[:3, 2])) < 0.2  # not across the can's length


def test_paper_fallback_approaches_along_y_when_nothing_across_z_fits():
    # a glue stick's box (173 x 75 x 38 mm) standing on its long narrow edge: z (38 mm) horizontal,
    # y (75 mm, too wide) vertical. Across the z approach neither x nor y fits: the approach runs
    # along y (from above, the visible side) and the fingers close across the 38 mm z side
    size = (0.173, 0.075, 0.038)
    T = make_T(Rx(90), [0.5, 0.0, 0.0375])  # Rx(90): y up, z horizontal
    top = box_points_top(make_T(np.eye(3), T[:3, 3]), (0.173, 0.038, 0.075))  # the upward face, as a camera sees it
    plan = plan_paper("glue", T, size, np.zeros(3), top, CAM, gripper=G)
    assert plan.ok, plan.reason
    assert any("approach along its y" in n for n in plan.notes)
    assert abs(np.dot(fingers_along(plan), T[:3, 2])) == pytest.approx(1.0, abs=1e-9)
    assert plan.width_m == pytest.approx(0.038)
    assert angle_deg(plan.T_grasp[:3, 2], INWARD) == pytest.approx(30.0, abs=1e-6)  # rule 6 still applies
    # the same box lying flat (z vertical): the only narrow side is vertical, no grasp at all
    flat = plan_paper("glue", make_T(np.eye(3), [0.5, 0.0, 0.019]), size, np.zeros(3), None, CAM, gripper=G)
    assert not flat.ok and "closes horizontally" in flat.reason


def test_grasp_centred_between_the_parts_observed_sides():
    # a 68 x 64 x 102 mm can standing upright, its pose estimated 6 mm off along world x and y;
    # the camera sees the true top face: the grasp moves onto the true centre along the closing axis
    from sinref_app.grasping.planners import centre_on_points

    size = (0.068, 0.064, 0.102)
    T_true = make_T(np.eye(3), [0.5, 0.0, 0.051])
    T_est = make_T(np.eye(3), [0.506, 0.006, 0.051])
    top = box_points_top(T_true, size, n=15)
    plan = plan_pose("can", T_est, size, np.zeros(3), None, gripper=G, part_points_base=top)
    assert plan.ok
    closing = fingers_along(plan)
    off = np.dot(plan.T_grasp[:3, 3] - T_true[:3, 3], closing)
    assert abs(off) < 0.0015  # centred (the 5-95 % points of a symmetric grid: the middle)
    # without the part's points the plan keeps the estimate's offset along the closing axis
    blind = plan_pose("can", T_est, size, np.zeros(3), None, gripper=G)
    assert abs(np.dot(blind.T_grasp[:3, 3] - T_true[:3, 3], fingers_along(blind))) == pytest.approx(0.006, abs=1e-6)
    # the shift is limited, and a handful of points changes nothing
    far = box_points_top(make_T(np.eye(3), [0.5, 0.05, 0.051]), size, n=15)
    T_far, shift = centre_on_points(plan.T_grasp, far, G)
    assert abs(shift) == pytest.approx(0.015)
    T_few, shift_few = centre_on_points(plan.T_grasp, top[:5], G)
    assert shift_few == 0.0 and np.array_equal(T_few, plan.T_grasp)


def test_fingers_clear_the_block_a_part_rests_on():
    # a flat part (150 x 50 x 16 mm) lying on a 60 mm block: its support is the block's top, and
    # both planners keep the fingertips 3 mm above it (the table check alone let them into it)
    from sinref_app.grasping.planners import lowest_z, support_height

    size = (0.15, 0.05, 0.016)
    T = make_T(Rz(20), [0.5, 0.0, 0.06 + 0.008])
    support = support_height(T, size, np.zeros(3))
    assert support == pytest.approx(0.06)
    assert support_height(make_T(np.eye(3), [0.5, 0.0, 0.004]), size, np.zeros(3)) == 0.0  # never below the table
    on_table = plan_pose("j", T, size, np.zeros(3), None, gripper=G)
    assert on_table.ok and lowest_z(on_table.T_grasp, G, G.stroke_m) < 0.063  # before: closer to the block than 3 mm
    for plan in (plan_pose("j", T, size, np.zeros(3), None, gripper=G, support_z=support),
                 plan_paper("j", T, size, np.zeros(3), box_points_top(T, size), CAM, gripper=G, support_z=support)):
        assert plan.ok, plan.reason
        assert lowest_z(plan.T_grasp, G, G.stroke_m) >= 0.063 - 1e-9
