"""Five-point TCP on synthetic ground truth, orientation from axis points, bad inputs."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.calibration.errors import DegenerateMotionError, TooFewPosesError
from sinref_app.calibration.tcp import calibrate_tcp, solve_tool_point
from sinref_app.errors import CalibrationError, InputError
from sinref_app.geometry.transforms import invert_T, make_T, rotation_error_deg, rotvec_to_R

T_TOOL2FLANGE = make_T(rotvec_to_R([0.3, -0.2, 0.5]), [0.012, -0.008, 0.185])  # a 185 mm gripper TCP
FIXED = np.array([0.7, -0.1, 0.25])


def touch_poses(rng, n=5, noise_m=1e-4, spread_rad=0.6):
    """Flange poses that put the true TCP on FIXED (with the robot's positioning noise)."""
    out = []
    t = T_TOOL2FLANGE[:3, 3]
    base_R = rotvec_to_R([np.pi, 0, 0])  # tool pointing down
    for k in range(n):
        R = base_R @ rotvec_to_R(rng.normal(0, spread_rad / 2, 3))
        p = FIXED - R @ t + rng.normal(0, noise_m, 3)
        out.append(make_T(R, p))
    return out


def test_tool_point_within_half_a_millimetre():
    rng = np.random.default_rng(0)
    for trial in range(5):
        res = calibrate_tcp(touch_poses(rng, 5))
        assert np.linalg.norm(res.tool_point_flange_m - T_TOOL2FLANGE[:3, 3]) < 5e-4
        assert np.linalg.norm(res.fixed_point_base_m - FIXED) < 5e-4
        assert res.residuals_m.shape == (5,) and res.rms_m < 3e-4
        assert res.condition < 100
        # no orientation points: the tool axes are the flange axes
        np.testing.assert_allclose(res.T_tool2flange[:3, :3], np.eye(3), atol=1e-12)
        np.testing.assert_allclose(res.T_tool2flange[:3, 3], res.tool_point_flange_m)


def test_exact_without_noise_and_residual_flags_a_bad_pose():
    rng = np.random.default_rng(1)
    poses = touch_poses(rng, 6, noise_m=0.0)
    t, c, res, cond, _ = solve_tool_point(poses)
    np.testing.assert_allclose(t, T_TOOL2FLANGE[:3, 3], atol=1e-9)
    assert res.max() < 1e-9
    poses[3] = poses[3] @ make_T(np.eye(3), [0.004, 0, 0])  # operator missed the point by 4 mm
    _, _, res, _, _ = solve_tool_point(poses)
    assert int(np.argmax(res)) == 3


def test_orientation_from_z_and_x_points():
    rng = np.random.default_rng(2)
    touch = touch_poses(rng, 5, noise_m=2e-5)
    R_tool = T_TOOL2FLANGE[:3, :3]
    T_ref = touch[0]
    R_ref = T_ref[:3, :3]
    # same orientation; the TCP moved 50 mm along the tool +Z, then 40 mm along the tool +X
    z_dir_base = R_ref @ R_tool[:, 2]
    x_dir_base = R_ref @ R_tool[:, 0]
    T_z = make_T(R_ref, T_ref[:3, 3] + 0.05 * z_dir_base)
    T_x = make_T(R_ref, T_ref[:3, 3] + 0.04 * x_dir_base)
    res = calibrate_tcp(touch, T_ref=T_ref, T_z=T_z, T_x=T_x)
    assert rotation_error_deg(res.T_tool2flange[:3, :3], R_tool) < 0.2
    np.testing.assert_allclose(res.T_flange2tool, invert_T(res.T_tool2flange), atol=1e-12)
    assert "X" in res.orientation_source
    # Z only: z matches, x is the flange x made orthogonal
    res_z = calibrate_tcp(touch, T_ref=T_ref, T_z=T_z)
    assert np.degrees(np.arccos(np.clip(res_z.T_tool2flange[:3, 2] @ R_tool[:, 2], -1, 1))) < 0.2
    # orientation not held between the reference and the +Z point
    T_bad = make_T(R_ref @ rotvec_to_R([0.05, 0, 0]), T_z[:3, 3])
    with pytest.raises(CalibrationError, match="orientation changed"):
        calibrate_tcp(touch, T_ref=T_ref, T_z=T_bad)
    with pytest.raises(InputError, match="both"):
        calibrate_tcp(touch, T_ref=T_ref)


def test_bad_tcp_inputs():
    rng = np.random.default_rng(3)
    with pytest.raises(TooFewPosesError, match="at least 4"):
        calibrate_tcp(touch_poses(rng, 3))
    same = touch_poses(rng, 1, noise_m=0) * 5
    with pytest.raises(DegenerateMotionError, match="degenerate"):
        calibrate_tcp(same)
    # rotations about the tool axis only leave the point along that axis undetermined
    R0 = rotvec_to_R([np.pi, 0, 0])
    spin = [make_T(R0 @ rotvec_to_R([0, 0, a]), FIXED - R0 @ rotvec_to_R([0, 0, a]) @ [0, 0, 0.2])
            for a in np.linspace(0, 2, 5)]
    with pytest.raises(DegenerateMotionError):
        calibrate_tcp(spin)
    bad = np.eye(4)
    bad[3, 0] = 1
    with pytest.raises(InputError, match=r"T_flange2base\[0\]"):
        calibrate_tcp([bad] * 4)
