"""BOP results CSV: ``scene_id,im_id,obj_id,score,R,t,time``.

``R`` is the row-major 3x3 rotation of T_obj2cam as 9 space-separated numbers, ``t`` the
translation in **millimetres** (3 numbers), ``time`` seconds per image (-1 if unknown). This
module's API uses metres; conversion happens here only.
"""

from __future__ import annotations

import csv
import io
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sinref_app.errors import DatasetError, MissingFileError
from sinref_app.geometry.transforms import make_T, orthonormalize
from sinref_app.io.atomic import atomic_write_bytes

HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass(frozen=True)
class PoseResult:
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    T_obj2cam: np.ndarray
    time_s: float = -1.0


def write_results(path: str | os.PathLike, results: list[PoseResult]) -> Path:
    """Write results atomically in BOP CSV format."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(HEADER)
    for r in results:
        T = np.asarray(r.T_obj2cam, dtype=np.float64)
        w.writerow([
            r.scene_id, r.im_id, r.obj_id, f"{r.score:.6f}",
            " ".join(f"{x:.9g}" for x in T[:3, :3].ravel()),
            " ".join(f"{x:.6f}" for x in T[:3, 3] * 1000.0),
            f"{r.time_s:.6f}",
        ])
    return atomic_write_bytes(path, buf.getvalue().encode("utf-8"))


def read_results(path: str | os.PathLike) -> list[PoseResult]:
    """Read a BOP results CSV (metres in the returned poses)."""
    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"results file not found: {path}")
    out: list[PoseResult] = []
    try:
        with open(path, newline="", encoding="utf-8") as f:
            return _read_rows(path, csv.DictReader(f), out)
    except UnicodeDecodeError as e:
        raise DatasetError(f"{path}: not a UTF-8 text file ({e})") from e
    except csv.Error as e:
        raise DatasetError(f"{path}: malformed CSV ({e})") from e


def _read_rows(path: Path, reader, out: list[PoseResult]) -> list[PoseResult]:
    """The rows of an open results CSV, each checked (finite numbers, a rotation, ids >= 0)."""
    if reader.fieldnames is None or any(h not in reader.fieldnames for h in HEADER):
        raise DatasetError(f"{path}: header must be {','.join(HEADER)}, got {reader.fieldnames}")
    for line_no, row in enumerate(reader, start=2):
        try:
            R = np.array([float(x) for x in row["R"].split()], dtype=np.float64)
            t = np.array([float(x) for x in row["t"].split()], dtype=np.float64)
            if R.size != 9 or t.size != 3:
                raise ValueError(f"R needs 9 numbers and t 3, got {R.size} and {t.size}")
            nums = (float(row["score"]), float(row["time"]))
            if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t)) and all(np.isfinite(nums))):
                raise ValueError("non-finite number (nan / inf)")
            R = R.reshape(3, 3)
            if np.any(np.abs(R) > 1.01) or not np.allclose(R.T @ R, np.eye(3), atol=1e-2) or np.linalg.det(R) <= 0:
                raise ValueError(f"R is not a rotation matrix: {R.ravel().tolist()}")
            ids = tuple(int(row[k]) for k in ("scene_id", "im_id", "obj_id"))
            if min(ids) < 0:
                raise ValueError(f"negative id in {ids}")
            out.append(PoseResult(*ids, nums[0], make_T(orthonormalize(R), t / 1000.0), nums[1]))
        except (ValueError, TypeError, AttributeError) as e:
            raise DatasetError(f"{path}:{line_no}: malformed row: {e}") from e
    return out
