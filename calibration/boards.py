"""ChArUco board definitions (no OpenCV here): load, validate and describe boards.

Convention
----------
Board frame = current OpenCV (>= 4.7) ChArUco frame: origin at the top-left *outer* corner of the
chessboard as printed, x to the right along the ``squares_x`` squares, y down along the
``squares_y`` squares, z into the board. Lengths are metres. Boards made with the old contrib API
(< 4.6, e.g. ROS-Industrial's ``industrial_calibration``) use another frame: origin at the
bottom-left outer corner, y up, z out of the board; :func:`T_board2legacy` converts.

Definitions live as JSON in ``sinref_app/assets/boards/``::

    {"schema": "sinref.charuco_board", "version": 1, "name": "...",
     "squares_x": 5, "squares_y": 7, "square_length_m": 0.04, "marker_length_m": 0.02,
     "dictionary": "DICT_6X6_250", "legacy_pattern": false, "description": "..."}
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from sinref_app.assets import asset_path
from sinref_app.calibration.errors import BoardDefinitionError
from sinref_app.errors import CorruptFileError
from sinref_app.io.bop import load_json

BOARD_SCHEMA = "sinref.charuco_board"
BOARD_VERSION = 1

#: number of markers in each predefined ArUco dictionary, by name (OpenCV's ``DICT_*`` names)
DICTIONARY_SIZES = {
    f"DICT_{bits}X{bits}_{n}": n for bits in (4, 5, 6, 7) for n in (50, 100, 250, 1000)
}
DICTIONARY_SIZES.update({"DICT_ARUCO_ORIGINAL": 1024, "DICT_APRILTAG_16h5": 30, "DICT_APRILTAG_25h9": 35,
                         "DICT_APRILTAG_36h10": 2320, "DICT_APRILTAG_36h11": 587})


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board: ``squares_x`` x ``squares_y`` squares, lengths in metres."""

    name: str
    squares_x: int
    squares_y: int
    square_length_m: float
    marker_length_m: float
    dictionary: str
    legacy_pattern: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        if self.squares_x < 2 or self.squares_y < 2:
            raise BoardDefinitionError(
                f"board {self.name!r}: needs at least 2x2 squares, got {self.squares_x}x{self.squares_y}")
        if not (np.isfinite(self.square_length_m) and self.square_length_m > 0):
            raise BoardDefinitionError(f"board {self.name!r}: square_length_m must be > 0, got {self.square_length_m}")
        if not (np.isfinite(self.marker_length_m) and 0 < self.marker_length_m < self.square_length_m):
            raise BoardDefinitionError(
                f"board {self.name!r}: marker_length_m must be between 0 and square_length_m"
                f" ({self.square_length_m}), got {self.marker_length_m}")
        if self.square_length_m > 1.0:
            raise BoardDefinitionError(
                f"board {self.name!r}: square_length_m={self.square_length_m} m is implausible (millimetres given as metres?)")
        if self.dictionary not in DICTIONARY_SIZES:
            raise BoardDefinitionError(f"board {self.name!r}: unknown ArUco dictionary {self.dictionary!r}")
        if self.n_markers > DICTIONARY_SIZES[self.dictionary]:
            raise BoardDefinitionError(
                f"board {self.name!r}: needs {self.n_markers} markers but {self.dictionary} has only"
                f" {DICTIONARY_SIZES[self.dictionary]}")

    @property
    def n_markers(self) -> int:
        """Markers on the board (the white squares)."""
        return (self.squares_x * self.squares_y) // 2

    @property
    def n_corners(self) -> int:
        """Inner chessboard (ChArUco) corners."""
        return (self.squares_x - 1) * (self.squares_y - 1)

    @property
    def size_m(self) -> tuple[float, float]:
        """Chessboard width and height in metres (without the white margin)."""
        return self.squares_x * self.square_length_m, self.squares_y * self.square_length_m

    def corner_points(self) -> NDArray[np.float64]:
        """(n_corners, 3) ChArUco corner positions in the board frame, metres, in OpenCV id order.

        Id ``k`` is row ``k // (squares_x - 1)``, column ``k % (squares_x - 1)``; corner (0, 0) is one
        square in from the origin.
        """
        nx, ny = self.squares_x - 1, self.squares_y - 1
        ij = np.stack(np.meshgrid(np.arange(nx), np.arange(ny)), axis=-1).reshape(-1, 2)
        pts = np.zeros((nx * ny, 3))
        pts[:, :2] = (ij + 1) * self.square_length_m
        return pts

    def centre_m(self) -> NDArray[np.float64]:
        """Board centre in the board frame, metres."""
        w, h = self.size_m
        return np.array([w / 2, h / 2, 0.0])

    def to_dict(self) -> dict:
        return {"schema": BOARD_SCHEMA, "version": BOARD_VERSION, **asdict(self)}


