"""Scene set-up for the simulated cell: the session's scene hooks and the grasp trials' scenes.

Everything here may use pybullet and the simulator's ground truth: it is the *scene* (what a
person does at the cell: put parts down, add a bin) and the *scoring* of trials, never a product
flow. The app layer (:mod:`sinref_app.app`) reaches it only through :class:`SimCellHooks`.

Frames: world = robot base (z up, table top at z = 0); metres.

- :class:`SimCellHooks`: per-cell facts the flows need on ``sim://`` (camera mount, TCP, finger
  axis, IK reachability, views, the bin) plus the scene actions (re-arrange, trial scenes).
- :func:`graspable_pool` / :func:`distractor_pool`: objects whose annotated box fits the 80 mm
  stroke one way (with a margin for the finger pads), and the rest as distractors.
- :func:`setup_trial`: 2-3 graspable objects (planar or non-planar placements, from
  :func:`sinref_app.sim.randomiser.sample_layout`) and 0-2 distractors, seeded, settled by physics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sinref_app.errors import SimulationError
from sinref_app.geometry.transforms import invert_T, look_at, make_T
from sinref_app.metrics.masks import mask_iou  # re-exported for the callers of the trials' scoring

#: other objects this close (m, horizontally) to the board's centre are put aside while one is taught
BOARD_CLEAR_RADIUS_M = 0.25

#: bin on the table, on the robot's left (+y), away from the board (which lies at y < 0)
BIN_CENTRE = np.array([0.40, 0.42, 0.0])
BIN_INNER = (0.22, 0.20)  # inner size x, y (m)
BIN_WALL_H = 0.06
BIN_WALL_T = 0.01
#: where trial scenes are laid out (the objects' centres within ``TRIAL_RADIUS`` of it)
TRIAL_CENTRE = np.array([0.52, 0.0, 0.0])
TRIAL_RADIUS = 0.13
#: targets farther than this from the trial centre (m) would leave the find view: re-drawn
MAX_TARGET_OFFSET_M = 0.2
MAX_LAYOUT_TRIES = 6
#: the extra find views (azimuth about the trial centre, from +x; elevation), see extra_find_views
EXTRA_VIEW_AZIM_DEG = (240.0, 120.0)
EXTRA_VIEW_ELEV_DEG = 55.0

#: graspable objects (box fits the PGI-140-80's 80 mm stroke one way, <= 70 mm for the pads)
GRASPABLE = ("ycb:004", "ycb:005", "ycb:006", "ycb:010", "lm:6", "lm:11", "pybullet:duck", "pybullet:jenga")
#: distractors (not onboarded): too wide for the stroke, or never taught
DISTRACTORS = ("ycb:002", "ycb:003", "ycb:008", "lm:1", "lm:12", "pybullet:random_000", "pybullet:random_008")


def _Rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class SimCellHooks:
    """Scene hooks of the simulated cell behind a ``sim://`` URL (see module docstring)."""

    def __init__(self, url: str) -> None:
        from sinref_app.drivers import sim

        self.url = url
        self.cell = sim.get_cell(url)
        self.robot = sim.open_robot(url)
        self.camera = sim.open_camera(url)
        self.bin_id: int | None = None
        self.assets: dict = {}
        self.staged: dict[str, np.ndarray] = {}  # where each object stood on the board when taught
        self._trial_bodies: list[int] = []
        self._ensure_bin()

    # -- facts -------------------------------------------------------------------------------
    def T_cam2flange_mount(self) -> np.ndarray:
        from sinref_app.drivers.sim.cell import T_CAM2FLANGE

        return T_CAM2FLANGE.copy()

    def T_tcp2flange(self) -> np.ndarray:
        return self.cell.T_tcp2flange.copy()

    def finger_axis_tcp(self) -> np.ndarray:
        """Unit direction between the fingertips in the TCP frame."""
        from sinref_app.drivers.sim.cell import FINGER_JOINTS, TCP_LINK

        with self.cell.lock:
            T_tcp = self.cell.link_pose(TCP_LINK)
            a = invert_T(T_tcp) @ self.cell.link_pose(FINGER_JOINTS[0])
            b = invert_T(T_tcp) @ self.cell.link_pose(FINGER_JOINTS[1])
        v = a[:3, 3] - b[:3, 3]
        return v / np.linalg.norm(v)

    def default_limits(self):
        from sinref_app.drivers.safety import Box, SafetyLimits

        ik = self.robot._ik
        return SafetyLimits(workspace=Box((0.15, -0.55, 0.004), (0.9, 0.6, 0.8), "cell"),
                            tool_points=((0.0, 0.0, 0.0), tuple(self.cell.T_tcp2flange[:3, 3])),
                            joint_lower=tuple(ik.lower), joint_upper=tuple(ik.upper))

    def fk(self, q) -> np.ndarray:
        """``T_flange2base`` of joint angles ``q`` (rad), on the IK twin (nothing moves)."""
        return self.robot._ik.fk(q)

    def view_joints(self, T_flange2base: np.ndarray) -> np.ndarray | None:
        """Joint angles for a view pose, solved from the home posture (a joint move gets there from
        anywhere, where a straight line may leave the arm's reachable set)."""
        from sinref_app.drivers.sim.cell import HOME_JOINTS

        key = tuple(np.round(np.asarray(T_flange2base, float).ravel(), 6))
        cache = self.__dict__.setdefault("_view_q", {})
        if key not in cache:
            cache[key] = self.robot._ik.solve(np.asarray(T_flange2base, float), HOME_JOINTS)
        return cache[key]

    def reachable(self, T_flange2base: np.ndarray) -> bool:
        """The arm's IK reaches this flange pose (solved on the robot's kinematic twin, nothing moves)."""
        from sinref_app.drivers.sim.robot import SHOULDER_Z

        T = np.asarray(T_flange2base, float)
        if np.linalg.norm(T[:3, 3] - [0.0, 0.0, SHOULDER_Z]) > self.cell.effective_reach_m:
            return False
        from sinref_app.drivers.sim.cell import HOME_JOINTS

        # pybullet's IK converges from a nearby seed; a second seed (home) avoids false "unreachable"
        return any(self.robot._ik.solve(T, q) is not None for q in (self.cell.joints(), HOME_JOINTS))

    def view_pose(self, target, azim_deg: float, elev_deg: float, dist: float, up=(0.0, 0.0, 1.0)) -> np.ndarray:
        """Flange pose whose wrist camera looks at ``target`` from (azimuth, elevation, distance)."""
        a, e = np.radians(azim_deg), np.radians(elev_deg)
        eye = np.asarray(target, float) + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        return look_at(eye, target, up=up) @ invert_T(self.T_cam2flange_mount())

    def find_view(self) -> np.ndarray:
        """The find view: the camera 0.5 m from the trial area, steep, from the robot's side."""
        return self.view_pose(TRIAL_CENTRE, 150.0, 75.0, 0.5)

    def extra_find_views(self) -> list[np.ndarray]:
        """Second looks at the trial area from other sides (0.5 m, 55 degrees up, from the robot's
        left and right front), kept only where the arm's IK reaches them from home: they show the
        parts' other faces when the find view leaves one unpicked."""
        views = [self.view_pose(TRIAL_CENTRE, az, EXTRA_VIEW_ELEV_DEG, 0.5) for az in EXTRA_VIEW_AZIM_DEG]
        return [T for T in views if self.view_joints(T) is not None]

    def bin_drop(self) -> np.ndarray:
        """TCP position above the bin where a part is released (m, base frame)."""
        return BIN_CENTRE + [0.0, 0.0, 0.20]

    # -- scene -------------------------------------------------------------------------------
    def _ensure_bin(self) -> None:
        import pybullet as p

        with self.cell.lock:
            if getattr(self.cell, "_bin_id", None) is not None:
                self.bin_id = self.cell._bin_id
                return
            c = self.cell.client
            ix, iy = BIN_INNER[0] / 2, BIN_INNER[1] / 2
            t, h = BIN_WALL_T / 2, BIN_WALL_H / 2
            parts = [((ix + 2 * t, iy + 2 * t, t), (0, 0, t)),  # floor
                     ((t, iy + 2 * t, h), (ix + t, 0, h)), ((t, iy + 2 * t, h), (-ix - t, 0, h)),
                     ((ix, t, h), (0, iy + t, h)), ((ix, t, h), (0, -iy - t, h))]
            cs = [p.createCollisionShape(p.GEOM_BOX, halfExtents=he, physicsClientId=c) for he, _ in parts]
            vs = [p.createVisualShape(p.GEOM_BOX, halfExtents=he, rgbaColor=[0.2, 0.35, 0.6, 1], physicsClientId=c)
                  for he, _ in parts]
            b = p.createMultiBody(0.0, -1, -1, basePosition=BIN_CENTRE.tolist(),
                                  linkMasses=[0.0] * 5, linkCollisionShapeIndices=cs, linkVisualShapeIndices=vs,
                                  linkPositions=[o for _, o in parts], linkOrientations=[[0, 0, 0, 1]] * 5,
                                  linkInertialFramePositions=[[0, 0, 0]] * 5,
                                  linkInertialFrameOrientations=[[0, 0, 0, 1]] * 5,
                                  linkParentIndices=[0] * 5, linkJointTypes=[p.JOINT_FIXED] * 5,
                                  linkJointAxis=[[0, 0, 1]] * 5, physicsClientId=c)
            self.cell._bin_id = b
            self.bin_id = b

    def in_bin(self, name: str) -> bool:
        """Ground truth (scoring): the object's centre lies inside the bin."""
        T = self.cell.object_pose(name)
        d = T[:3, 3] - BIN_CENTRE
        return bool(abs(d[0]) < BIN_INNER[0] / 2 + 0.01 and abs(d[1]) < BIN_INNER[1] / 2 + 0.01 and -0.02 < d[2] < 0.25)

    def truth_visible_mask(self, name: str) -> np.ndarray | None:
        """Ground truth (scoring): the object's visible mask in the camera's last frame."""
        t = self.camera.last_truth
        if t is None or name not in self.cell.objects:
            return None
        return t.seg == self.cell.objects[name]

    def rearrange(self, names: list[str], seed: int) -> None:
        """Put the objects down again elsewhere on the table, turned about the vertical, on the
        same face (as parts arriving on a tray); scene set-up, not part of a grasp."""
        import pybullet as p

        from sinref_app.sim.scene import pose_from_T

        cell = self.cell
        rng = np.random.default_rng([seed, 2])
        placed: list[np.ndarray] = []
        with cell.lock:
            for name in names:
                T = cell.object_pose(name)
                for _ in range(200):  # keep 12 cm between object centres
                    xy = TRIAL_CENTRE[:2] + rng.uniform(-0.12, 0.12, 2)
                    if all(np.linalg.norm(xy - q) > 0.12 for q in placed):
                        break
                placed.append(xy)
                T_new = make_T(_Rz(rng.uniform(-np.pi, np.pi)) @ T[:3, :3], [xy[0], xy[1], T[2, 3] + 0.005])
                pos, q = pose_from_T(T_new)
                body = cell.objects[name]
                p.resetBasePositionAndOrientation(body, pos, q, physicsClientId=cell.client)
                p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cell.client)
        cell.step(480)

    def settle(self, steps: int = 120) -> None:
        """Let physics run (a released part falls into the bin)."""
        self.cell.step(steps)

    def asset(self, name: str):
        """The object asset behind a cell object (loaded on first use)."""
        from sinref_app.sim.objects import load_asset, resolve_objects

        if name not in self.assets:
            for spec in resolve_objects(list(self.cell.config.objects) or ["ycb:009"]):
                if spec.name == name:
                    self.assets[name] = load_asset(spec)
            if name not in self.assets:
                raise SimulationError(f"no asset known for {name!r}")
        return self.assets[name]

    def board_centre(self) -> np.ndarray:
        """Centre of the board on the table (base frame, m)."""
        from sinref_app.drivers.sim.staging import board_centre_world

        return board_centre_world(self.cell) * [1.0, 1.0, 0.0]

    def stage_on_board(self, name: str, yaw: float = 0.0):
        """Stand the object on the board for teaching (the annotator's staging), alone: the cell's
        other objects on or near the board are put aside first (else the proposal merges a
        neighbour into the taught box); returns a token for :meth:`restore` (where each stood)."""
        from sinref_app.drivers.sim import staging
        from sinref_app.sim.scene import PARK_POSITION

        centre = self.board_centre()
        aside = []
        for k, other in enumerate(n for n in list(self.cell.objects) if n != name):
            T_other = self.cell.object_pose(other)
            if np.linalg.norm(T_other[:2, 3] - centre[:2]) < BOARD_CLEAR_RADIUS_M:
                aside.append((other, T_other))
                spot = np.asarray(PARK_POSITION, float) + [0.3 * (k + 1), 0.0, 0.0]  # one spot each
                staging.restore(self.cell, other, make_T(np.eye(3), spot), settle_steps=0)
        T0 = self.cell.object_pose(name)
        self.staged[name] = staging.place_on_board(self.cell, name, yaw, asset=self.asset(name))
        return (name, T0, aside)

    def restore(self, token) -> None:
        """Undo :meth:`stage_on_board`: the taught object, then what was put aside, where they stood."""
        from sinref_app.drivers.sim import staging

        staging.restore(self.cell, token[0], token[1])
        for other, T_other in (token[2] if len(token) > 2 else ()):
            staging.restore(self.cell, other, T_other)

    def clear_objects(self) -> None:
        """Remove every object and prop a trial added (and the cell's own objects)."""
        import pybullet as p

        with self.cell.lock:
            for b in list(self.cell.objects.values()) + self._trial_bodies:
                try:
                    p.removeBody(b, physicsClientId=self.cell.client)
                except Exception:  # already removed
                    pass
            self.cell.objects.clear()
            self._trial_bodies = []

    def park_robot(self) -> None:
        """Teleport the arm home with open fingers (between trials only, never during a task)."""
        from sinref_app.drivers.sim.cell import HOME_JOINTS

        self.cell.reset_robot(HOME_JOINTS)
        self.robot.reset_alarms()
        self.cell.step(24)


