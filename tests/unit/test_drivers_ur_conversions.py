"""UR adapter conversions (axis-angle <-> T, TCP offset <-> flange), tested without a robot."""

from __future__ import annotations

import numpy as np
import pytest

from sinref_app.drivers import ur
from sinref_app.geometry.transforms import random_rotation


def test_pose_to_T_known_values():
    T = ur.pose_to_T([0.1, 0.2, 0.3, 0.0, 0.0, np.pi / 2])
    assert np.allclose(T[:3, 3], [0.1, 0.2, 0.3])
    assert np.allclose(T[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    T = ur.pose_to_T([0, 0, 0.5, np.pi, 0, 0])  # tool pointing down
    assert np.allclose(T[:3, :3], np.diag([1, -1, -1]), atol=1e-12)


def test_pose_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = random_rotation(rng)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, rng.uniform(-1, 1, 3)
        pose = ur.T_to_pose(T)
        assert np.linalg.norm(pose[3:]) <= np.pi + 1e-9
        assert np.allclose(ur.pose_to_T(pose), T, atol=1e-9)


def test_flange_from_tcp_with_offset():
    tcp_offset = [0, 0, 0.15, 0, 0, 0]  # TCP 15 cm along the flange z axis
    tcp_pose = [0.4, 0.0, 0.2, np.pi, 0, 0]  # TCP pointing down at z = 0.2
    T_f = ur.flange_from_tcp(tcp_pose, tcp_offset)
    assert np.allclose(T_f[:3, 3], [0.4, 0.0, 0.35])  # the flange is 15 cm above the TCP
    back = ur.tcp_target_from_flange(T_f, tcp_offset)
    assert np.allclose(ur.pose_to_T(back), ur.pose_to_T(tcp_pose), atol=1e-12)


def test_missing_ur_rtde_names_the_extra(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *a, **k):
        if name.startswith("rtde_"):
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    from sinref_app.errors import MissingExtraError

    with pytest.raises(MissingExtraError, match=r"sinref-studio\[ur\]"):
        ur.UrRobot("127.0.0.1")