def T_board2legacy(spec: BoardSpec) -> NDArray[np.float64]:
    """Transform from the current OpenCV board frame into the pre-4.6 contrib board frame.

    ``p_legacy = diag(1, -1, -1) @ p_current + (0, squares_y * square_length, 0)``. The matrix is
    its own inverse, so it also maps legacy into current points.
    """
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[1, 3] = spec.squares_y * spec.square_length_m
    return T


def board_from_dict(d: dict, source: str = "board definition") -> BoardSpec:
    """Validate and build a :class:`BoardSpec` from a JSON object."""
    if not isinstance(d, dict):
        raise BoardDefinitionError(f"{source}: expected a JSON object")
    if d.get("schema", BOARD_SCHEMA) != BOARD_SCHEMA:
        raise BoardDefinitionError(f"{source}: schema is {d.get('schema')!r}, expected {BOARD_SCHEMA!r}")
    version = d.get("version", BOARD_VERSION)
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise BoardDefinitionError(f"{source}: version must be a positive integer, got {version!r}")
    if version > BOARD_VERSION:
        raise BoardDefinitionError(f"{source}: version {version} is newer than supported ({BOARD_VERSION})")
    missing = [k for k in ("squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary") if k not in d]
    if missing:
        raise BoardDefinitionError(f"{source}: missing field(s) {', '.join(missing)}")
    try:
        return BoardSpec(
            name=str(d.get("name", Path(source).stem)),
            squares_x=int(d["squares_x"]),
            squares_y=int(d["squares_y"]),
            square_length_m=float(d["square_length_m"]),
            marker_length_m=float(d["marker_length_m"]),
            dictionary=str(d["dictionary"]),
            legacy_pattern=bool(d.get("legacy_pattern", False)),
            description=str(d.get("description", "")),
        )
    except (TypeError, ValueError, OverflowError) as e:
        raise BoardDefinitionError(f"{source}: bad value ({e})") from e


def list_boards() -> list[str]:
    """Names of the shipped board definitions."""
    return sorted(p.stem for p in asset_path("boards").glob("*.json"))


def load_board(name_or_path: str | os.PathLike) -> BoardSpec:
    """Load a shipped board by name (``opencv_tutorial_5x7``) or a board JSON file by path.

    A file in the format of ``shared/data/calib/charuco_photos/board.json`` (fields under ``"board"``)
    is accepted too.
    """
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = asset_path("boards", f"{name_or_path}.json")
        if not p.is_file():
            raise BoardDefinitionError(f"unknown board {str(name_or_path)!r}; shipped boards: {', '.join(list_boards())}")
    if not p.is_file():
        raise BoardDefinitionError(f"board definition file not found: {p}")
    try:
        d = load_json(p)
    except CorruptFileError as e:
        raise BoardDefinitionError(f"cannot read board definition: {e}") from e
    if isinstance(d, dict) and "board" in d and isinstance(d["board"], dict) and "squares_x" not in d:
        d = {"name": p.stem, **d["board"]}
        d.pop("schema", None)
        d["legacy_pattern"] = False
    return board_from_dict(d, str(p))
