"""Versioned calibration files: units, frames, timestamps, input summary and residuals.

Format (JSON, ``schema = "sinref.calibration"``, ``version = 1``)::

    {"schema": "sinref.calibration", "version": 1, "kind": "hand_eye" | "tcp" | "intrinsics",
     "created_utc": "2026-12-12T21:50:00Z", "software": {"sinref": .., "opencv": ..},
     "units": {"length": "m", "angle": "rad", "residual_length": "mm", "residual_angle": "deg", ..},
     "frames": {"T_cam2flange": "maps camera points into the flange frame", ..},
     "result": {..}, "residuals": {..}, "inputs": {..}, "warnings": [..]}

Writes are atomic; an existing file is first copied to ``name.<timestamp>.bak`` so earlier
calibrations are never lost. Loading validates the schema, version, kind and every 4x4 in ``result``.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from sinref_app.calibration.errors import CalibrationFileError
from sinref_app.errors import CorruptFileError, IntrinsicsError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.geometry.transforms import check_T
from sinref_app.io.atomic import atomic_write_json, backup_existing, to_json_text
from sinref_app.io.bop import load_json

SCHEMA = "sinref.calibration"
VERSION = 1
KINDS = ("hand_eye", "tcp", "intrinsics")

UNITS = {"length": "m", "angle": "rad", "residual_length": "mm", "residual_angle": "deg", "pixels": "px"}

#: the 4x4 fields each kind must carry in ``result``
REQUIRED_TRANSFORMS = {
    "hand_eye": {"eye-in-hand": ("T_cam2flange", "T_board2base"), "eye-to-hand": ("T_cam2base", "T_board2flange")},
    "tcp": ("T_flange2tool",),
    "intrinsics": (),
}

FRAME_DOCS = {
    "T_cam2flange": "maps points in the camera frame (OpenCV: x right, y down, z forward) into the robot flange frame",
    "T_cam2base": "maps points in the camera frame into the robot base frame",
    "T_board2base": "maps points in the ChArUco board frame (OpenCV >= 4.7: origin top-left outer corner, z into the board) into the base frame",
    "T_board2flange": "maps points in the ChArUco board frame into the flange frame",
    "T_flange2tool": "maps points in the flange frame into the tool (TCP) frame",
    "T_tool2flange": "maps points in the tool frame into the flange frame; its translation is the TCP in the flange frame",
}


def _software() -> dict:
    import cv2

    from sinref_app import __version__

    return {"sinref": __version__, "opencv": cv2.__version__}


def make_record(kind: str, result: dict, residuals: dict, inputs: dict, warnings: list[str] | tuple[str, ...] = (),
                created_utc: str | None = None) -> dict:
    """Build a calibration record (a plain JSON-able dict)."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
    frames = {k: v for k, v in FRAME_DOCS.items() if k in result}
    rec = {"schema": SCHEMA, "version": VERSION, "kind": kind,
           "created_utc": created_utc or time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "software": _software(), "units": dict(UNITS), "frames": frames, "result": result,
           "residuals": residuals, "inputs": inputs, "warnings": list(warnings)}
    validate_record(json.loads(to_json_text(rec, indent=None)), "new record")
    return rec


def validate_record(rec: Any, source: str) -> dict:
    """Check a loaded record; return it. Raises :class:`CalibrationFileError`."""
    if not isinstance(rec, dict):
        raise CalibrationFileError(f"{source}: not a calibration record (expected a JSON object)")
    if rec.get("schema") != SCHEMA:
        raise CalibrationFileError(f"{source}: schema is {rec.get('schema')!r}, expected {SCHEMA!r}")
    v = rec.get("version")
    if not isinstance(v, int) or v < 1 or v > VERSION:
        raise CalibrationFileError(f"{source}: unsupported calibration file version {v!r} (this build reads <= {VERSION})")
    for key in ("kind", "created_utc", "units", "result", "residuals", "inputs"):
        if key not in rec:
            raise CalibrationFileError(f"{source}: missing {key!r}")
    kind = rec["kind"]
    if not isinstance(kind, str) or kind not in KINDS:
        raise CalibrationFileError(f"{source}: unknown calibration kind {kind!r}")
    if not isinstance(rec["units"], dict) or rec["units"].get("length") != "m":
        units = rec["units"].get("length") if isinstance(rec["units"], dict) else rec["units"]
        raise CalibrationFileError(f"{source}: length unit must be 'm', got {units!r}")
    res = rec["result"]
    if not isinstance(res, dict):
        raise CalibrationFileError(f"{source}: result must be a JSON object, got {type(res).__name__}")
    required: tuple[str, ...]
    if kind == "hand_eye":
        setup = res.get("setup")
        if setup not in REQUIRED_TRANSFORMS["hand_eye"]:
            raise CalibrationFileError(f"{source}: hand-eye setup must be eye-in-hand or eye-to-hand, got {setup!r}")
        required = REQUIRED_TRANSFORMS["hand_eye"][setup]
    elif kind == "intrinsics":
        required = ()
        cam = res.get("camera")
        if not isinstance(cam, dict) or not all(k in cam for k in ("fx", "fy", "cx", "cy", "width", "height")):
            raise CalibrationFileError(f"{source}: intrinsics result needs camera fx, fy, cx, cy, width, height")
        try:  # the numbers themselves: finite, positive focal lengths, a size the principal point fits
            CameraIntrinsics(float(cam["fx"]), float(cam["fy"]), float(cam["cx"]), float(cam["cy"]),
                             int(cam["width"]), int(cam["height"]))
        except IntrinsicsError as e:
            raise CalibrationFileError(f"{source} camera: {e}") from e
        except (TypeError, ValueError, OverflowError) as e:
            raise CalibrationFileError(f"{source} camera: bad intrinsics ({e})") from e
    else:
        required = REQUIRED_TRANSFORMS[kind]
    for name in required:
        if name not in res:
            raise CalibrationFileError(f"{source}: result lacks {name}")
        try:
            check_T(res[name], atol=1e-6)
        except (ValueError, TypeError) as e:
            raise CalibrationFileError(f"{source}: {name} is not a rigid transform ({e})") from e
    return rec


def save_calibration(path: str | os.PathLike, record: dict) -> tuple[Path, Path | None]:
    """Atomically write ``record``; an existing file is kept as a timestamped ``.bak`` first.

    Returns ``(path, backup_path_or_None)``.
    """
    validate_record(json.loads(to_json_text(record, indent=None)), "record to save")
    path = Path(path)
    backup = backup_existing(path) if path.exists() else None
    atomic_write_json(path, record)
    return path, backup


def load_calibration(path: str | os.PathLike, kind: str | None = None) -> dict:
    """Read and validate a calibration file; transforms come back as float64 4x4 arrays.

    Raises
    ------
    MissingFileError, CalibrationFileError
    """
    p = Path(path)
    try:
        rec = load_json(p)  # MissingFileError passes through
    except CorruptFileError as e:
        raise CalibrationFileError(f"cannot read calibration file: {e}") from e
    validate_record(rec, str(p))
    if kind is not None and rec["kind"] != kind:
        raise CalibrationFileError(f"{p}: is a {rec['kind']} calibration, expected {kind}")
    for k, v in list(rec["result"].items()):
        if k.startswith("T_") and isinstance(v, list):
            rec["result"][k] = np.asarray(v, dtype=np.float64)
    return rec
