"""Helpers shared by the ``sinref`` sub-commands: camera files, JSON output, output paths."""

from __future__ import annotations

import numpy as np

import os
import sys
from collections.abc import Iterable
from pathlib import Path

from sinref_app.app.estimators import DEFAULT_ESTIMATOR, available_estimators
from sinref_app.errors import IntrinsicsError, OutputNotWritableError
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


#: image formats OpenCV writes (``cv2.imencode``), for overlays and drawings
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def check_output_path(path: str | os.PathLike | None, *, suffixes: Iterable[str] | None = None, folder: bool = False,
                      what: str = "output") -> Path | None:
    """Refuse an output path that cannot be written, before any work is done; returns it as a Path
    (``None`` passes through, for an option not given).

    A file: not an existing folder, its name ending in one of ``suffixes`` (lower-case, with the
    dot; e.g. :data:`IMAGE_SUFFIXES`) when given. ``folder``: the path is a folder to write into;
    an existing one must be a writable folder. Either way, a folder that does not exist yet must be
    creatable: its nearest existing ancestor is a folder (not a file) and writable. Nothing is
    created. Raises :class:`~sinref_app.errors.OutputNotWritableError` with ``what`` (the option)
    and the path in a one-line message.
    """
    if path is None:
        return None
    p = Path(path)
    head = f"{what} {p}"
    if suffixes is not None and not folder:
        allowed = tuple(s.lower() for s in suffixes)
        if p.suffix.lower() not in allowed:
            got = f"'{p.suffix}' files" if p.suffix else "a file without an extension"
            raise OutputNotWritableError(f"{head}: cannot write {got}; use one of {', '.join(allowed)}")
    if os.path.lexists(p):
        if folder:
            if not p.is_dir():
                raise OutputNotWritableError(f"{head}: cannot write into it, it is a file, not a folder")
            if not os.access(p, os.W_OK | os.X_OK):
                raise OutputNotWritableError(f"{head}: cannot write into it, the folder is not writable")
            return p
        if p.is_dir():
            raise OutputNotWritableError(f"{head}: cannot write it, it is a folder; give a file name")
    # the file (or the new folder) is created in its parent: the nearest existing ancestor decides
    anc = p.absolute().parent
    while not os.path.lexists(anc) and anc != anc.parent:
        anc = anc.parent
    if not anc.is_dir():
        raise OutputNotWritableError(f"{head}: cannot write it, {anc} is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputNotWritableError(f"{head}: cannot write it, the folder {anc} is not writable")
    return p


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


__all__ = ["IMAGE_SUFFIXES", "check_output_path", "load_camera_file", "open_dataset_with_refs", "print_json"]


def add_estimator_option(parser, *, help_extra: str = "") -> None:
    """The one ``--estimator`` option every command shares: its names and its default
    (:data:`sinref_app.app.estimators.DEFAULT_ESTIMATOR`) come from the estimator registry."""
    parser.add_argument("--estimator", default=DEFAULT_ESTIMATOR, metavar="NAME",
                        help=f"pose estimator, one of {', '.join(available_estimators())} (default {DEFAULT_ESTIMATOR})"
                             + (f"; {help_extra}" if help_extra else ""))

