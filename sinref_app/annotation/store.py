"""Saving annotations: the reference record + ``annotation.json``, the autosave, multi-view objects.

Layout of an annotated object (``OUT`` = the folder given to the annotator)::

    OUT/                     a reference record (sinref_app.io.reference), view 0, object frame
                             origin = box centre; readable by load_reference(OUT)
    OUT/annotation.json      the annotation's history: board pose, plane, proposal, every nudge
    OUT/views/<k>/           further views (k = 1, 2, ...) in the SAME object frame, each a
                             reference record with its own annotation.json (registration result)
    .OUT.annotation-wip/     beside OUT: the work in progress (frame + state.json), autosaved
                             after every change and removed once the record is saved

A save is :func:`sinref_app.io.reference.save_reference` with the annotation's own files written
into the same new version: a hidden sibling folder swapped in by two renames (the old folder kept as
``OUT.<stamp>.bak``). A crash or ``kill -9`` at any moment leaves the previous complete object or
the new complete one; killed between the two renames, :func:`sinref_app.io.reference.load_reference`
puts the newest complete version back.
"""

from __future__ import annotations

import errno
import json
import logging
import os
import shutil
import uuid
from pathlib import Path

import numpy as np

from sinref_app.annotation.session import AnnotationSession, frame_fingerprint
from sinref_app.errors import (
    AutosaveMismatchError,
    CorruptFileError,
    MissingFileError,
    OutputNotWritableError,
    SinrefError,
)
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.atomic import atomic_write_image, atomic_write_json, backup_name
from sinref_app.io.images import read_depth_raw, read_rgb
from sinref_app.io.reference import DEPTH_SCALE_M, ReferenceRecord, load_reference, save_reference

log = logging.getLogger(__name__)


def prepare_for_estimation(record: ReferenceRecord) -> None:
    """Compute the default (geometric) estimator's reference side now (features, keypoints,
    downsampled cloud, normals: :meth:`GeometricEstimator.prepare_reference`), so the record is
    saved with it (``precomputed.npz``) and the first find after onboarding does not pay for it.
    A cache only: when it cannot be computed the record is saved without it (and prepared on its
    first query)."""
    from sinref_app.estimation.geometric import GeometricEstimator  # heavy: only when a record is saved

    try:
        GeometricEstimator().prepare_reference(record)
    except (SinrefError, ValueError) as e:
        log.warning("reference not prepared for estimation (it will be on first use): %s", e)

WIP_SUFFIX = ".annotation-wip"


def wip_dir(out: str | os.PathLike) -> Path:
    out = Path(out)
    return out.parent / f".{out.name}{WIP_SUFFIX}"


def _writable_error(path: Path, e: OSError) -> OutputNotWritableError:
    why = {errno.EACCES: "permission denied", errno.EROFS: "read-only file system", errno.ENOSPC: "disk full",
           errno.ENOTDIR: "a parent is a file"}.get(e.errno, e.strerror or str(e))
    return OutputNotWritableError(f"cannot write the annotation output {path}: {why}")


