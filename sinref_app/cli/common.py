"""Helpers shared by the ``sinref`` sub-commands: camera files, JSON output."""

from __future__ import annotations

import numpy as np

import sys
from pathlib import Path

from sinref_app.errors import IntrinsicsError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.atomic import to_json_text
from sinref_app.io.bop import load_json


def _number(v, what: str, path) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise IntrinsicsError(f"{path}: {what} must be a number, got {v!r}")
    return float(v)


def _scale(v, what: str, path) -> float:
    """A depth scale: a finite positive number (a 0, NaN or negative scale makes every depth wrong)."""
    x = _number(v, what, path)
    if not np.isfinite(x) or x <= 0:
        raise IntrinsicsError(f"{path}: {what} must be a positive number, got {v!r}")
    return x


def load_camera_file(path: str | Path, width: int, height: int, im_id: int | None = None) -> tuple[CameraIntrinsics, float]:
    """Intrinsics and depth scale (metres per raw unit) from a camera JSON file.

    Accepted forms: ``{"cam_K": [9 numbers], "depth_scale": mm_per_unit}`` (BOP / SAM-6D camera
    file), ``{"fx", "fy", "cx", "cy", "depth_scale_m"}``, or a BOP ``scene_camera.json`` with
    image-id keys (``im_id`` picks the entry; a file with one entry needs none).
    """
    raw = load_json(path)
    if not isinstance(raw, dict) or not raw:
        raise IntrinsicsError(f"{path}: camera file must be a JSON object")
    if all(isinstance(k, str) and k.isdigit() for k in raw):
        if im_id is None:
            if len(raw) != 1:
                raise IntrinsicsError(f"{path} holds {len(raw)} frames; say which with --im-id")
            raw = next(iter(raw.values()))
        elif str(im_id) in raw:
            raw = raw[str(im_id)]
        else:
            raise IntrinsicsError(f"{path} has no entry for image {im_id}")
    if not isinstance(raw, dict):
        raise IntrinsicsError(f"{path}: the camera entry must be a JSON object")
    try:
        if "cam_K" in raw:
            K = CameraIntrinsics.from_K(np.asarray(raw["cam_K"], dtype=np.float64), width, height)
            return K, _scale(raw.get("depth_scale", 1.0), "depth_scale", path) / 1000.0
        if all(k in raw for k in ("fx", "fy", "cx", "cy")):
            K = CameraIntrinsics(*(_number(raw[k], k, path) for k in ("fx", "fy", "cx", "cy")), width, height)
            if "depth_scale_m" in raw:
                return K, _scale(raw["depth_scale_m"], "depth_scale_m", path)
            return K, _scale(raw.get("depth_scale", 1.0), "depth_scale", path) / 1000.0
    except (TypeError, ValueError) as e:
        raise IntrinsicsError(f"{path}: bad camera values ({e})") from e
    raise IntrinsicsError(f"{path}: expected cam_K (+ depth_scale in mm) or fx/fy/cx/cy (+ depth_scale_m)")


def print_json(obj) -> None:
    sys.stdout.write(to_json_text(obj) + "\n")
    sys.stdout.flush()


def open_dataset_with_refs(root: str | Path, refs_path: str | Path | None):
    """(BopDataset, {obj_id: (scene_id, im_id)}) for the single-reference commands; a dataset
    without references (no --refs and no refs.json in ROOT) is a DatasetError."""
    from sinref_app.errors import DatasetError
    from sinref_app.io.bop import BopDataset
    from sinref_app.io.bop_protocol import load_refs

    dataset = BopDataset(root)
    refs = load_refs(dataset, refs_path)
    if not refs:
        raise DatasetError(f"no references: pass --refs or put refs.json in {dataset.root}")
    return dataset, refs


__all__ = ["load_camera_file", "open_dataset_with_refs", "print_json"]
