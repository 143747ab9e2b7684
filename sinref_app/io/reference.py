"""The reference record: everything SinRef Studio knows about one onboarded object.

One folder per object::

    <name>/record.json   format_version, name, created (ISO 8601 UTC), intrinsics, T_obj2cam
                         (metres), box_size_m, depth file scale, optional obj_id / symmetry hint
    <name>/rgb.png       (H, W, 3) colour image of the reference view
    <name>/depth.png     uint16 depth, ``depth_m = raw * depth_scale_m`` (record.json)
    <name>/mask.png      object mask (255 = object)
    <name>/precomputed.npz  optional: what an estimator derives from the reference view alone
                         (downsampled clouds, normals, features, keypoints, ...), one group of
                         arrays per estimator configuration key (record.json ``precomputed``)

``T_obj2cam`` maps object-frame points into the reference camera frame; the object frame's
origin is the centre of the annotated box (``box_center_m`` = 0, the annotator's convention; records
made from BOP ground truth keep the model frame and store the box centre there) and ``box_size_m``
its full side lengths along the object's x, y, z axes. Every file is written atomically (temp + fsync + rename) and record.json
last, so a folder with a valid record.json is always complete; an existing record is copied to a
timestamped ``.bak`` folder before it is replaced.

``precomputed`` is a cache, not part of the annotation: this layer stores and reads the arrays
without knowing what they mean (the estimation layer does, e.g.
:mod:`sinref_app.estimation.geometric.precompute`), each group carries the
:meth:`ReferenceRecord.content_fingerprint` of the views it was computed from, and a record without
it (every record written before it existed) or with an unreadable file loads with an empty cache,
which the estimator fills on first use.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import io
import os
import re
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sinref_app.errors import CorruptFileError, InvalidDepthError, InvalidMaskError, MissingFileError
from sinref_app.geometry.camera import CameraIntrinsics, check_depth_valid, masked_point_cloud
from sinref_app.geometry.transforms import apply_T, check_T, invert_T, orthonormalize
from sinref_app.io.atomic import atomic_write_image, atomic_write_json
from sinref_app.io.bop import load_json
from sinref_app.io.images import read_depth_raw, read_mask, read_rgb

FORMAT_VERSION = 1
#: depth is stored with 0.1 mm per unit: 0-6.5 m range at sub-millimetre resolution
DEPTH_SCALE_M = 1e-4
MIN_REFERENCE_POINTS = 50
#: file of the precomputed estimator data inside a record folder
PRECOMPUTED_FILE = "precomputed.npz"
_KEY_RE = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


@dataclass
class ReferenceRecord:
    """One annotated reference view of an object (see module docstring for frames and units)."""

    name: str
    rgb: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    intrinsics: CameraIntrinsics
    T_obj2cam: np.ndarray
    box_size_m: np.ndarray
    obj_id: int | None = None
    symmetric: bool = False
    box_center_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    created: str = field(default_factory=lambda: _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))
    format_version: int = FORMAT_VERSION
    notes: str = ""
    #: estimator key -> {array name -> array}: data derived from this view alone (see module docstring)
    precomputed: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False, compare=False)

    def content_fingerprint(self) -> str:
        """A hex digest of what derived data depends on: the images (depth at the stored 0.1 mm
        resolution, so a record and its saved-and-loaded copy agree), intrinsics, pose (rounded to
        1e-9) and box. Precomputed data whose fingerprint differs was made from another view."""
        h = hashlib.sha1()
        raw = np.clip(np.round(np.nan_to_num(np.asarray(self.depth_m, float)) / DEPTH_SCALE_M), 0, 65535).astype(np.uint16)
        for a in (np.asarray(self.rgb, np.uint8), raw, np.packbits(np.asarray(self.mask) > 0),
                  np.round(np.asarray(self.T_obj2cam, float), 9), np.round(np.asarray(self.box_size_m, float), 9),
                  np.round(np.asarray(self.box_center_m, float), 9)):
            h.update(str(a.shape).encode())
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(repr(sorted(self.intrinsics.to_dict().items())).encode())
        return h.hexdigest()

    def validate(self) -> None:
        """Raise a typed :class:`sinref_app.errors.InputError` if the record cannot be used."""
        if not self.name or "/" in self.name or self.name.startswith("."):
            raise CorruptFileError(f"invalid reference name {self.name!r}")
        self.intrinsics.check_image(self.rgb, "reference rgb")
        self.intrinsics.check_image(self.depth_m, "reference depth")
        self.intrinsics.check_image(self.mask, "reference mask")
        try:
            check_T(self.T_obj2cam, atol=1e-4)
        except ValueError as e:
            raise CorruptFileError(f"reference pose T_obj2cam is invalid: {e}") from e
        box = np.asarray(self.box_size_m, dtype=float)
        if box.shape != (3,) or not np.all(np.isfinite(box)) or np.any(box <= 0):
            raise CorruptFileError(f"box size must be 3 positive lengths in metres, got {self.box_size_m}")
        centre = np.asarray(self.box_center_m, dtype=float)
        if centre.shape != (3,) or not np.all(np.isfinite(centre)):
            raise CorruptFileError(f"box centre must be 3 finite coordinates in metres, got {self.box_center_m}")
        d = np.asarray(self.depth_m, dtype=float)
        if np.any(d < 0) or np.any(np.isinf(d)):
            raise InvalidDepthError("reference depth holds negative or infinite values")
        check_depth_valid(self.depth_m, "reference depth")
        if not np.any(self.mask):
            raise InvalidMaskError("reference mask is empty")
        self.cloud_cam(min_points=MIN_REFERENCE_POINTS)

    def cloud_cam(self, min_points: int = 1, erode_px: int = 0):
        """Masked coloured cloud of the reference in its camera frame (metres)."""
        return masked_point_cloud(self.depth_m, self.mask, self.intrinsics, self.rgb, min_points=min_points, erode_px=erode_px)

    def cloud_obj(self, min_points: int = 1, erode_px: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """Focalised reference: points in the object frame ``P_r^o = R_r^T (P_r - t_r)`` and colours."""
        c = self.cloud_cam(min_points=min_points, erode_px=erode_px)
        return apply_T(invert_T(self.T_obj2cam), c.points), c.colors

    @property
    def diameter_m(self) -> float:
        """Diagonal of the annotated box, metres (the object's size for thresholds)."""
        return float(np.linalg.norm(self.box_size_m))


def save_reference(record: ReferenceRecord, folder: str | os.PathLike, *, keep_previous: bool = True,
                   extra: Callable[[Path], None] | None = None) -> Path:
    """Validate and write ``record`` as ``folder``; returns the folder.

    ``extra(tmp_folder)`` writes further files of the same version (the annotator's
    ``annotation.json`` and ``views/``) into the new folder before ``record.json``, so they are
    swapped in with it, all or nothing.

    Written whole or not at all: the new version is written into a hidden sibling
    (``.NAME.saving-XXXX``, ``record.json`` last), then swapped in by two renames (the previous
    version to ``NAME.<time>.bak`` — kept when ``keep_previous``, else removed — and the new one to
    ``NAME``). A process killed at any moment leaves either the previous complete record or the
    new complete one; killed between the two renames, ``NAME`` is missing and
    :func:`load_reference` puts the newest complete version back (:func:`recover_reference`).
    """
    import shutil
    import uuid

    from sinref_app.io.atomic import _fsync_dir, backup_name

    record.validate()
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    recover_reference(folder)  # a save killed between its renames: its newest version comes back first
    for pat in (f".{folder.name}.saving-*", f".{folder.name}.replaced-*"):  # left by a save that was killed
        for stale in folder.parent.glob(pat):
            shutil.rmtree(stale, ignore_errors=True)
    tmp = folder.parent / f".{folder.name}.saving-{uuid.uuid4().hex[:8]}"
    try:
        _write_record_files(record, tmp, extra)
        if folder.exists():
            old = backup_name(folder) if keep_previous else folder.parent / f".{folder.name}.replaced-{uuid.uuid4().hex[:8]}"
            os.rename(folder, old)
            os.rename(tmp, folder)
            _fsync_dir(folder.parent)
            if not keep_previous:
                shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, folder)
            _fsync_dir(folder.parent)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _write_record_files(record: ReferenceRecord, folder: Path, extra: Callable[[Path], None] | None = None) -> None:
    folder.mkdir(parents=True, exist_ok=False)
    if extra is not None:
        extra(folder)
    atomic_write_image(folder / "rgb.png", np.asarray(record.rgb, np.uint8))
    raw = np.clip(np.round(np.nan_to_num(record.depth_m) / DEPTH_SCALE_M), 0, 65535).astype(np.uint16)
    atomic_write_image(folder / "depth.png", raw)
    atomic_write_image(folder / "mask.png", (np.asarray(record.mask) > 0).astype(np.uint8) * 255)
    keys = _write_precomputed(record.precomputed, folder / PRECOMPUTED_FILE)
    meta = {
        "format_version": record.format_version,
        "name": record.name,
        "created": record.created,
        "obj_id": record.obj_id,
        "symmetric": bool(record.symmetric),
        "intrinsics": record.intrinsics.to_dict(),
        "T_obj2cam": np.asarray(record.T_obj2cam, float).tolist(),
        "box_size_m": np.asarray(record.box_size_m, float).tolist(),
        "box_center_m": np.asarray(record.box_center_m, float).tolist(),
        "depth_scale_m": DEPTH_SCALE_M,
        "files": {"rgb": "rgb.png", "depth": "depth.png", "mask": "mask.png"},
        "units": "metres; T_obj2cam maps object-frame points into the reference camera frame",
        "notes": record.notes,
    }
    if keys:
        meta["precomputed"] = {"file": PRECOMPUTED_FILE, "keys": keys}
    atomic_write_json(folder / "record.json", meta)  # last: marks the record complete