# -- trials ------------------------------------------------------------------------------------


@dataclass
class TrialObject:
    name: str
    kind: str  # placement kind requested ("planar", "tilted", ...)
    role: str  # "target" | "distractor"


@dataclass
class TrialScene:
    index: int
    placement: str  # "planar" | "non-planar"
    objects: list[TrialObject] = field(default_factory=list)

    @property
    def targets(self) -> list[str]:
        return [o.name for o in self.objects if o.role == "target"]


def graspable_pool():
    """Assets of :data:`GRASPABLE` (each onboarded once per trial set)."""
    from sinref_app.sim.objects import load_asset, resolve_objects

    return [load_asset(s) for s in resolve_objects(list(GRASPABLE))]


def distractor_pool():
    from sinref_app.sim.objects import load_asset, resolve_objects

    return [load_asset(s) for s in resolve_objects(list(DISTRACTORS))]


def graspable_pose(asset, R_obj2world: np.ndarray, stroke_m: float = 0.080, margin_m: float = 0.008,
                   max_vertical: float = 0.7) -> bool:
    """Whether a two-finger grasp exists at all in this orientation: some side of the model's box
    fits the stroke and runs roughly horizontal (the fingers cannot close vertically: the lower one
    would be in the table). A flat sugar box (49 mm side vertical, 94 x 176 mm lying) has none."""
    for i in range(3):
        if asset.bbox_size[i] <= stroke_m - margin_m and abs(float(R_obj2world[2, i])) < max_vertical:
            return True
    return False


