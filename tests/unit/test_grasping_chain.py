"""The transform chain against hand-computed values, and the confidence gate."""

import numpy as np
import pytest

from sinref_app.geometry.transforms import make_T, rotvec_to_R
from sinref_app.grasping.chain import confidence_gate, flange_target, obj2base, obj2tool


def Rz(deg):
    return rotvec_to_R([0.0, 0.0, np.radians(deg)])


def test_obj2base_hand_computed():
    # flange at (0.5, 0, 0.4), turned 90 deg about z; camera 0.1 m along the flange's z;
    # object 0.3 m in front of the camera (camera z)
    T_f2b = make_T(Rz(90), [0.5, 0.0, 0.4])
    T_c2f = make_T(np.eye(3), [0.0, 0.0, 0.1])
    T_o2c = make_T(np.eye(3), [0.0, 0.0, 0.3])
    T = obj2base(T_f2b, T_c2f, T_o2c)
    # the object origin: flange origin + R_f (0, 0, 0.4) = (0.5, 0, 0.8); the rotation is the flange's
    np.testing.assert_allclose(T[:3, 3], [0.5, 0.0, 0.8], atol=1e-12)
    np.testing.assert_allclose(T[:3, :3], Rz(90), atol=1e-12)
    # an object point (0.01, 0, 0) lands at flange-rotated +y
    p = T @ [0.01, 0.0, 0.0, 1.0]
    np.testing.assert_allclose(p[:3], [0.5, 0.01, 0.8], atol=1e-12)


def test_obj2base_camera_looking_down():
    # camera looking straight down from z = 0.5 (camera z = -world z, camera x = world x)
    R_c = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    T_c2f = make_T(R_c, [0.0, 0.0, 0.0])
    T_f2b = make_T(np.eye(3), [0.4, 0.1, 0.5])
    T_o2c = make_T(np.eye(3), [0.02, 0.03, 0.45])  # 45 cm below the lens, 2 cm right, 3 cm "down" in the image
    T = obj2base(T_f2b, T_c2f, T_o2c)
    np.testing.assert_allclose(T[:3, 3], [0.42, 0.07, 0.05], atol=1e-12)


def test_flange_target_and_obj2tool_invert_each_other():
    T_tcp2flange = make_T(np.eye(3), [0.0, 0.0, 0.1034])  # Panda-like TCP 10.34 cm along the flange z
    T_tcp2base = make_T(Rz(30), [0.5, 0.2, 0.1])
    T_fl = flange_target(T_tcp2base, T_tcp2flange)
    # the flange sits 10.34 cm back along the TCP's z (here world z): (0.5, 0.2, -0.0034)
    np.testing.assert_allclose(T_fl[:3, 3], [0.5, 0.2, 0.1 - 0.1034], atol=1e-12)
    np.testing.assert_allclose(T_fl @ T_tcp2flange, T_tcp2base, atol=1e-12)
    T_obj2base = make_T(Rz(45), [0.5, 0.2, 0.08])
    T_o2t = obj2tool(T_obj2base, T_tcp2base)
    np.testing.assert_allclose(T_tcp2base @ T_o2t, T_obj2base, atol=1e-12)
    np.testing.assert_allclose(T_o2t[:3, 3], [0.0, 0.0, -0.02], atol=1e-12)


def test_chain_refuses_non_rigid_input():
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(ValueError):
        obj2base(np.eye(4), np.eye(4), bad)


def test_confidence_gate():
    assert confidence_gate(0.5, 0.2).accepted
    g = confidence_gate(0.1, 0.2)
    assert not g.accepted and "0.10" in g.reason and "0.20" in g.reason
    assert not confidence_gate(float("nan"), 0.2).accepted
    assert not confidence_gate(0.9, 0.2, identity_score=0.1, min_identity=0.3).accepted
    assert confidence_gate(0.9, 0.2, identity_score=0.5, min_identity=0.3).accepted


def test_grip_width_check_flags_an_empty_close_and_a_part_of_the_wrong_width():
    from sinref_app.grasping.chain import grip_width_check

    assert grip_width_check(0.4, 44.0) == "empty"
    assert grip_width_check(45.5, 44.0) == "ok"  # the sugar box's 44 mm side caught
    assert grip_width_check(27.0, 52.0) == "narrower"  # jenga caught across its 28 mm side, 52 planned
    assert grip_width_check(66.0, 44.0) == "wider"  # a can between the fingers where the box was planned
    assert grip_width_check(None, 44.0) == "unknown"
    assert grip_width_check(float("nan"), 44.0) == "unknown"


def test_pick_errors_are_classified_by_type():
    from sinref_app.app.pick import classify_error
    from sinref_app.errors import (
        CollisionError,
        DeviceFaultError,
        DeviceTimeoutError,
        ObjectDroppedError,
        SafetyViolation,
        UnreachableError,
        WorkspaceViolation,
    )

    # the message text no longer decides: a "blocked" fault is an error unless typed a collision
    assert classify_error(DeviceFaultError("blocked: 17.9 mm off target")) == "error"
    assert classify_error(CollisionError("anything")) == "collision"
    assert classify_error(DeviceTimeoutError("x")) == "collision"
    assert classify_error(UnreachableError("x")) == "unreachable"
    assert classify_error(WorkspaceViolation("x")) == "unreachable"
    assert classify_error(ObjectDroppedError("x")) == "dropped"
    assert classify_error(SafetyViolation("stopped by the operator: STOP")) == "stopped"
    assert classify_error(ValueError("x")) == "error"