def _write_precomputed(groups: dict[str, dict[str, np.ndarray]], path: Path) -> list[str]:
    """Write the precomputed groups as one .npz (entries ``<key>/<name>``); returns the keys written."""
    from sinref_app.io.atomic import atomic_write_bytes

    arrays = {}
    for key, group in sorted(groups.items()):
        if not _KEY_RE.match(key):
            raise ValueError(f"precomputed key must be lower-case letters, digits, '-' or '_', got {key!r}")
        for name, a in group.items():
            arrays[f"{key}/{name}"] = np.asarray(a)
    if not arrays:
        return []
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())
    return sorted(groups)


def _read_precomputed(folder: Path, meta: dict) -> dict[str, dict[str, np.ndarray]]:
    """The precomputed groups named in record.json; empty for a record without them (written
    before they existed) or whose file cannot be read: it is a cache, recomputed on first use."""
    info = meta.get("precomputed")
    if not isinstance(info, dict) or not isinstance(info.get("file"), str) or "/" in info["file"]:
        return {}
    groups: dict[str, dict[str, np.ndarray]] = {}
    try:
        with np.load(folder / info["file"], allow_pickle=False) as z:
            for entry in z.files:
                key, _, name = entry.partition("/")
                groups.setdefault(key, {})[name] = z[entry]
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        return {}
    return {k: g for k, g in groups.items() if k in set(info.get("keys") or [])}


