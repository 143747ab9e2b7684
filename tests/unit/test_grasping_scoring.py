"""The grasp trials' scoring (ground truth, benchmark only): pose errors and the failure classes."""

import numpy as np
import pytest

from sinref_app.drivers.sim.trials import (
    POSE_WRONG_AXIS_DEG,
    POSE_WRONG_CENTRE_M,
    box_pose_error,
    classify,
    surface_error,
)
from sinref_app.geometry.transforms import make_T, rotvec_to_R


def Rz(deg):
    return rotvec_to_R([0.0, 0.0, np.radians(deg)])


def cylinder(r=0.034, h=0.102, n=48, m=9):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    z = np.linspace(-h / 2, h / 2, m)
    A, Z = np.meshgrid(a, z)
    return np.stack([r * np.cos(A).ravel(), r * np.sin(A).ravel(), Z.ravel()], axis=1)


def box(size=(0.15, 0.05, 0.03), n=7):
    s = np.asarray(size) / 2
    g = np.linspace(-1, 1, n)
    X, Y, Z = np.meshgrid(g, g, g)
    P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    P = P[np.any(np.abs(P) == 1, axis=1)]  # the surface
    return P * s


def test_box_pose_error_up_to_sign_and_surface_error_forgives_symmetry():
    T_gt = make_T(np.eye(3), [0.5, 0.0, 0.05])
    I = np.eye(4)
    # a can turned 45 degrees about its own axis: the box axes are 45 degrees off, the surface is not
    turned = make_T(Rz(45), [0.5, 0.0, 0.05])
    ce, ax = box_pose_error(turned, T_gt, I, np.zeros(3))
    assert ce == pytest.approx(0.0, abs=1e-12) and ax == pytest.approx(45.0)
    assert surface_error(turned, T_gt, I, cylinder()) < 0.002
    # a box turned 90 degrees about z is a different surface (150 x 50 against 50 x 150)
    assert surface_error(turned, T_gt, I, box()) > 0.01
    # 180 degrees about z: the same box (up to sign), the same surface
    flipped = make_T(Rz(180), [0.5, 0.0, 0.05])
    assert box_pose_error(flipped, T_gt, I, np.zeros(3))[1] == pytest.approx(0.0, abs=1e-6)
    assert surface_error(flipped, T_gt, I, box()) < 1e-9
    # a 3 cm shift shows in both
    shifted = make_T(np.eye(3), [0.53, 0.0, 0.05])
    assert box_pose_error(shifted, T_gt, I, np.zeros(3))[0] == pytest.approx(0.03)
    assert surface_error(shifted, T_gt, I, box()) > 0.01


@pytest.mark.parametrize("outcome, kw, expected", [
    ("placed", dict(in_bin=True, found_iou=0.9, pose_err=(0.0, 0.0)), None),
    ("stopped", dict(in_bin=False, found_iou=0.9, pose_err=None), "safety stop"),
    ("not found", dict(in_bin=False, found_iou=None, pose_err=None), "not found"),
    ("rejected", dict(in_bin=False, found_iou=0.1, pose_err=None), "misidentified"),  # the wrong part's mask
    ("rejected", dict(in_bin=False, found_iou=0.8, pose_err=None), "pose rejected"),
    ("collision", dict(in_bin=False, found_iou=0.8, pose_err=(POSE_WRONG_CENTRE_M + 0.005, 0.0)), "pose wrong"),
    ("collision", dict(in_bin=False, found_iou=0.8, pose_err=(0.0, POSE_WRONG_AXIS_DEG + 5)), "pose wrong"),
    ("no grasp", dict(in_bin=False, found_iou=0.8, pose_err=(0.005, 3.0)), "unreachable"),
    ("unreachable", dict(in_bin=False, found_iou=0.8, pose_err=(0.005, 3.0)), "unreachable"),
    ("collision", dict(in_bin=False, found_iou=0.8, pose_err=(0.005, 3.0)), "collision"),
    ("not caught", dict(in_bin=False, found_iou=0.8, pose_err=(0.005, 3.0)), "slipped"),
    ("placed", dict(in_bin=False, found_iou=0.8, pose_err=(0.005, 3.0), wrong_object_in_bin=True), "misidentified"),
])
def test_failure_classes(outcome, kw, expected):
    assert classify(outcome, **kw) == expected


def test_a_turn_about_the_objects_symmetry_is_not_a_wrong_pose():
    T_gt = make_T(np.eye(3), [0.5, 0.0, 0.05])
    I = np.eye(4)
    # the can turned 45 deg about its axis and 5 mm off: the centred surface error is ~0
    turned = make_T(Rz(45), [0.505, 0.0, 0.05])
    rot = surface_error(turned, T_gt, I, cylinder(), centred=True)
    assert rot < 0.002 and surface_error(turned, T_gt, I, cylinder()) > 0.003
    err = box_pose_error(turned, T_gt, I, np.zeros(3))
    assert classify("collision", in_bin=False, found_iou=0.9, pose_err=err, rotation_surface_err=rot) == "collision"
    # a box turned 90 degrees is a wrong pose whatever its centre
    rot_box = surface_error(make_T(Rz(90), [0.5, 0.0, 0.05]), T_gt, I, box(), centred=True)
    assert classify("collision", in_bin=False, found_iou=0.9, pose_err=(0.0, 90.0), rotation_surface_err=rot_box) == "pose wrong"