def setup_trial(hooks: SimCellHooks, index: int, seed: int, placement: str, targets, distractors,
                *, n_targets: tuple[int, int] = (2, 3), n_distractors: tuple[int, int] = (0, 2)) -> TrialScene:
    """Lay out one trial scene in the cell (previous trial objects removed, arm parked home).

    ``placement``: ``"planar"`` (every target resting on a face) or ``"non-planar"`` (every target
    tilted on a wedge, leaning on a block or on a block, from :mod:`sinref_app.sim.randomiser`);
    distractors always planar. Reproducible from ``(seed, index)``.
    """
    import pybullet as p

    from sinref_app.sim.randomiser import LayoutConfig, sample_layout
    from sinref_app.sim.scene import add_prop

    if placement not in ("planar", "non-planar"):
        raise SimulationError(f"placement must be planar or non-planar, got {placement!r}")
    rng = np.random.default_rng([seed, index, 28])
    k = int(rng.integers(n_targets[0], n_targets[1] + 1))
    chosen = [targets[i] for i in rng.choice(len(targets), size=min(k, len(targets)), replace=False)]
    nd = int(rng.integers(n_distractors[0], n_distractors[1] + 1))
    dis = [distractors[i] for i in rng.choice(len(distractors), size=min(nd, len(distractors)), replace=False)]
    cfg = LayoutConfig(radius_m=TRIAL_RADIUS, clutter=0.2, nonplanar_fraction=1.0 if placement == "non-planar" else 0.0)
    cell = hooks.cell
    for attempt in range(MAX_LAYOUT_TRIES):
        # a layout in which every target can be grasped at all (see graspable_pose) and lies inside
        # the find view's area (the randomiser widens a layout when props need room)
        for _ in range(50):
            placements, props = sample_layout(rng, chosen, dis, cfg, centre=TRIAL_CENTRE)
            tg = [pl for pl in placements if pl.role == "target"]
            if (all(graspable_pose(pl.asset, pl.T_init[:3, :3]) for pl in tg)
                    and all(np.linalg.norm(pl.T_init[:2, 3] - TRIAL_CENTRE[:2]) < MAX_TARGET_OFFSET_M for pl in tg)):
                break
        hooks.clear_objects()
        hooks.park_robot()
        scene = TrialScene(index, placement)
        with cell.lock:
            for pr in props:
                hooks._trial_bodies.append(add_prop(cell.client, pr))
            for pl in placements:
                hooks.cell.add_asset(pl.asset, pl.T_init, name=pl.asset.name)
                hooks.assets[pl.asset.name] = pl.asset
                scene.objects.append(TrialObject(pl.asset.name, pl.kind, pl.role))
        cell.step(480)  # settle
        # a target that rolled off its wedge or out of the area, or settled into a pose with no
        # two-finger grasp (a bottle set on its narrow side falls flat): lay the scene out again
        ok = True
        for o in scene.objects:
            T = cell.object_pose(o.name)
            if o.role == "target" and (T[2, 3] < -0.02 or np.linalg.norm(T[:2, 3] - TRIAL_CENTRE[:2]) > MAX_TARGET_OFFSET_M + 0.03
                                       or not graspable_pose(hooks.assets[o.name], T[:3, :3])):
                ok = False
        if ok:
            break
    for o in scene.objects:  # a distractor that fell off the table is taken away
        T = cell.object_pose(o.name)
        if T[2, 3] < -0.05:
            with cell.lock:
                p.removeBody(cell.objects.pop(o.name), physicsClientId=cell.client)
            o.role = "fell"
    return scene


