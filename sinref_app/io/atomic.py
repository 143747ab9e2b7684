"""Atomic, versioned file writes: nothing an operator made is ever half-written or lost.

``atomic_write_bytes`` writes to a temporary file in the same folder, fsyncs it, renames it over
the target (atomic on POSIX) and fsyncs the folder. ``backup_existing`` keeps earlier versions
as ``name.YYYYmmddTHHMMSS[.n].bak`` before a file is replaced.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file + fsync + rename). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    _fsync_dir(path.parent)
    return path


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def to_json_text(obj: Any, indent: int | None = 2) -> str:
    """JSON text with NumPy arrays/scalars converted to lists/numbers."""
    return json.dumps(obj, indent=indent, default=_json_default)


def atomic_write_json(path: str | os.PathLike, obj: Any, indent: int | None = 2) -> Path:
    """Write ``obj`` as JSON atomically (NumPy arrays become lists)."""
    return atomic_write_bytes(path, (to_json_text(obj, indent) + "\n").encode("utf-8"))


def atomic_write_image(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Encode ``image`` with OpenCV by the path's extension and write it atomically.

    3-channel images are taken as RGB (converted to OpenCV's BGR on write); uint16 PNG is kept.
    """
    import cv2

    path = Path(path)
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
    ok, buf = cv2.imencode(path.suffix or ".png", img)
    if not ok:
        raise ValueError(f"OpenCV could not encode an image of shape {img.shape} as {path.suffix}")
    return atomic_write_bytes(path, buf.tobytes())


def backup_name(path: str | os.PathLike) -> Path:
    """A free sibling name ``NAME.YYYYmmddTHHMMSS[.n].bak`` for keeping an earlier version of ``path``."""
    path = Path(path)
    stamp = time.strftime("%Y%m%dT%H%M%S")
    dest = path.with_name(f"{path.name}.{stamp}.bak")
    n = 1
    while dest.exists():
        dest = path.with_name(f"{path.name}.{stamp}.{n}.bak")
        n += 1
    return dest


def backup_existing(path: str | os.PathLike) -> Path | None:
    """Copy an existing file or folder to a timestamped ``.bak`` sibling; return the copy's path."""
    path = Path(path)
    if not path.exists():
        return None
    dest = backup_name(path)
    if path.is_dir():
        shutil.copytree(path, dest)
    else:
        shutil.copy2(path, dest)
    return dest
