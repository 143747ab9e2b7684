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
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or any(h not in reader.fieldnames for h in HEADER):
            raise DatasetError(f"{path}: header must be {','.join(HEADER)}, got {reader.fieldnames}")
        for line_no, row in enumerate(reader, start=2):
            try:
                R = np.array([float(x) for x in row["R"].split()], dtype=np.float64)
                t = np.array([float(x) for x in row["t"].split()], dtype=np.float64)
                if R.size != 9 or t.size != 3:
                    raise ValueError(f"R needs 9 numbers and t 3, got {R.size} and {t.size}")
                out.append(PoseResult(
                    int(row["scene_id"]), int(row["im_id"]), int(row["obj_id"]), float(row["score"]),
                    make_T(orthonormalize(R.reshape(3, 3)), t / 1000.0), float(row["time"]),
                ))
            except (ValueError, TypeError, AttributeError) as e:
                raise DatasetError(f"{path}:{line_no}: malformed row: {e}") from e
    return out
