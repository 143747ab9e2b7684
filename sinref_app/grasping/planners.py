"""Grasp planners: the paper's strategy and a pose-conditioned planner that scores candidates.

Frames and units: everything in the robot base frame (z up, the table's top at ``table_z``), metres.
A grasp is a TCP pose ``T_tcp2base``: its z axis is the **approach** direction (from the gripper
into the object), ``finger_axis_tcp`` (a unit vector of the TCP frame, perpendicular to z) is the
direction the fingers close along. The object's pose ``T_obj2base`` has its origin wherever the
reference record put it; the annotated box is centred at ``box_center_m`` with sides
``box_size_m`` along the object's x, y, z axes.

Paper strategy (:func:`plan_paper`), rule by rule:

1. objects ordered by the camera depth of their estimated centres (nearest first: :func:`order_by_depth`);
2. grasp point = the estimated box centre;
3. approach direction: from the visible point closest to the camera towards the centre, projected
   onto the object's z axis (so the approach runs along +z or -z of the object);
4. the fingers close along the object's x axis (projected perpendicular to the approach; where the
   box's x side does not fit the stroke the rule cannot hold and y is used, said in the plan; where
   no side across the z approach fits, the approach runs along the y or x axis (the one nearer the
   vertical) instead: a fallback that is not in the paper, said in the plan's notes);
5. the grasp point "raised 2 cm relative to the table": read as at least 2 cm above the table top
   (a centre lower than that is raised to it). The literal reading, the centre plus 2 cm, put the
   fingers above flat parts (a 38 mm tall glue bottle lying down: grasp point at 39 mm, nothing
   caught) in the sim trials; the paper does not say which it meant;
6. when the angle between the approach and the table's inward normal (pointing down into the table)
   is outside [20, 60] degrees, it is set to 30 degrees (turned in the vertical plane through the
   approach; a vertical approach is tilted towards the robot's base side).

Pose planner (:func:`plan_pose`): candidates from the annotated box and the stroke (each box side
that fits the stroke as the closing axis; approach along the other box axes, either sign, plus the
top-down approach), each scored for collision of the finger and palm volumes against the scene's
depth points (the object's own box excluded), the table, and the tilt; the best candidates are
then checked for reachability (the caller's ``reachable(T_tcp2base)``, e.g. the sim arm's IK) in
score order and the first reachable one is returned.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from sinref_app.geometry.transforms import apply_T, make_T

UP = np.array([0.0, 0.0, 1.0])
INWARD = -UP  # the table's inward normal
PAPER_RAISE_M = 0.02
PAPER_TILT_RANGE_DEG = (20.0, 60.0)
PAPER_TILT_CLAMP_DEG = 30.0
PRE_GRASP_M = 0.10  # approach waypoint: this far back along the approach
LIFT_M = 0.15  # retreat: straight up by this much
OWN_POINTS_MARGIN_M = 0.018  # scene points this close to the part's box count as the part
RECENTRE_MAX_M = 0.015  # the grasp moves at most this far to the middle of the part's observed points


@dataclass(frozen=True)
class GripperModel:
    """Parallel gripper geometry in the TCP frame (metres).

    Defaults: the DH PGI-140-80's 80 mm stroke; finger and palm volumes of the sim cell's hand
    (the Panda fingers standing in for the PGI's), measured from its links: each finger about
    28 mm wide and 20 mm thick, reaching 11 mm past the TCP and 40 mm back from it to the palm;
    the palm 70 x 210 mm behind the fingers. ``reach_m`` is how deep the fingers can go: the TCP
    may sit at most ``finger_back_m - palm_clearance_m`` beyond the object's near surface.

    Which box side fits between the fingers (:meth:`fits`): at most the pads' gap fully open
    (``stroke_m - 2 * pad_inset_m``: 78 mm on the sim hand, measured by ray casts between its
    fingertips) less ``box_error_m`` (the annotated box reads short: by 0-8 mm on the 8 bench
    objects after the operator's presses, 6 mm or less on all but the tapered mustard bottle; the
    operator's tolerance is 5 mm) less ``clearance_m`` (slack for the pose's centre error): 69 mm.
    """

    stroke_m: float = 0.080
    finger_axis_tcp: tuple[float, float, float] = (0.0, 1.0, 0.0)
    #: each pad sits this far inside its finger's travel (sim hand: 77.8 mm between the pads fully open)
    pad_inset_m: float = 0.001
    box_error_m: float = 0.006
    clearance_m: float = 0.003
    finger_half_width_m: float = 0.014
    finger_thickness_m: float = 0.020
    finger_tip_m: float = 0.011  # beyond the TCP along the approach
    finger_back_m: float = 0.040  # from the TCP back to the palm
    palm_half_m: tuple[float, float] = (0.035, 0.105)  # across / along the finger axis
    palm_depth_m: float = 0.07
    palm_clearance_m: float = 0.006

    @property
    def open_gap_m(self) -> float:
        """Between the pads with the gripper fully open."""
        return self.stroke_m - 2 * self.pad_inset_m

    @property
    def max_width_m(self) -> float:
        """The widest annotated box side a grasp closes across."""
        return self.open_gap_m - self.box_error_m - self.clearance_m

    def fits(self, width_m: float) -> bool:
        return width_m <= self.max_width_m + 1e-9

@dataclass
class GraspPlan:
    """A planned pick. ``T_grasp``, ``T_pre``, ``T_lift``: TCP poses in the base frame (``None`` when
    no grasp could be planned, ``reason`` says why). ``width_m``: the expected opening at the grasp."""

    name: str
    planner: str
    T_grasp: np.ndarray | None = None
    T_pre: np.ndarray | None = None
    T_lift: np.ndarray | None = None
    width_m: float = 0.0
    score: float = 0.0
    reason: str = ""
    notes: list[str] = field(default_factory=list)
    alternatives: list[np.ndarray] = field(default_factory=list)  # same grasp, other wrist turns

    @property
    def ok(self) -> bool:
        return self.T_grasp is not None

    def to_json(self) -> dict:
        r = (lambda T: None if T is None else np.round(T, 5).tolist())
        return {"name": self.name, "planner": self.planner, "ok": self.ok, "T_grasp_tcp2base": r(self.T_grasp),
                "width_m": float(self.width_m), "score": float(self.score), "reason": self.reason, "notes": self.notes}


# ---------------------------------------------------------------------------------------------- helpers

def unit(v) -> np.ndarray:
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    if n < 1e-12:
        raise ValueError("zero-length direction")
    return v / n


def angle_deg(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(unit(a), unit(b)), -1.0, 1.0))))


def tcp_pose(position, approach, closing, finger_axis_tcp=(0.0, 1.0, 0.0)) -> np.ndarray:
    """``T_tcp2base`` with TCP z along ``approach`` and ``finger_axis_tcp`` along ``closing``
    (``closing`` is made perpendicular to ``approach`` first)."""
    z = unit(approach)
    c = np.asarray(closing, float)
    c = unit(c - np.dot(c, z) * z)
    f = unit(finger_axis_tcp)
    f = unit(f - f[2] * np.array([0.0, 0.0, 1.0]))
    B_tcp = np.stack([f, [0.0, 0.0, 1.0], np.cross(f, [0.0, 0.0, 1.0])], axis=1)
    B_base = np.stack([c, z, np.cross(c, z)], axis=1)
    return make_T(B_base @ B_tcp.T, position)


def box_centre_base(T_obj2base, box_center_m) -> np.ndarray:
    return apply_T(T_obj2base, [np.asarray(box_center_m, float)])[0]


def support_height(T_obj2base, box_size_m, box_center_m, table_z: float = 0.0) -> float:
    """What the part rests on (m, base z): its estimated box's lowest corner, or the table top if
    that is higher. The fingertips must clear it: a part on a block is held above the block's top,
    which the table check alone let the fingers drive into (and the scene check ignores points
    this close to the part)."""
    T = np.asarray(T_obj2base, float)
    h = np.asarray(box_size_m, float) / 2
    corners = np.array([[x, y, z] for x in (-h[0], h[0]) for y in (-h[1], h[1]) for z in (-h[2], h[2])])
    corners = corners + np.asarray(box_center_m, float)
    return max(float(table_z), float((corners @ T[:3, :3].T + T[:3, 3])[:, 2].min()))


def order_by_depth(items: Sequence, depth_of: Callable) -> list:
    """Items ordered by the camera depth of their centres, nearest first (the paper's rule 1)."""
    return sorted(items, key=lambda it: float(depth_of(it)))


def clamp_tilt(approach, radial_hint=None) -> tuple[np.ndarray, bool]:
    """The paper's rule 6: the approach turned to 30 degrees from the table's inward normal when its
    angle is outside [20, 60] degrees. Returns (approach, clamped?)."""
    a = unit(approach)
    th = angle_deg(a, INWARD)
    lo, hi = PAPER_TILT_RANGE_DEG
    if lo <= th <= hi:
        return a, False
    h = a - np.dot(a, INWARD) * INWARD
    if np.linalg.norm(h) < 1e-6:  # vertical: tilt so the gripper comes from the robot's side
        hint = np.asarray(radial_hint if radial_hint is not None else (1.0, 0.0, 0.0), float)
        h = hint - np.dot(hint, INWARD) * INWARD
        if np.linalg.norm(h) < 1e-9:
            h = np.array([1.0, 0.0, 0.0])
    h = unit(h)
    t = np.radians(PAPER_TILT_CLAMP_DEG)
    return unit(np.cos(t) * INWARD + np.sin(t) * h), True


def limit_depth(p, centre, approach, R_obj2base, box_size_m, g: GripperModel) -> tuple[np.ndarray, bool]:
    """Move the grasp point ``p`` back along the approach so the palm stays clear of the object:
    the TCP at most ``finger_back - palm_clearance`` beyond the object's near surface (whose
    distance from the centre along the approach is the box's half-extent in that direction).
    Returns (point, moved?)."""
    a = unit(approach)
    half = float(np.abs(np.asarray(R_obj2base, float).T @ a) @ np.asarray(box_size_m, float)) / 2
    s_max = g.finger_back_m - g.palm_clearance_m - half
    s = float(np.dot(np.asarray(p, float) - centre, a))
    if s <= s_max:
        return np.asarray(p, float), False
    return np.asarray(p, float) - (s - s_max) * a, True


def centre_on_points(T_grasp: np.ndarray, part_points_base: np.ndarray | None, g: GripperModel,
                     max_shift_m: float = RECENTRE_MAX_M, min_points: int = 20) -> tuple[np.ndarray, float]:
    """The grasp shifted along the closing axis to the middle of the part's observed extent there.

    The pose's centre can be off by several millimetres, which a 78 mm gap around a 68 mm can does
    not forgive (a finger lands on the part). The part's own depth points (its mask, base frame, m)
    that lie in the fingers' path (within a finger's width of the grasp plane, between the palm and
    the tips) span the part along the closing axis; the grasp moves to their middle (5-95 %
    percentiles: a few stray points do not count), by at most ``max_shift_m``. Returns (T, shift m);
    unchanged with fewer than ``min_points`` such points."""
    if part_points_base is None or len(part_points_base) == 0:
        return T_grasp, 0.0
    Tc = _canonical(T_grasp, g.finger_axis_tcp)
    P = (np.asarray(part_points_base, float) - Tc[:3, 3]) @ Tc[:3, :3]  # canonical TCP frame: y closes, z approaches
    sel = (np.abs(P[:, 0]) <= g.finger_half_width_m + 0.01) & (P[:, 2] >= -g.finger_back_m) & (P[:, 2] <= g.finger_tip_m)
    if int(sel.sum()) < min_points:
        return T_grasp, 0.0
    lo, hi = np.percentile(P[sel, 1], [5.0, 95.0])
    shift = float(np.clip((lo + hi) / 2, -max_shift_m, max_shift_m))
    T = T_grasp.copy()
    T[:3, 3] += shift * Tc[:3, 1]
    return T, shift


def waypoints(T_grasp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pre-grasp, lift) TCP poses: back along the approach; straight up."""
    T_pre = T_grasp.copy()
    T_pre[:3, 3] -= PRE_GRASP_M * T_grasp[:3, 2]
    T_lift = T_grasp.copy()
    T_lift[:3, 3] += LIFT_M * UP
    return T_pre, T_lift


def wrist_turns(T: np.ndarray) -> list[np.ndarray]:
    """The same grasp with the hand turned 180 degrees about the approach (a parallel gripper is symmetric)."""
    flip = make_T(np.diag([-1.0, -1.0, 1.0]), [0.0, 0.0, 0.0])
    return [T, T @ flip]


# ---------------------------------------------------------------------------------------------- paper

def plan_paper(name: str, T_obj2base, box_size_m, box_center_m, visible_points_base: np.ndarray | None,
               camera_position_base, *, gripper: GripperModel | None = None, table_z: float = 0.0,
               support_z: float | None = None) -> GraspPlan:
    """The paper's grasp strategy (module docstring, rules 2-6) for one object. ``support_z``: what
    the part rests on (:func:`support_height`; default the table): the "table" of rule 5 and of the
    fingers' clearance."""
    g = gripper or GripperModel()
    T = np.asarray(T_obj2base, float)
    R = T[:3, :3]
    box = np.asarray(box_size_m, float)
    c = box_centre_base(T, box_center_m)
    plan = GraspPlan(name, "paper")
    # rule 3: from the closest visible point to the centre, projected onto the object's z axis
    if visible_points_base is not None and len(visible_points_base):
        P = np.asarray(visible_points_base, float)
        p_close = P[np.argmin(np.linalg.norm(P - np.asarray(camera_position_base, float), axis=1))]
    else:
        p_close = np.asarray(camera_position_base, float)
        plan.notes.append("no visible points: the camera position stands for the closest point")

    def approach_along(k: int) -> np.ndarray:
        s = float(np.dot(c - p_close, R[:, k]))
        if abs(s) < 1e-6:
            s = -float(np.dot(R[:, k], UP)) or 1.0  # perpendicular: take the downward-pointing sign
        return np.sign(s) * R[:, k]

    # rule 4: fingers close along the object's x axis. Where x does not fit the stroke (or would
    # close vertically, putting the lower finger into the table) the rule cannot hold: the next box
    # axis (y, then z) that fits and closes roughly horizontally is used, said in the notes
    def usable(i: int, approach: np.ndarray) -> bool:
        v = R[:, i] - np.dot(R[:, i], approach) * approach
        return bool(g.fits(box[i]) and np.linalg.norm(v) > 0.2 and abs(unit(v)[2]) < 0.7)

    # fallback (not in the paper): when no side across the z approach fits (a glue stick standing on
    # its narrow edge, whose only narrow side is its z), the approach runs along the other box axis
    # nearest the vertical (rule 6 turns it to 30 degrees: the least change), from the visible side
    others = sorted((0, 1), key=lambda k: -abs(float(R[2, k])))
    approach, axis = None, None
    for k in [2] + others:
        a_k = approach_along(k)
        axis = next((i for i in range(3) if i != k and usable(i, a_k)), None)
        if axis is not None:
            approach = a_k
            if k != 2:
                plan.notes.append(f"no side across the object's z fits: approach along its {'xyz'[k]} axis instead")
            break
    if axis is None or approach is None:
        plan.reason = (f"no side of the box ({', '.join(f'{s * 1000:.0f}' for s in box)} mm) fits the "
                       f"{g.stroke_m * 1000:.0f} mm stroke (at most {g.max_width_m * 1000:.0f} mm) and closes horizontally")
        return plan
    if axis != 0:
        plan.notes.append(f"box x ({box[0] * 1000:.0f} mm) cannot be the closing axis here: closing along {'xyz'[axis]}")
    closing = R[:, axis] - np.dot(R[:, axis], approach) * approach
    # rule 6; a vertical approach is tilted about the closing axis (the fingers stay level, so they
    # do not sweep into an upright part's sides), towards the robot's side
    radial = np.array([c[0], c[1], 0.0])
    side = np.cross(unit(closing), UP)
    if np.linalg.norm(side) > 1e-6:
        side = unit(side) * (1.0 if np.dot(side, radial) >= 0 else -1.0)
    else:
        side = radial
    approach, clamped = clamp_tilt(approach, radial_hint=side)
    if clamped:
        plan.notes.append(f"approach clamped to {PAPER_TILT_CLAMP_DEG:.0f} deg from the table's inward normal")
    closing = closing - np.dot(closing, approach) * approach
    # rules 2 + 5: the centre, at least 2 cm above the table
    floor = table_z if support_z is None else max(table_z, float(support_z))
    p = c.copy()
    p[2] = max(p[2], floor + PAPER_RAISE_M)
    # adaptation to the fingers' length (not in the paper): a part deeper than the fingers reach is
    # grasped nearer its visible side, or the palm would hit it
    p, moved = limit_depth(p, c, approach, R, box, g)
    if moved:
        plan.notes.append("grasp point moved towards the visible side: the fingers are shorter than the part is deep")
    T_g = tcp_pose(p, approach, closing, g.finger_axis_tcp)
    # adaptation to the pose's error (not in the paper): centred between the part's observed sides
    if visible_points_base is not None:
        T_g, shift = centre_on_points(T_g, np.asarray(visible_points_base, float), g)
        if abs(shift) >= 0.001:
            plan.notes.append(f"grasp moved {shift * 1000:+.0f} mm along the closing axis to the middle of the part's observed points")
    # never drive the fingers into the table (their lowest corner, at the full opening, 3 mm above it)
    dz = floor + 0.003 - lowest_z(T_g, g, g.stroke_m)
    if dz > 0:
        T_g[:3, 3] += dz * UP
        plan.notes.append(f"grasp point raised {dz * 1000:.0f} mm to keep the fingers above the table")
    plan.T_grasp = T_g
    plan.T_pre, plan.T_lift = waypoints(T_g)
    plan.width_m = float(box[axis])
    plan.score = 1.0
    plan.alternatives = wrist_turns(T_g)
    return plan


# ---------------------------------------------------------------------------------------------- pose planner

def _finger_boxes(g: GripperModel, opening_m: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """Finger and palm volumes as (lo, hi) corners in a TCP frame whose y is the finger axis."""
    h = opening_m / 2 - g.pad_inset_m
    fx, ft = g.finger_half_width_m, g.finger_thickness_m
    z0, z1 = -g.finger_back_m, g.finger_tip_m
    boxes = [(np.array([-fx, h, z0]), np.array([fx, h + ft, z1])),
             (np.array([-fx, -h - ft, z0]), np.array([fx, -h, z1]))]
    px, py = g.palm_half_m
    boxes.append((np.array([-px, -py, z0 - g.palm_depth_m]), np.array([px, py, z0])))
    return boxes


def _canonical(T_tcp: np.ndarray, finger_axis_tcp) -> np.ndarray:
    """The TCP pose re-expressed in a frame whose y is the finger axis (z unchanged)."""
    f = unit(np.asarray(finger_axis_tcp, float))
    B = np.stack([np.cross(f, [0.0, 0.0, 1.0]), f, [0.0, 0.0, 1.0]], axis=1)
    return T_tcp @ make_T(B, [0.0, 0.0, 0.0])


def collision_points(T_tcp: np.ndarray, g: GripperModel, opening_m: float, scene_points: np.ndarray | None) -> int:
    """How many scene points lie inside the open fingers' and the palm's volumes at ``T_tcp``."""
    if scene_points is None or len(scene_points) == 0:
        return 0
    Tc = _canonical(T_tcp, g.finger_axis_tcp)
    P = (scene_points - Tc[:3, 3]) @ Tc[:3, :3]  # into the canonical TCP frame
    n = 0
    for lo, hi in _finger_boxes(g, opening_m):
        n += int(np.all((P >= lo) & (P <= hi), axis=1).sum())
    return n


def lowest_z(T_tcp: np.ndarray, g: GripperModel, opening_m: float) -> float:
    """Lowest base-frame z of the finger volumes (the palm is behind them) at ``T_tcp``."""
    Tc = _canonical(T_tcp, g.finger_axis_tcp)
    zs = []
    for lo, hi in _finger_boxes(g, opening_m)[:2]:
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        zs.append(apply_T(Tc, corners)[:, 2].min())
    return float(min(zs))


def points_outside_box(points_base: np.ndarray, T_obj2base, box_size_m, box_center_m, margin_m: float) -> np.ndarray:
    """Scene points not inside the object's (inflated) box: what the fingers must not hit."""
    T = np.asarray(T_obj2base, float)
    P = (np.asarray(points_base, float) - T[:3, 3]) @ T[:3, :3] - np.asarray(box_center_m, float)
    inside = np.all(np.abs(P) <= np.asarray(box_size_m, float) / 2 + margin_m, axis=1)
    return points_base[~inside]


def pose_candidates(T_obj2base, box_size_m, box_center_m, g: GripperModel) -> list[tuple[np.ndarray, np.ndarray, int, str]]:
    """(approach, closing, closing-axis index, label) for every box side that fits the stroke."""
    R = np.asarray(T_obj2base, float)[:3, :3]
    box = np.asarray(box_size_m, float)
    out = []
    for i in range(3):
        if not g.fits(box[i]):
            continue
        c = R[:, i]
        for j in range(3):
            if j == i:
                continue
            for s in (1.0, -1.0):
                out.append((s * R[:, j], c, i, f"close {'xyz'[i]}, approach {'+' if s > 0 else '-'}{'xyz'[j]}"))
        # top-down (and 30 degrees off it) with the fingers along this box side
        down = INWARD - np.dot(INWARD, c) * c
        if np.linalg.norm(down) > 0.5:
            d = unit(down)
            out.append((d, c, i, f"close {'xyz'[i]}, top-down"))
            side = unit(np.cross(c, d))
            for s in (1.0, -1.0):
                a = unit(np.cos(np.radians(30)) * d + s * np.sin(np.radians(30)) * side)
                out.append((a, c, i, f"close {'xyz'[i]}, 30 deg off top-down"))
    return out


def plan_pose(name: str, T_obj2base, box_size_m, box_center_m, scene_points_base: np.ndarray | None, *,
              gripper: GripperModel | None = None, reachable: Callable[[np.ndarray], bool] | None = None,
              table_z: float = 0.0, max_tilt_deg: float = 75.0, max_collision_points: int = 15,
              max_reach_checks: int = 12, part_points_base: np.ndarray | None = None,
              support_z: float | None = None) -> GraspPlan:
    """The pose-conditioned planner (module docstring) for one object. ``part_points_base``: the
    part's own depth points (its mask), to centre each grasp between its observed sides;
    ``support_z``: what the part rests on (default the table), which the fingertips must clear."""
    g = gripper or GripperModel()
    T = np.asarray(T_obj2base, float)
    box = np.asarray(box_size_m, float)
    c0 = box_centre_base(T, box_center_m)
    plan = GraspPlan(name, "pose")
    cands = pose_candidates(T, box, box_center_m, g)
    if not cands:
        plan.reason = (f"no side of the box ({', '.join(f'{s * 1000:.0f}' for s in box)} mm) fits the "
                       f"{g.stroke_m * 1000:.0f} mm stroke (at most {g.max_width_m * 1000:.0f} mm)")
        return plan
    others = None
    if scene_points_base is not None and len(scene_points_base):
        pts = np.asarray(scene_points_base, float)
        pts = pts[pts[:, 2] > table_z + 0.01]  # the table (and its depth noise) is checked separately
        # the part's own points stay out of the check, with a margin for the pose's error (poses on
        # the sim cell were off by up to ~2 cm; the open fingers' inner faces are further out)
        others = points_outside_box(pts, T, box, box_center_m, OWN_POINTS_MARGIN_M)
    scored = []
    R = T[:3, :3]
    part = None if part_points_base is None else np.asarray(part_points_base, float)
    floor = table_z if support_z is None else max(table_z, float(support_z))
    for a, c, i, label in cands:
        tilt = angle_deg(a, INWARD)
        if tilt > max_tilt_deg:
            continue
        opening = g.stroke_m  # the gripper opens fully before every approach
        p, _ = limit_depth(c0, c0, a, R, box, g)
        T_g = tcp_pose(p, a, c, g.finger_axis_tcp)
        T_g, _ = centre_on_points(T_g, part, g)  # between the part's observed sides
        dz = floor + 0.003 - lowest_z(T_g, g, opening)
        if dz > 0:  # fingers would hit the table: raise the grasp (keep it on the object)
            extent_up = float(np.abs(R.T @ UP) @ box) / 2
            if dz > 0.8 * extent_up + 0.005:
                continue
            T_g[:3, 3] += dz * UP
        # collision along the last part of the approach and at the grasp
        hits = 0
        for back in (0.0, 0.03, 0.06):
            Tb = T_g.copy()
            Tb[:3, 3] -= back * a
            hits += collision_points(Tb, g, opening, others)
        # depth of the grasp along the approach: how much of the object lies between the pads
        extent_a = float(np.abs(R.T @ a) @ box)
        score = (np.cos(np.radians(tilt)) + 0.4 * (1.0 - box[i] / g.stroke_m) + 0.2 * min(extent_a / 0.06, 1.0)
                 - 0.05 * hits)
        scored.append((score, hits, T_g, i, label))
    if not scored:
        plan.reason = "every candidate grasp would drive the fingers into the table or approach from below"
        return plan
    scored.sort(key=lambda s: -s[0])
    free = [s for s in scored if s[1] <= max_collision_points] or []
    if not free:
        plan.reason = f"every candidate collides with the scene (fewest points in the fingers: {min(s[1] for s in scored)})"
        return plan
    tried = 0
    for score, hits, T_g, i, label in free:
        for Tw in wrist_turns(T_g):
            T_pre, T_lift = waypoints(Tw)
            if reachable is not None:
                tried += 1
                if not (reachable(Tw) and reachable(T_pre) and reachable(T_lift)):
                    if tried >= 2 * max_reach_checks:
                        break
                    continue
            plan.T_grasp, plan.T_pre, plan.T_lift = Tw, T_pre, T_lift
            plan.width_m, plan.score = float(box[i]), float(score)
            plan.notes.append(f"{label}; {hits} scene points in the finger volumes; {len(free)} collision-free candidates")
            plan.alternatives = [Tw]
            return plan
        if tried >= 2 * max_reach_checks:
            break
    plan.reason = f"none of the {min(len(free), max_reach_checks)} best collision-free grasps is reachable"
    return plan


__all__ = ["GraspPlan", "GripperModel", "INWARD", "LIFT_M", "PAPER_RAISE_M", "PRE_GRASP_M", "UP", "angle_deg",
           "centre_on_points", "clamp_tilt", "collision_points", "limit_depth", "order_by_depth", "plan_paper", "plan_pose", "pose_candidates", "support_height",
           "tcp_pose", "waypoints", "wrist_turns"]
