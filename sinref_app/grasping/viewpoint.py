"""Active viewpoint matching: where the wrist camera should look from to see an object as its
reference did.

The single reference shows the object from one side. A query taken far from that side shows
surfaces the reference never saw, and the estimate is a guess there (the paper names the
viewpoint gap as its main failure mode). The camera is on the wrist, so the robot can look again:

- the **viewing direction** of a camera in an object's frame is the unit vector from the object's
  box centre to the camera centre, expressed in the object frame (``viewing_direction_obj``);
- the **viewpoint gap** between the reference and a query is the angle between their two viewing
  directions (``viewpoint_gap_deg``, degrees; 0 = the query sees the object as the reference did);
- the **matching camera pose** reproduces the reference's ``T_obj2cam`` for an object estimated at
  ``T_obj2base``: ``T_cam2base = T_obj2base · inv(T_obj2cam_ref)`` (``matching_camera_pose``);
- when that pose is out of the arm's reach or too close to the scene, **the nearest acceptable
  pose on the viewing sphere** (same distance from the box centre, each candidate looking at the
  object as the reference's camera did, rotated about the box centre by growing angles, then about
  its own optical axis) is taken (``viewing_sphere_poses``, ``nearest_acceptable_view``).

Frames: ``T_a2b`` maps points of frame a into frame b; metres; the camera frame is OpenCV's
(z forward, x right, y down). Pure numpy, no devices.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from sinref_app.geometry.transforms import invert_T, make_T, rotvec_to_R

#: rings of the viewing sphere searched around the exact matching pose (degrees from it): the
#: whole sphere, nearest first (a reference taught from a side that now faces the table is seen
#: best from the nearest side the arm can look from)
SPHERE_RINGS_DEG: tuple[float, ...] = tuple(float(a) for a in range(0, 181, 10))
#: directions sampled per ring (the first ring, 0 degrees, is the exact direction only)
SPHERE_PER_RING = 8
#: rolls of the camera about its optical axis tried at every direction (degrees; smallest first)
SPHERE_ROLLS_DEG: tuple[float, ...] = (0.0, 45.0, -45.0, 90.0, -90.0, 180.0)


def _centre_cam(T_obj2cam: np.ndarray, box_center_obj) -> np.ndarray:
    return np.asarray(T_obj2cam, float)[:3, :3] @ np.asarray(box_center_obj, float) + np.asarray(T_obj2cam, float)[:3, 3]


def viewing_direction_obj(T_obj2cam, box_center_obj=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Unit vector from the object's box centre to the camera centre, in the object frame."""
    T = np.asarray(T_obj2cam, float)
    cam_in_obj = invert_T(T)[:3, 3]
    d = cam_in_obj - np.asarray(box_center_obj, float)
    n = float(np.linalg.norm(d))
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError("the camera centre coincides with the object's box centre")
    return d / n


def viewpoint_gap_deg(T_obj2cam_ref, T_obj2cam_query, box_center_obj=(0.0, 0.0, 0.0)) -> float:
    """Angle (degrees, 0-180) between the reference's and the query's viewing directions in the
    object frame."""
    a = viewing_direction_obj(T_obj2cam_ref, box_center_obj)
    b = viewing_direction_obj(T_obj2cam_query, box_center_obj)
    return float(np.degrees(np.arccos(np.clip(float(a @ b), -1.0, 1.0))))


def matching_camera_pose(T_obj2base, T_obj2cam_ref) -> np.ndarray:
    """``T_cam2base`` of the camera that sees the object (estimated at ``T_obj2base``) exactly as the
    reference's camera saw it: ``T_obj2base · inv(T_obj2cam_ref)``."""
    return np.asarray(T_obj2base, float) @ invert_T(np.asarray(T_obj2cam_ref, float))


