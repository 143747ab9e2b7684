"""Pure annotation model: boxes, nudges, key bindings, undo/redo bookkeeping, the truth matching."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.annotation.box import Box, Rz, points_in_box
from sinref_app.annotation.nudges import (COARSE_M, FINE_M, FINE_YAW, KEY_BINDINGS, MIN_SIZE_M, Action, all_actions,
                                          apply_action, binding_for, lookup)
from sinref_app.annotation.truth import TrueBox, box_error


def _box(yaw=0.3):
    return Box((0.1, -0.12, 0.05), (0.06, 0.09, 0.10), yaw)


def _faces(b: Box):
    """(axis, sign) -> face position along the object axis, measured in the box's own frame."""
    R = Rz(b.yaw_rad)
    return {(ax, sg): float(R[:, ax] @ b.centre + sg * b.size[ax] / 2) for ax in range(3) for sg in (1, -1)}


@pytest.mark.parametrize("action", [a for a in all_actions() if a.kind == "grow"], ids=lambda a: a.name)
def test_a_side_key_moves_only_that_face(action):
    b = _box()
    after = apply_action(b, action)
    f0, f1 = _faces(b), _faces(after)
    step = COARSE_M if action.coarse else FINE_M
    moved = f1[(action.axis, action.sign)] - f0[(action.axis, action.sign)]
    assert moved == pytest.approx(action.sign * (-step if action.shrink else step), abs=1e-12)
    for k in f0:
        if k != (action.axis, action.sign):
            assert f1[k] == pytest.approx(f0[k], abs=1e-12)
    assert after.yaw_rad == b.yaw_rad


def test_moves_follow_the_box_axes_and_yaw_wraps():
    b = _box(yaw=np.pi / 2)
    after = apply_action(b, Action("move", 0, 1))
    assert np.allclose(after.centre - b.centre, [0.0, FINE_M, 0.0], atol=1e-12)  # box x = up y at 90 deg
    b = Box((0, 0, 0), (0.1, 0.1, 0.1), np.pi - FINE_YAW / 2)
    assert -np.pi <= apply_action(b, Action("yaw", 2, 1)).yaw_rad < np.pi


def test_shrinking_stops_at_the_minimum_size():
    b = Box((0, 0, 0.05), (0.003, 0.05, 0.1))
    for _ in range(3):
        b = apply_action(b, Action("grow", 0, 1, coarse=True, shrink=True))
    assert b.size[0] == pytest.approx(MIN_SIZE_M)


def test_every_action_has_a_key_and_the_key_gives_it_back():
    for a in all_actions():
        key, shift = binding_for(a)
        assert lookup(key, ctrl=False, shift=shift) == a
    assert lookup("Z", ctrl=True) == "undo" and lookup("Y", ctrl=True) == "redo"
    assert lookup("F13") is None
    keys = [(b.key, b.ctrl) for b in KEY_BINDINGS]
    assert len(keys) == len(set(keys)), "a key is bound twice"


def test_points_in_box_respects_yaw():
    b = Box((0.0, 0.0, 0.05), (0.2, 0.02, 0.1), np.pi / 4)
    on_diag = np.array([[0.05, 0.05, 0.05], [0.05, -0.05, 0.05]])
    assert points_in_box(on_diag, b).tolist() == [True, False]


def test_truth_is_matched_modulo_a_quarter_turn():
    t = TrueBox(Box((0, 0, 0.05), (0.04, 0.10, 0.1), np.radians(10)), np.array([np.radians(10)]))
    turned = Box((0, 0, 0.05), (0.10, 0.04, 0.1), np.radians(100))  # the same box
    e = box_error(turned, t)
    assert e.pos_m < 1e-12 and e.size_m < 1e-12 and e.yaw_deg < 1e-6
    e = box_error(Box((0.003, 0, 0.05), (0.04, 0.107, 0.1), np.radians(13)), t)
    assert e.pos_m == pytest.approx(0.003) and e.size_m == pytest.approx(0.007) and e.yaw_deg == pytest.approx(3.0)
    assert not e.within()
