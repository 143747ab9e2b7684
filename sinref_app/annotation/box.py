"""The annotation box and the frames it lives in (see :mod:`sinref_app.annotation`).

A box is ``centre_m`` (x, y, z in the ``up`` frame, metres), ``size_m`` (full side lengths along
the object's x, y, z, metres) and ``yaw_rad`` (rotation of the object frame about the up-frame z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.transforms import make_T

#: board frame -> up frame is a half turn about x (x kept, y and z flipped); its own inverse
T_UP2BOARD = np.diag([1.0, -1.0, -1.0, 1.0])
T_UP2BOARD.setflags(write=False)


def Rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap_angle(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return float((a + np.pi) % (2 * np.pi) - np.pi)


@dataclass(frozen=True)
class Box:
    """An oriented box standing on the board: centre in the up frame, full sizes, yaw about up-z."""

    centre_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre_m", tuple(float(v) for v in self.centre_m))
        object.__setattr__(self, "size_m", tuple(float(v) for v in self.size_m))
        object.__setattr__(self, "yaw_rad", float(self.yaw_rad))

    @property
    def centre(self) -> np.ndarray:
        return np.array(self.centre_m)

    @property
    def size(self) -> np.ndarray:
        return np.array(self.size_m)

    def T_obj2up(self) -> np.ndarray:
        return make_T(Rz(self.yaw_rad), self.centre_m)

    def T_obj2board(self) -> np.ndarray:
        return T_UP2BOARD @ self.T_obj2up()

    def T_obj2cam(self, T_board2cam: np.ndarray) -> np.ndarray:
        return np.asarray(T_board2cam, float) @ self.T_obj2board()

    def corners_obj(self) -> np.ndarray:
        """(8, 3) corners in the object frame; index bits (x, y, z) = (k & 1, k & 2, k & 4)."""
        h = self.size / 2
        return np.array([[(-1) ** (1 - (k & 1)) * h[0], (-1) ** (1 - ((k >> 1) & 1)) * h[1],
                          (-1) ** (1 - ((k >> 2) & 1)) * h[2]] for k in range(8)])

    def to_dict(self) -> dict:
        return {"centre_m": list(self.centre_m), "size_m": list(self.size_m), "yaw_rad": self.yaw_rad}

    @classmethod
    def from_dict(cls, d: dict) -> "Box":
        return cls(tuple(d["centre_m"]), tuple(d["size_m"]), float(d.get("yaw_rad", 0.0)))


#: the 12 edges of a box as corner-index pairs (see :meth:`Box.corners_obj`)
BOX_EDGES = ((0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7))


def points_in_box(points_up: np.ndarray, box: Box, margin_m: float = 0.0) -> np.ndarray:
    """Boolean (N,) of up-frame points inside ``box`` grown by ``margin_m`` on every side."""
    P = (np.asarray(points_up, float) - box.centre) @ Rz(box.yaw_rad)  # into the object frame
    return np.all(np.abs(P) <= box.size / 2 + margin_m, axis=1)