# -- scoring (ground truth: trials only) ------------------------------------------------------

FAILURE_CLASSES = ("not found", "misidentified", "pose rejected", "pose wrong", "unreachable", "collision",
                   "slipped", "safety stop")
#: a pose counts as wrong for grasping when its box centre is off by more than this (m) ...
POSE_WRONG_CENTRE_M = 0.02
#: ... or one of its box axes (up to sign: a box is symmetric) by more than this (degrees)
POSE_WRONG_AXIS_DEG = 20.0
#: ... unless the turned surface lies within this (m, centred ADD-S) of the true one: a symmetry
SYMMETRY_SURFACE_M = 0.003


def reference_to_model(hooks: SimCellHooks, name: str, T_refobj2cam: np.ndarray, T_staged_obj2world: np.ndarray) -> np.ndarray:
    """``T_ref2model``: the reference's object frame (the annotated box) in the model frame, from the
    teach frame's ground truth (scoring only). Call right after the teach capture."""
    T_cam2world = hooks.camera.last_truth.T_cam2world
    return invert_T(T_staged_obj2world) @ T_cam2world @ np.asarray(T_refobj2cam, float)


def box_pose_error(T_est_ref2base: np.ndarray, T_gt_model2base: np.ndarray, T_ref2model: np.ndarray,
                   box_center_m) -> tuple[float, float]:
    """(centre error m, worst box-axis error deg up to sign) of an estimated box against the truth."""
    T_gt = T_gt_model2base @ T_ref2model
    c = np.asarray(box_center_m, float)
    ce = float(np.linalg.norm((T_est_ref2base[:3, :3] @ c + T_est_ref2base[:3, 3]) - (T_gt[:3, :3] @ c + T_gt[:3, 3])))
    cos = np.abs(np.sum(T_est_ref2base[:3, :3] * T_gt[:3, :3], axis=0))
    return ce, float(np.degrees(np.arccos(np.clip(cos.min(), -1.0, 1.0))))


