"""Mouse drags on the annotation box: a drag between the projections of two points moves the box by
the millimetres between them (issue 37). Synthetic camera, no rendering."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.annotation.box import T_UP2BOARD, Box, Rz
from sinref_app.annotation.drag import Handle, drag_box, handle_points_up, pick_handle, project_up
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import invert_T, look_at

K = CameraIntrinsics(fx=600.0, fy=600.0, cx=319.5, cy=239.5, width=640, height=480)
# the camera 0.45 m from the box, 60 deg above the board, as the teach view
T_CAM2UP = look_at(np.array([0.0, -0.25, 0.40]), np.array([0.0, 0.0, 0.05]), up=(0.0, 0.0, 1.0))
T_BOARD2CAM = invert_T(T_CAM2UP) @ T_UP2BOARD
BOX = Box((0.01, 0.02, 0.05), (0.06, 0.08, 0.10), np.deg2rad(20.0))
MM = 1e-3


def _px(p_up):
    return project_up(np.asarray(p_up, float)[None], T_BOARD2CAM, K)[0]


def _handle_point(kind, axis=-1, sign=0):
    return next(p for h, p in handle_points_up(BOX) if h == Handle(kind, axis, sign))


def test_dragging_the_centre_moves_the_box_on_the_board_by_the_dragged_millimetres():
    c = BOX.centre
    target = c + [0.02, -0.015, 0.0]
    new = drag_box(BOX, T_BOARD2CAM, K, Handle("centre"), _px(c), _px(target))
    assert np.allclose(new.centre, target, atol=0.01 * MM)
    assert new.size_m == BOX.size_m and new.yaw_rad == BOX.yaw_rad


@pytest.mark.parametrize("axis, sign", [(0, 1), (0, -1), (1, 1), (1, -1)])
def test_dragging_a_side_face_moves_only_that_face(axis, sign):
    p = _handle_point("face", axis, sign)
    n = Rz(BOX.yaw_rad) @ np.eye(3)[axis] * sign
    new = drag_box(BOX, T_BOARD2CAM, K, Handle("face", axis, sign), _px(p), _px(p + 0.012 * n))
    assert new.size[axis] == pytest.approx(BOX.size[axis] + 0.012, abs=0.01 * MM)
    assert np.allclose(new.centre, BOX.centre + 0.006 * n, atol=0.01 * MM)  # the opposite face stayed
    others = [k for k in range(3) if k != axis]
    assert np.allclose(new.size[others], BOX.size[others])


def test_dragging_the_top_face_changes_the_height_and_keeps_the_bottom():
    p = _handle_point("face", 2, 1)
    new = drag_box(BOX, T_BOARD2CAM, K, Handle("face", 2, 1), _px(p), _px(p + [0, 0, 0.015]))
    assert new.size[2] == pytest.approx(BOX.size[2] + 0.015, abs=0.01 * MM)
    assert new.centre[2] - new.size[2] / 2 == pytest.approx(BOX.centre[2] - BOX.size[2] / 2, abs=1e-9)


def test_dragging_the_rotation_handle_turns_the_box_about_the_vertical():
    p = _handle_point("rotate")
    c = BOX.centre + [0, 0, BOX.size[2] / 2]
    r = p - c
    q = c + Rz(np.deg2rad(10.0)) @ r
    new = drag_box(BOX, T_BOARD2CAM, K, Handle("rotate"), _px(p), _px(q))
    assert np.rad2deg(new.yaw_rad - BOX.yaw_rad) == pytest.approx(10.0, abs=0.01)
    assert new.centre_m == BOX.centre_m and new.size_m == BOX.size_m


def test_a_press_picks_the_nearest_handle_else_the_centre_inside_else_nothing():
    assert pick_handle(BOX, T_BOARD2CAM, K, _px(_handle_point("face", 0, 1)) + 3) == Handle("face", 0, 1)
    assert pick_handle(BOX, T_BOARD2CAM, K, _px(_handle_point("rotate"))) == Handle("rotate")
    assert pick_handle(BOX, T_BOARD2CAM, K, _px(BOX.centre + [0.0, 0.0, -0.03])) == Handle("centre")
    assert pick_handle(BOX, T_BOARD2CAM, K, (5.0, 5.0)) is None


def test_a_face_never_shrinks_below_the_minimum():
    p = _handle_point("face", 0, 1)
    n = Rz(BOX.yaw_rad) @ np.eye(3)[0]
    new = drag_box(BOX, T_BOARD2CAM, K, Handle("face", 0, 1), _px(p), _px(p - 0.2 * n))
    assert new.size[0] > 0.0