def check_writable(out: str | os.PathLike) -> None:
    """Raise :class:`OutputNotWritableError` unless ``out``'s parent can hold new folders."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = out.parent / f".{out.name}.probe-{uuid.uuid4().hex[:8]}"
        probe.mkdir()
        probe.rmdir()
    except OSError as e:
        raise _writable_error(out, e) from e


# -- autosave ----------------------------------------------------------------------------------


class Autosaver:
    """``on_change`` hook of a session: writes ``state.json`` (atomic) after every change."""

    def __init__(self, out: str | os.PathLike) -> None:
        self.out = Path(out)
        self.folder = wip_dir(out)
        self.writes = 0

    def write_frame(self, s: AnnotationSession) -> None:
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_write_image(self.folder / "rgb.png", s.rgb)
            raw = np.clip(np.round(s.depth_m / DEPTH_SCALE_M), 0, 65535).astype(np.uint16)
            atomic_write_image(self.folder / "depth.png", raw)
            atomic_write_json(self.folder / "frame.json", {
                "name": s.name, "board": s.board.to_dict(), "intrinsics": s.intrinsics.to_dict(),
                "depth_scale_m": DEPTH_SCALE_M, "fingerprint": s.fingerprint})
        except OSError as e:
            raise _writable_error(self.folder, e) from e
        self(s)

    def __call__(self, s: AnnotationSession) -> None:
        try:
            atomic_write_json(self.folder / "state.json", s.history())
        except OSError as e:
            raise _writable_error(self.folder, e) from e
        self.writes += 1


def read_autosave(out: str | os.PathLike) -> dict | None:
    """The autosaved state next to ``out`` (``frame.json`` merged under "frame"), or None."""
    f = wip_dir(out)
    if not (f / "state.json").is_file() or not (f / "frame.json").is_file():
        return None
    try:
        state = json.loads((f / "state.json").read_text())
        state["frame"] = json.loads((f / "frame.json").read_text())
    except (OSError, ValueError) as e:
        raise CorruptFileError(f"the autosave {f} is unreadable ({e}); move it away to start afresh") from e
    return state


def discard_autosave(out: str | os.PathLike) -> Path | None:
    """Move the autosave aside (kept as a ``.bak`` folder, never deleted); returns where it went."""
    f = wip_dir(out)
    if not f.exists():
        return None
    dest = backup_name(f)
    os.rename(f, dest)
    return dest


def open_session(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, board, *, name: str,
                 out: str | os.PathLike, dist: tuple[float, ...] = ()) -> tuple[AnnotationSession, bool]:
    """Start (or reopen) the annotation of a frame with autosave next to ``out``.

    Returns ``(session, resumed)``. An autosave of THIS frame is reopened with its nudges; one of
    another frame is refused (and kept).

    Raises
    ------
    AutosaveMismatchError, OutputNotWritableError, and the errors of :meth:`AnnotationSession.start`.
    """
    check_writable(out)
    state = read_autosave(out)
    fp = frame_fingerprint(rgb, depth_m)
    if state is not None and state.get("fingerprint") != fp:
        raise AutosaveMismatchError(
            f"{wip_dir(out)} holds an unfinished annotation of another frame ({state.get('presses', '?')} key presses);"
            " resume it (sinref annotate --resume) or set it aside (--discard-autosave); it is kept")
    s = AnnotationSession.start(rgb, depth_m, intrinsics, board, name=name, dist=dist)
    saver = Autosaver(out)
    resumed = False
    if state is not None:
        s.restore_history(state)
        resumed = True
        saver(s)
    else:
        saver.write_frame(s)
    s.on_change.append(saver)
    return s, resumed


def resume_session(out: str | os.PathLike, board=None) -> AnnotationSession:
    """Reopen the autosaved annotation next to ``out`` on its own stored frame.

    Raises
    ------
    MissingFileError
        no autosave there.
    """
    from sinref_app.calibration.boards import board_from_dict

    state = read_autosave(out)
    if state is None:
        raise MissingFileError(f"no unfinished annotation to resume next to {out} (looked in {wip_dir(out)})")
    f = wip_dir(out)
    fr = state["frame"]
    rgb = read_rgb(f / "rgb.png")
    depth = read_depth_raw(f / "depth.png").astype(np.float64) * float(fr["depth_scale_m"])
    spec = board if board is not None else board_from_dict(fr["board"], str(f / "frame.json"))
    s, _ = open_session(rgb, depth, CameraIntrinsics.from_dict(fr["intrinsics"]), spec, name=str(fr["name"]), out=out)
    return s


# -- saving --------------------------------------------------------------------------------------


def _annotation_files(history: dict, views_from: Path | None = None):
    """The ``extra`` writer of :func:`save_reference`: ``annotation.json`` (and an object's
    ``views/`` carried over from its previous version)."""

    def write(folder: Path) -> None:
        atomic_write_json(folder / "annotation.json", history)
        if views_from is not None and views_from.is_dir():
            shutil.copytree(views_from, folder / "views")

    return write


def save_annotation(session: AnnotationSession, out: str | os.PathLike, *, extra: dict | None = None,
                    keep_views: bool = True) -> Path:
    """Save the session's record and history as ``out`` (see the module docstring); removes the
    autosave. Earlier versions are kept as ``.bak``; ``views/`` of an existing object are carried over.

    Raises
    ------
    InvalidMaskError, OutputNotWritableError
    """
    out = Path(out)
    record = session.to_record()
    history = session.history()
    if extra:
        history.update(extra)
    check_writable(out)
    prepare_for_estimation(record)
    try:
        save_reference(record, out, extra=_annotation_files(history, out / "views" if keep_views else None))
    except OSError as e:
        raise _writable_error(out, e) from e
    wip = wip_dir(out)
    if wip.exists():
        shutil.rmtree(wip, ignore_errors=True)
    for hook in list(session.on_change):
        if isinstance(hook, Autosaver):
            session.on_change.remove(hook)
    return out


def save_view(record: ReferenceRecord, history: dict, object_dir: str | os.PathLike) -> Path:
    """Store a further view of an object as ``object_dir/views/<k>/`` (next free k >= 1)."""
    object_dir = Path(object_dir)
    if not (object_dir / "record.json").is_file():
        raise MissingFileError(f"{object_dir} is not an annotated object (no record.json); annotate its first view first")
    views = object_dir / "views"
    k = 1 + max([int(p.name) for p in views.glob("*") if p.name.isdigit()] or [0])
    dest = views / str(k)
    check_writable(dest)
    try:
        save_reference(record, dest, extra=_annotation_files(history))
    except OSError as e:
        raise _writable_error(dest, e) from e
    return dest


def load_object_views(object_dir: str | os.PathLike) -> list[ReferenceRecord]:
    """Every reference view of an annotated object, view 0 first, then ``views/1``, ``views/2``...
    (all in one object frame; what :func:`sinref_app.estimation.multi_reference.estimate_with_references` takes)."""
    object_dir = Path(object_dir)
    recs = [load_reference(object_dir)]
    views = object_dir / "views"
    if views.is_dir():
        for p in sorted((p for p in views.iterdir() if p.name.isdigit() and p.is_dir()), key=lambda p: int(p.name)):
            recs.append(load_reference(p))
    return recs
