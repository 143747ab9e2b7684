"""A project folder: the cell's calibrations and the onboarded objects' reference records.

Layout::

    PROJECT/project.json                 {"schema": "sinref.project", "version": 1, "name": ..}
    PROJECT/calibrations/hand_eye.json   sinref.calibration records (sinref_app.calibration.store)
    PROJECT/calibrations/tcp.json
    PROJECT/calibrations/intrinsics.json
    PROJECT/references/<name>/           reference records (sinref_app.io.reference)
    PROJECT/references/<name>/thumb.png  a small crop of the reference view around the mask
    PROJECT/trash/<name>.<stamp>/        deleted objects (moved, never erased)

Every write is atomic (temp + fsync + rename) and replaced files keep a ``.bak`` copy, so an app
killed at any moment loses nothing that was saved. Qt-free: the window, the CLI and the tests use it.
"""

from __future__ import annotations

import os
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sinref_app.errors import CorruptFileError, InputError, MissingFileError, OutputNotWritableError
from sinref_app.io.atomic import atomic_write_image, atomic_write_json

SCHEMA = "sinref.project"
VERSION = 1
CALIBRATION_KINDS = ("hand_eye", "tcp", "intrinsics")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
THUMB_PX = 96


def check_project_folder(folder: str | os.PathLike) -> Path:
    """The folder as a :class:`Path` if a project can live there: not a file, and no file where
    one of its parent folders should be (else :class:`InputError`, naming the file)."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"project {folder}: is a file, not a folder; choose a folder for the project")
    for parent in folder.parents:  # the nearest existing ancestor must be a folder
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"project {folder}: {parent} is a file, not a folder; a project cannot be "
                                 "created under a file")
            break
    return folder


def is_project(folder: str | os.PathLike) -> bool:
    """True where ``folder`` holds a project file (``project.json``); not validated."""
    return (Path(folder) / "project.json").is_file()


def check_object_name(name: str) -> str:
    """The name if it can be a folder name on every platform; else :class:`InputError`."""
    if not isinstance(name, str) or not _NAME.match(name) or name.endswith(".bak"):
        raise InputError(f"object name {name!r} must be 1-64 letters, digits, '_', '-' or '.', starting with a letter"
                         " or digit")
    return name


def make_thumbnail(rgb: np.ndarray, mask: np.ndarray, size_px: int = THUMB_PX) -> np.ndarray:
    """A square RGB crop around the mask (10 % margin), resized to ``size_px``; dimmed background."""
    import cv2

    ys, xs = np.nonzero(mask)
    img = np.asarray(rgb, np.uint8).copy()
    if xs.size == 0:
        return cv2.resize(img, (size_px, size_px), interpolation=cv2.INTER_AREA)
    img[~(mask > 0)] = (img[~(mask > 0)] * 0.35).astype(np.uint8)
    cx, cy = (xs.min() + xs.max()) / 2, (ys.min() + ys.max()) / 2
    half = max(xs.max() - xs.min(), ys.max() - ys.min()) * 0.6 + 2
    x0, x1 = int(max(0, cx - half)), int(min(img.shape[1], cx + half))
    y0, y1 = int(max(0, cy - half)), int(min(img.shape[0], cy + half))
    return cv2.resize(img[y0:y1, x0:x1], (size_px, size_px), interpolation=cv2.INTER_AREA)


@dataclass(frozen=True)
class ObjectEntry:
    """One onboarded object as listed in a project."""

    name: str
    folder: Path
    created: str
    box_size_m: tuple[float, float, float]
    thumbnail: Path | None


class Project:
    """A project folder (see module docstring). ``Project.open(folder)`` creates it when missing."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)

    # ------------------------------------------------------------------ folder
    @classmethod
    def open(cls, folder: str | os.PathLike, *, create: bool = True) -> "Project":
        folder = check_project_folder(folder)
        meta = folder / "project.json"
        if meta.exists():
            from sinref_app.io.bop import load_json

            d = load_json(meta)
            if not isinstance(d, dict) or d.get("schema") != SCHEMA:
                raise CorruptFileError(f"{meta} is not a SinRef project file (schema {SCHEMA!r})")
            if d.get("version") != VERSION:
                raise CorruptFileError(f"{meta} has project version {d.get('version')!r}; this build reads {VERSION}")
        elif not create:
            raise MissingFileError(f"no SinRef project in {folder} (project.json missing)")
        elif folder.exists() and any(p.name != "project.json" for p in folder.iterdir()):
            raise InputError(f"{folder} is not empty and not a SinRef project; choose an empty or new folder")
        else:
            try:
                folder.mkdir(parents=True, exist_ok=True)
                atomic_write_json(meta, {"schema": SCHEMA, "version": VERSION, "name": folder.name,
                                         "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
            except OSError as e:  # permissions, a read-only disk: say so, not a raw errno
                raise OutputNotWritableError(f"project {folder}: cannot create it ({e.strerror or e})") from e
        p = cls(folder)
        try:
            p.references_dir.mkdir(exist_ok=True)
            p.calibrations_dir.mkdir(exist_ok=True)
        except OSError as e:
            raise OutputNotWritableError(f"project {folder}: cannot write in it ({e.strerror or e})") from e
        return p

    @property
    def references_dir(self) -> Path:
        return self.folder / "references"

    @property
    def calibrations_dir(self) -> Path:
        return self.folder / "calibrations"

    # ------------------------------------------------------------------ objects
    def object_names(self) -> list[str]:
        """Names of the complete reference records (a folder with a record.json), sorted."""
        if not self.references_dir.is_dir():
            return []
        return sorted(p.name for p in self.references_dir.iterdir()
                      if p.is_dir() and not p.name.startswith(".") and not p.name.endswith(".bak")
                      and (p / "record.json").is_file())  # hidden: a save's new version not yet swapped in

    def objects(self) -> list[ObjectEntry]:
        from sinref_app.io.bop import load_json

        out = []
        for name in self.object_names():
            folder = self.references_dir / name
            try:
                meta = load_json(folder / "record.json")
                bx, by, bz = (float(v) for v in meta.get("box_size_m", (0, 0, 0)))
                box = (bx, by, bz)
                created = str(meta.get("created", ""))
            except (CorruptFileError, TypeError, ValueError):
                box, created = (0.0, 0.0, 0.0), "unreadable record.json"
            thumb = folder / "thumb.png"
            out.append(ObjectEntry(name, folder, created, box, thumb if thumb.is_file() else None))
        return out

    def load_object(self, name: str):
        from sinref_app.io.reference import load_reference

        return load_reference(self.references_dir / check_object_name(name))

    def load_references(self) -> dict:
        """Every onboarded object's :class:`~sinref_app.io.reference.ReferenceRecord`, by name."""
        return {n: self.load_object(n) for n in self.object_names()}

    def add_object(self, record, *, replace: bool = False) -> Path:
        """Save a reference record (and its thumbnail) as ``references/<record.name>``.

        An existing object of that name is refused unless ``replace`` (re-annotation), in which
        case its earlier version is kept as a ``.bak`` folder.
        """
        from sinref_app.io.reference import save_reference

        name = check_object_name(record.name)
        folder = self.references_dir / name
        if (folder / "record.json").exists() and not replace:
            raise InputError(f"an object named {name!r} exists already; rename or delete it first")
        save_reference(record, folder, keep_previous=True)
        atomic_write_image(folder / "thumb.png", make_thumbnail(record.rgb, record.mask))
        return folder

    def write_thumbnail(self, name: str) -> Path:
        """(Re)write ``references/<name>/thumb.png`` from the stored record (after a flow saved it)."""
        rec = self.load_object(name)
        return atomic_write_image(self.references_dir / name / "thumb.png", make_thumbnail(rec.rgb, rec.mask))

    def import_object(self, source: str | os.PathLike, name: str | None = None) -> Path:
        """Import a reference record folder made elsewhere (validated on the way in)."""
        from sinref_app.io.reference import load_reference

        rec = load_reference(source)
        if name is not None:
            rec.name = name
        return self.add_object(rec)

    def rename_object(self, old: str, new: str) -> Path:
        """Rename an object: its record is re-written under the new name, the old folder goes to trash."""
        check_object_name(new)
        if new in self.object_names():
            raise InputError(f"an object named {new!r} exists already")
        rec = self.load_object(old)
        rec.name = new
        folder = self.add_object(rec)
        self.delete_object(old)
        return folder

    def delete_object(self, name: str) -> Path:
        """Move the object's folder into ``trash/`` (nothing is erased); returns where it went."""
        src = self.references_dir / check_object_name(name)
        if not src.is_dir():
            raise MissingFileError(f"no object named {name!r} in {self.folder}")
        dest = self.folder / "trash" / f"{name}.{time.strftime('%Y%m%dT%H%M%S')}"
        n = 1
        while dest.exists():
            dest = dest.with_name(f"{name}.{time.strftime('%Y%m%dT%H%M%S')}.{n}")
            n += 1
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(src), str(dest))
        return dest

    # ------------------------------------------------------------------ calibrations
    def calibration_path(self, kind: str) -> Path:
        if kind not in CALIBRATION_KINDS:
            raise ValueError(f"kind must be one of {CALIBRATION_KINDS}, got {kind!r}")
        return self.calibrations_dir / f"{kind}.json"

    def save_calibration(self, kind: str, record: dict) -> Path:
        """Store an accepted calibration record (atomic; the earlier one kept as ``.bak``)."""
        from sinref_app.calibration.store import save_calibration

        if record.get("kind") != kind:
            raise InputError(f"record kind {record.get('kind')!r} is not {kind!r}")
        return save_calibration(self.calibration_path(kind), record)[0]

    def load_calibration(self, kind: str) -> dict | None:
        """The stored record of ``kind``, or ``None`` when there is none yet."""
        from sinref_app.calibration.store import load_calibration

        p = self.calibration_path(kind)
        return load_calibration(p, kind) if p.exists() else None

    def T_cam2flange(self) -> np.ndarray | None:
        """The accepted eye-in-hand mount, or ``None``."""
        rec = self.load_calibration("hand_eye")
        if rec is None or rec["result"].get("setup") != "eye-in-hand":
            return None
        return np.asarray(rec["result"]["T_cam2flange"], float)


__all__ = ["Project", "ObjectEntry", "check_object_name", "make_thumbnail", "CALIBRATION_KINDS"]