def _rotate_about(T_cam2base: np.ndarray, R: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """The camera pose rotated by ``R`` about the point ``centre`` (base frame)."""
    return make_T(R @ T_cam2base[:3, :3], centre + R @ (T_cam2base[:3, 3] - centre))


def _perpendicular_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(d, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(d, u)


@dataclass(frozen=True)
class SphereView:
    """One candidate camera pose on the viewing sphere. ``off_deg``: angle of its viewing direction
    from the exact matching one; ``roll_deg``: its turn about its own optical axis."""

    T_cam2base: np.ndarray
    off_deg: float
    roll_deg: float


def viewing_sphere_poses(T_obj2base, T_obj2cam_ref, box_center_obj=(0.0, 0.0, 0.0), *,
                         rings_deg: Sequence[float] = SPHERE_RINGS_DEG, per_ring: int = SPHERE_PER_RING,
                         rolls_deg: Sequence[float] = SPHERE_ROLLS_DEG) -> list[SphereView]:
    """Candidate camera poses (base frame), nearest to the exact matching pose first: for each ring
    angle, ``per_ring`` directions around the exact viewing direction (the camera rotated about the
    object's box centre, so it keeps looking at the object as the reference did), each with every
    roll about the camera's optical axis through the box centre."""
    T_exact = matching_camera_pose(T_obj2base, T_obj2cam_ref)
    T_o = np.asarray(T_obj2base, float)
    centre = T_o[:3, :3] @ np.asarray(box_center_obj, float) + T_o[:3, 3]
    d0 = T_exact[:3, 3] - centre
    dist = float(np.linalg.norm(d0))
    if dist < 1e-6:
        raise ValueError("the reference's camera is at the object's box centre")
    d0 = d0 / dist
    u, w = _perpendicular_basis(d0)
    out: list[SphereView] = []
    for ring in rings_deg:
        n_dirs = 1 if ring == 0 else max(1, int(per_ring))
        for k in range(n_dirs):
            phi = 2.0 * np.pi * k / n_dirs
            axis = np.cos(phi) * u + np.sin(phi) * w
            T_dir = _rotate_about(T_exact, rotvec_to_R(axis * np.radians(ring)), centre) if ring else T_exact
            view_axis = (T_dir[:3, 3] - centre) / dist  # from the centre to the camera
            for roll in rolls_deg:
                T = _rotate_about(T_dir, rotvec_to_R(view_axis * np.radians(roll)), centre) if roll else T_dir
                out.append(SphereView(T, float(ring), float(roll)))
    return out


def nearest_acceptable_view(candidates: Iterable[SphereView], acceptable: Callable[[np.ndarray], bool],
                            max_checks: int | None = None, *, prefilter: Callable[[np.ndarray], bool] | None = None
                            ) -> SphereView | None:
    """The first candidate (they come nearest first) whose ``T_cam2base`` passes ``prefilter`` (a
    cheap check, e.g. clearance; not counted) and is ``acceptable`` (the caller's costly check, e.g.
    the arm's IK); None when none is, or after ``max_checks`` costly checks."""
    checks = 0
    for c in candidates:
        if prefilter is not None and not prefilter(c.T_cam2base):
            continue
        if max_checks is not None and checks >= max_checks:
            break
        checks += 1
        if acceptable(c.T_cam2base):
            return c
    return None


def camera_clearance_ok(T_cam2base, scene_points_base: np.ndarray | None, *, table_z: float = 0.0,
                        min_height_m: float = 0.12, min_clearance_m: float = 0.08,
                        extra_points: Sequence[np.ndarray] = ()) -> bool:
    """Whether a camera pose keeps clear of the cell: the camera centre (and ``extra_points``, e.g.
    the flange and wrist, base frame) at least ``min_height_m`` above the table and
    ``min_clearance_m`` from every scene point, and the optical axis pointing down at least a little
    (a camera looking up at the object from below the table is no view)."""
    T = np.asarray(T_cam2base, float)
    pts = [T[:3, 3]] + [np.asarray(p, float) for p in extra_points]
    if any(p[2] < table_z + min_height_m for p in pts):
        return False
    if T[2, 2] > -0.05:  # the optical axis (camera z) in the base frame: must look downwards
        return False
    if scene_points_base is not None and len(scene_points_base):
        S = np.asarray(scene_points_base, float)
        for p in pts:
            if float(np.min(np.linalg.norm(S - p, axis=1))) < min_clearance_m:
                return False
    return True


__all__ = ["SPHERE_RINGS_DEG", "SphereView", "camera_clearance_ok", "matching_camera_pose",
           "nearest_acceptable_view", "viewing_direction_obj", "viewing_sphere_poses", "viewpoint_gap_deg"]
