"""The true box of a simulated object (for the simulated operator and the scoring only).

Ground truth never enters a product flow: this module is used by :mod:`.sim_operator`, the
benchmark's scoring and the tests. The true box is the object's tight box in the ``up`` frame:
the yaw whose footprint (of the object's convex hull) has the smallest area, the hull's extents
along it. Errors are frame-independent: box centre distance, side-length differences, yaw.

Yaw ambiguity: a box is the same box turned by 90 degrees with x/y sizes swapped, so the truth is
matched to the annotation's yaw modulo 90 degrees. For an object whose tight footprint hardly
changes with yaw (a can), every yaw whose extents stay within :data:`YAW_EQUIV_M` of the tight
ones is as true as the tightest: the yaw error is the distance to that set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.annotation.box import T_UP2BOARD, Box, Rz, wrap_angle
from sinref_app.geometry.transforms import apply_T, invert_T

YAW_GRID = np.radians(np.arange(-45.0, 45.0, 0.25))
#: yaws whose footprint extents differ from the tightest by less than this are equivalent
YAW_EQUIV_M = 0.001

#: the tolerance of the issue: 5 mm in box position and size, 2 degrees in yaw
TOL_POS_M = 0.005
TOL_SIZE_M = 0.005
TOL_YAW_DEG = 2.0


@dataclass(frozen=True)
class TrueBox:
    box: Box  # yaw in [-45, 45) deg
    equivalent_yaws: np.ndarray  # radians, in [-45, 45) deg


def true_box(hull_vertices_obj: np.ndarray, T_obj2world: np.ndarray, T_board2world: np.ndarray) -> TrueBox:
    """The tight box (see module docstring) of model-frame hull vertices posed at ``T_obj2world``."""
    T_obj2up = T_UP2BOARD @ invert_T(T_board2world) @ np.asarray(T_obj2world, float)
    V = apply_T(T_obj2up, hull_vertices_obj)
    exts, mids = [], []
    for psi in YAW_GRID:
        Q = V[:, :2] @ Rz(psi)[:2, :2]
        lo, hi = Q.min(axis=0), Q.max(axis=0)
        exts.append(hi - lo)
        mids.append((lo + hi) / 2)
    exts = np.array(exts)
    k = int(np.argmin(exts[:, 0] * exts[:, 1]))
    psi = YAW_GRID[k]
    c_xy = Rz(psi)[:2, :2] @ mids[k]
    z0, z1 = V[:, 2].min(), V[:, 2].max()
    box = Box((c_xy[0], c_xy[1], (z0 + z1) / 2), (exts[k, 0], exts[k, 1], z1 - z0), float(psi))
    # equivalent yaws: extents within YAW_EQUIV_M of the tightest, in either x/y order
    d_same = np.abs(exts - exts[k]).max(axis=1)
    d_swap = np.abs(exts[:, ::-1] - exts[k]).max(axis=1)
    eq = YAW_GRID[np.minimum(d_same, d_swap) < YAW_EQUIV_M]
    return TrueBox(box, eq)


@dataclass(frozen=True)
class BoxError:
    """Errors of an annotated box against the truth: centre distance (m), largest side-length
    difference (m), yaw (deg, modulo the box's symmetry)."""

    pos_m: float
    size_m: float
    yaw_deg: float

    def within(self, pos_m: float = TOL_POS_M, size_m: float = TOL_SIZE_M, yaw_deg: float = TOL_YAW_DEG) -> bool:
        return self.pos_m <= pos_m and self.size_m <= size_m and self.yaw_deg <= yaw_deg

    def to_dict(self) -> dict:
        return {"pos_mm": self.pos_m * 1000, "size_mm": self.size_m * 1000, "yaw_deg": self.yaw_deg}


def matched_truth(truth: TrueBox, yaw: float) -> tuple[Box, float]:
    """The truth box expressed at the quarter turn nearest ``yaw`` (x/y sizes swapped on odd turns),
    and the yaw error (rad) to the nearest equivalent yaw."""
    t = truth.box
    k = int(np.round(wrap_angle(yaw - t.yaw_rad) / (np.pi / 2)))
    size = t.size if k % 2 == 0 else t.size[[1, 0, 2]]
    ref = Box(t.centre_m, tuple(size), wrap_angle(t.yaw_rad + k * np.pi / 2))
    eq = truth.equivalent_yaws if len(truth.equivalent_yaws) else np.array([t.yaw_rad])
    d = np.abs([wrap_angle(yaw - (e + k2 * np.pi / 2)) for e in eq for k2 in (k - 1, k, k + 1)])
    return ref, float(d.min())


def box_error(box: Box, truth: TrueBox) -> BoxError:
    ref, dyaw = matched_truth(truth, box.yaw_rad)
    return BoxError(float(np.linalg.norm(box.centre - ref.centre)), float(np.abs(box.size - ref.size).max()),
                    float(np.degrees(dyaw)))