def recover_reference(folder: str | os.PathLike) -> bool:
    """If ``folder`` is missing because a save was killed between its two renames, put the newest
    complete version back: the new one (``.NAME.saving-*`` or ``.NAME.replaced-*`` holding a
    ``record.json``) or else the newest ``NAME.*.bak``. Returns whether anything was recovered."""
    folder = Path(folder)
    if folder.exists() or not folder.parent.is_dir():
        return False
    cands = [p for pat in (f".{folder.name}.saving-*", f".{folder.name}.replaced-*", f"{folder.name}.*.bak")
             for p in folder.parent.glob(pat) if (p / "record.json").is_file()]
    if not cands:
        return False
    newest = max(cands, key=lambda p: (p / "record.json").stat().st_mtime_ns)
    os.rename(newest, folder)
    return True


def load_reference(folder: str | os.PathLike) -> ReferenceRecord:
    """Load and validate a reference record folder."""
    folder = Path(folder)
    if not folder.is_dir():
        recover_reference(folder)
    if not folder.is_dir():
        raise MissingFileError(f"reference folder not found: {folder}")
    meta = load_json(folder / "record.json")
    if not isinstance(meta, dict):
        raise CorruptFileError(f"{folder / 'record.json'} must hold a JSON object")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise CorruptFileError(f"{folder} has reference format version {version!r}; this SinRef Studio reads {FORMAT_VERSION}")
    try:
        files = meta.get("files", {})
        rgb = read_rgb(folder / files.get("rgb", "rgb.png"))
        depth_raw = read_depth_raw(folder / files.get("depth", "depth.png"))
        mask = read_mask(folder / files.get("mask", "mask.png"))
        T = np.asarray(meta["T_obj2cam"], dtype=np.float64)
        if T.shape != (4, 4):
            raise CorruptFileError(f"T_obj2cam must be 4x4, got shape {T.shape}")
        R = T[:3, :3]
        if not np.all(np.isfinite(T)) or np.any(np.abs(R) > 1.01) or not np.allclose(R.T @ R, np.eye(3), atol=1e-2):
            raise CorruptFileError(f"T_obj2cam in {folder / 'record.json'} is not a rigid transform: {T.tolist()}")
        T[:3, :3] = orthonormalize(R)  # undo the rounding of the stored numbers only
        scale = meta.get("depth_scale_m", DEPTH_SCALE_M)
        if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not (0 < scale <= 1.0):
            raise CorruptFileError(f"depth_scale_m in {folder / 'record.json'} must be in (0, 1] metres per unit, got {scale!r}")
        obj_id = meta.get("obj_id")
        if obj_id is not None and (isinstance(obj_id, bool) or not isinstance(obj_id, int) or obj_id < 1):
            raise CorruptFileError(f"obj_id in {folder / 'record.json'} must be a positive integer or null, got {obj_id!r}")
        record = ReferenceRecord(
            name=str(meta["name"]),
            rgb=rgb,
            depth_m=depth_raw.astype(np.float64) * float(scale),
            mask=mask,
            intrinsics=CameraIntrinsics.from_dict(meta["intrinsics"]),
            T_obj2cam=T,
            box_size_m=np.asarray(meta["box_size_m"], dtype=np.float64),
            obj_id=obj_id,
            symmetric=bool(meta.get("symmetric", False)),
            box_center_m=np.asarray(meta.get("box_center_m", [0, 0, 0]), dtype=np.float64).reshape(3),
            created=str(meta.get("created", "")),
            format_version=int(version),
            notes=str(meta.get("notes", "")),
            precomputed=_read_precomputed(folder, meta),
        )
    except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
        raise CorruptFileError(f"{folder / 'record.json'} is malformed: {e}") from e
    record.validate()
    return record
