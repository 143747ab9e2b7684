"""Readers for robot pose files and hand-eye pair files (no OpenCV).

Accepted pose files (one pose, ``T_flange2base``, metres):

- JSON: a 4x4 list, or ``{"T_flange2base": 4x4}``, or ``{"x","y","z","qx","qy","qz","qw"}``;
- flat YAML (ROS-Industrial ``poses/N.yaml``): ``x: ..``, ``y: ..``, ``z: ..``, ``qx: ..`` .. ``qw: ..``
  (keys in any order; quaternion read by name, scalar ``qw``).

Pairs file (``--pairs``): a JSON list of ``{"T_flange2base": 4x4, "T_board2cam": 4x4}`` in metres.
A recorder that writes the inverse poses may name them so: ``"T_cam2board"`` (the camera in the
board frame) for ``T_board2cam`` and ``"T_base2flange"`` for ``T_flange2base`` are inverted on
reading. Pairs given under the usual names in the inverse convention are detected by
:func:`sinref_app.calibration.handeye.calibrate_hand_eye` (``PoseConventionError``).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sinref_app.errors import CorruptFileError, InputError, MissingFileError
from sinref_app.geometry.transforms import check_T, make_T, quat_xyzw_to_R
from sinref_app.io.bop import load_json

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _matrix(value, what: str) -> NDArray[np.float64]:
    try:
        return check_T(np.asarray(value, dtype=np.float64), atol=1e-4)
    except (ValueError, TypeError) as e:
        raise InputError(f"{what}: not a rigid 4x4 transform ({e})") from e


def pose_from_mapping(d: dict, what: str) -> NDArray[np.float64]:
    """4x4 pose from ``{"T_flange2base": 4x4}`` or position + ``quat_xyzw`` keys."""
    if "T_flange2base" in d:
        return _matrix(d["T_flange2base"], what)
    keys = ("x", "y", "z", "qx", "qy", "qz", "qw")
    missing = [k for k in keys if k not in d]
    if missing:
        raise InputError(f"{what}: missing pose field(s) {', '.join(missing)}")
    try:
        q = np.array([float(d[k]) for k in ("qx", "qy", "qz", "qw")])
        t = np.array([float(d[k]) for k in ("x", "y", "z")])
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
            raise ValueError("non-finite number (nan / inf)")
        n = float(np.sqrt(np.sum((q / max(np.abs(q).max(), 1e-300)) ** 2)) * max(np.abs(q).max(), 1e-300))
        if not 0.5 < n < 2.0:  # a recorder writes unit quaternions; far from 1 it is not one
            raise ValueError(f"quaternion norm {n:.3g} is not 1")
        return make_T(quat_xyzw_to_R(q / n), t)
    except (TypeError, ValueError, OverflowError) as e:
        raise InputError(f"{what}: bad pose values ({e})") from e


def read_pose_file(path: str | os.PathLike) -> NDArray[np.float64]:
    """Read one ``T_flange2base`` (metres) from a JSON or flat YAML pose file."""
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"pose file not found: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise CorruptFileError(f"cannot read pose file {p}: {e}") from e
    if p.suffix.lower() == ".json":
        try:
            d = json.loads(text)
        except json.JSONDecodeError as e:
            raise CorruptFileError(f"pose file {p} is not valid JSON: {e}") from e
        return pose_from_mapping(d, str(p)) if isinstance(d, dict) else _matrix(d, str(p))
    d = {}
    for line in text.splitlines():
        m = re.match(rf"^\s*(\w+)\s*:\s*({_NUM})\s*(?:#.*)?$", line)
        if m:
            d[m.group(1)] = float(m.group(2))
    return pose_from_mapping(d, str(p))


def checked_poses(poses, what: str) -> list[NDArray[np.float64]]:
    """Each pose as a validated rigid 4x4 float64 transform; :class:`InputError` names the bad one."""
    out = []
    for i, T in enumerate(poses):
        try:
            out.append(check_T(T, atol=1e-4))
        except ValueError as e:
            raise InputError(f"{what}[{i}] is not a rigid 4x4 transform: {e}") from e
    return out


def read_pairs(path: str | os.PathLike) -> tuple[list[NDArray[np.float64]], list[NDArray[np.float64]]]:
    """``(T_flange2base list, T_board2cam list)`` from a pairs JSON file (metres)."""
    p = Path(path)
    data = load_json(p)  # MissingFileError / CorruptFileError
    if not isinstance(data, list):
        raise InputError(f"{p}: expected a JSON list of {{'T_flange2base', 'T_board2cam'}} objects")
    from sinref_app.geometry.transforms import invert_T

    robot, cams = [], []
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise InputError(f"{p}: entry {i} is not an object with 'T_flange2base' and 'T_board2cam'")
        poses = []
        for name, inverse in (("T_flange2base", "T_base2flange"), ("T_board2cam", "T_cam2board")):
            if name in item and inverse in item:
                raise InputError(f"{p}: entry {i} gives both {name!r} and its inverse {inverse!r}; keep one")
            if name not in item and inverse not in item:
                raise InputError(f"{p}: entry {i} needs both 'T_flange2base' and 'T_board2cam' (or their inverses"
                                 " 'T_base2flange' / 'T_cam2board')")
            key = name if name in item else inverse
            T = _matrix(item[key], f"{p} entry {i} {key}")
            poses.append(T if key == name else invert_T(T))
        robot.append(poses[0])
        cams.append(poses[1])
    return robot, cams


def write_pairs(path: str | os.PathLike, T_flange2base, T_board2cam) -> Path:
    """Write a pairs JSON file atomically (the inverse of :func:`read_pairs`)."""
    from sinref_app.io.atomic import atomic_write_json

    return atomic_write_json(path, [{"T_flange2base": np.asarray(a).tolist(), "T_board2cam": np.asarray(b).tolist()}
                                    for a, b in zip(T_flange2base, T_board2cam)])


def _numbers(text: str) -> list[float]:
    return [float(x) for x in re.findall(_NUM, text)]


def read_tabb_dataset(folder: str | os.PathLike) -> dict:
    """Tabb & Ahmad Yousef RWHEC files, converted to metres and this project's names.

    Returns ``{"T_base2gripper": [..], "T_world2cam": [..], "T_base2world": 4x4, "T_gripper2cam": 4x4}``
    (robot_cali.txt = B_i, cali.txt extrinsics = A_i, transformations.txt X and Z; A_i X = Z B_i).
    """
    f = Path(folder)
    for name in ("robot_cali.txt", "cali.txt", "rwhe_AA_RPI/transformations.txt"):
        if not (f / name).is_file():
            raise MissingFileError(f"Tabb dataset file not found: {f / name}")
    nums = _numbers((f / "robot_cali.txt").read_text())
    n = int(nums[0])
    B = [np.asarray(nums[1 + 16 * i: 17 + 16 * i]).reshape(4, 4) for i in range(n)]
    lines = [ln.split() for ln in (f / "cali.txt").read_text().splitlines()[1:] if ln.strip()]
    A = []
    for parts in lines[:n]:
        v = [float(x) for x in parts[1:]]
        A.append(make_T(np.asarray(v[9:18]).reshape(3, 3), v[18:21]))
    txt = (f / "rwhe_AA_RPI/transformations.txt").read_text()
    xs = _numbers(txt.split("Z")[0])
    zs = _numbers(txt.split("Z")[1])[1:]  # skip the camera index after "Z"
    X = np.asarray(xs[:16]).reshape(4, 4)
    Z = np.asarray(zs[:16]).reshape(4, 4)

    def m(T):
        T = np.array(T, dtype=np.float64)
        T[:3, 3] /= 1000.0
        return T

    return {"T_base2gripper": [m(b) for b in B], "T_world2cam": [m(a) for a in A],
            "T_base2world": m(X), "T_gripper2cam": m(Z)}