def surface_error(T_est_ref2base: np.ndarray, T_gt_model2base: np.ndarray, T_ref2model: np.ndarray,
                  vertices_model: np.ndarray, *, centred: bool = False, max_points: int = 1500,
                  max_tree_points: int = 20000) -> float:
    """ADD-S (m): mean distance from each model point under the estimated pose to the nearest model
    point under the true pose. Unlike the box-axis error it forgives the object's own symmetries
    (a can turned about its axis, a box turned onto an equal side), which change nothing for a grasp.
    ``centred``: the estimate moved first so that the two model origins coincide (what is left is
    the rotation's share of the error)."""
    from scipy.spatial import cKDTree

    V = np.asarray(vertices_model, float)
    Vq = V[np.linspace(0, len(V) - 1, max_points).astype(int)] if len(V) > max_points else V
    Vt = V[np.linspace(0, len(V) - 1, max_tree_points).astype(int)] if len(V) > max_tree_points else V
    T_est_model2base = np.asarray(T_est_ref2base, float) @ invert_T(np.asarray(T_ref2model, float))
    T_gt = np.asarray(T_gt_model2base, float)
    P_est = Vq @ T_est_model2base[:3, :3].T + T_est_model2base[:3, 3]
    if centred:
        P_est += T_gt[:3, 3] - T_est_model2base[:3, 3]
    P_gt = Vt @ T_gt[:3, :3].T + T_gt[:3, 3]
    d, _ = cKDTree(P_gt).query(P_est)
    return float(d.mean())


def classify(outcome: str, *, in_bin: bool, found_iou: float | None, pose_err: tuple[float, float] | None,
             wrong_object_in_bin: bool = False, rotation_surface_err: float | None = None) -> str | None:
    """The failure class of one target (None: picked and in the bin) from the flow's outcome and the
    ground truth (the last find's mask IoU with the true visible mask, the box pose error).

    An axis error beyond :data:`POSE_WRONG_AXIS_DEG` makes the pose wrong unless
    ``rotation_surface_err`` (the centred ADD-S, :func:`surface_error`) shows the surfaces agree
    within :data:`SYMMETRY_SURFACE_M`: a turn about the object's own symmetry (a can about its axis)."""
    if in_bin:
        return None
    if outcome == "stopped":
        return "safety stop"
    if outcome == "not found":
        return "not found"
    if found_iou is not None and found_iou < 0.3:
        return "misidentified"
    if outcome == "rejected":
        return "pose rejected"
    if pose_err is not None:
        symmetric = rotation_surface_err is not None and rotation_surface_err <= SYMMETRY_SURFACE_M
        if pose_err[0] > POSE_WRONG_CENTRE_M or (pose_err[1] > POSE_WRONG_AXIS_DEG and not symmetric):
            return "pose wrong"
    if outcome in ("unreachable", "no grasp"):
        return "unreachable"
    if outcome == "collision":
        return "collision"
    if outcome == "placed" and wrong_object_in_bin:
        return "misidentified"
    return "slipped"  # not caught, dropped, or "placed" but not in the bin


__all__ = ["BIN_CENTRE", "DISTRACTORS", "FAILURE_CLASSES", "GRASPABLE", "SimCellHooks", "TrialObject", "TrialScene",
           "box_pose_error", "classify", "mask_iou", "reference_to_model", "surface_error",
           "distractor_pool", "graspable_pool", "graspable_pose", "setup_trial"]
