"""The simulated robot cell: one pybullet client shared by the sim camera, robot and gripper.

Stand-ins (documented on purpose)
---------------------------------
- Arm: the **Franka Panda** from ``pybullet_data`` (7 axes) stands in for the **MOTOMAN-MH12**.
  The MH12's reach (:data:`MH12_REACH_M` = 1.44 m) is kept as a parameter; the effective limit is
  ``min(reach_m, PANDA_REACH_M)`` because the stand-in arm is smaller (0.855 m).
- Gripper: the Panda's two prismatic fingers stand in for the **DH PGI-140-80**: the same 80 mm
  total stroke (2 x 40 mm) and the PGI's force range, 20-100 % of :data:`PGI_MAX_FORCE_N` = 140 N
  (the force register's range), applied as each finger motor's force limit.
- Camera: an L515-like RGB-D camera (640x480, :data:`~sinref_app.sim.render.L515_COLOR_640x480`,
  :class:`~sinref_app.sim.depth_noise.DepthNoiseModel`) rigidly mounted on the flange at
  :data:`T_CAM2FLANGE` (eye-in-hand; the ground truth a hand-eye calibration must recover).

Frames: world = robot base frame (z up, the base stands on the table top z = 0). The flange is
``panda_link8``; the TCP is ``panda_grasptarget`` (between the fingertips).

Physics runs at 240 Hz and only advances while something moves (robot or gripper commands or
:meth:`SimCell.step`); all pybullet calls go through :attr:`SimCell.lock` so the three devices
can be used from different threads.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np

from sinref_app.errors import SimulationError
from sinref_app.geometry.transforms import invert_T, make_T, rotvec_to_R
from sinref_app.sim.scene import (
    SCENE_CENTRE,
    T_from_pose,
    add_board,
    add_floor,
    add_table,
    board_pose_on_table,
    pose_from_T,
)

MH12_REACH_M = 1.44
PANDA_REACH_M = 0.855
PGI_STROKE_M = 0.080
PGI_MAX_FORCE_N = 140.0
PGI_MIN_FORCE_FRACTION = 0.2  # the DH force register accepts 20-100 %
PGI_MAX_FINGER_SPEED_M_S = 0.05  # 40 mm per finger in ~0.8 s at 100 % speed

ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
FLANGE_LINK = 7
TCP_LINK = 11
HOME_JOINTS = (0.0, -0.35, 0.0, -2.3, 0.0, 1.95, 0.785)
DT = 1.0 / 240.0

#: the Panda hand is mounted on the flange turned -45 degrees about the tool axis
T_HAND2FLANGE = make_T(rotvec_to_R([0.0, 0.0, -np.pi / 4]), [0.0, 0.0, 0.0])
#: eye-in-hand camera: 7.5 cm beside the tool axis (hand x, across the finger motion), 1 cm behind
#: the flange plane, image x along the finger motion, looking along the tool axis tilted 10 degrees
#: towards it so the fingertips' workspace is centred in view
T_CAM2HAND = make_T(rotvec_to_R([0.0, 0.0, np.pi / 2]) @ rotvec_to_R([np.radians(-10.0), 0.0, 0.0]),
                    [0.075, 0.0, -0.01])
T_CAM2FLANGE = T_HAND2FLANGE @ T_CAM2HAND


@dataclass(frozen=True)
class CellConfig:
    """Options of a cell, from the ``sim://NAME?key=value`` URL."""

    name: str = "default"
    seed: int = 0
    objects: tuple[str, ...] = ("ycb:003_cracker_box", "ycb:005_tomato_soup_can", "ycb:009_gelatin_box")
    board: bool = True
    image_scale: float = 1.0
    reach_m: float = MH12_REACH_M
    depth_noise: bool = True
    max_force_n: float = PGI_MAX_FORCE_N  # gripper force at 100 % (the stroke is the fingers' 80 mm)
    #: arm motion paced to wall-clock time at this factor (1 = real time); 0 = as fast as the CPU allows
    realtime: float = 0.0

    @classmethod
    def from_url(cls, url: str) -> "CellConfig":
        u = urlsplit(url)
        if u.scheme != "sim":
            raise SimulationError(f"{url!r} is not a sim:// URL")
        q = {k: v[-1] for k, v in parse_qs(u.query).items()}
        name = (u.netloc + u.path).strip("/") or "default"
        kw: dict = {"name": name}
        try:
            if "seed" in q:
                kw["seed"] = int(q["seed"])
            if "objects" in q:
                kw["objects"] = tuple(t for t in q["objects"].split(",") if t and t != "none")
            if "board" in q:
                kw["board"] = q["board"] not in ("0", "false", "no")
            if "scale" in q:
                kw["image_scale"] = float(q["scale"])
            if "reach" in q:
                kw["reach_m"] = float(q["reach"])
            if "noise" in q:
                kw["depth_noise"] = q["noise"] not in ("0", "false", "no")
            if "force" in q:
                kw["max_force_n"] = float(q["force"])
            if "realtime" in q:
                kw["realtime"] = max(0.0, float(q["realtime"]))
        except ValueError as e:
            raise SimulationError(f"bad option in {url!r}: {e}") from e
        return cls(**kw)


class SimCell:
    """Table, board, objects, Panda arm with fingers and the wrist camera in one pybullet client."""

    def __init__(self, config: CellConfig | None = None) -> None:
        import pybullet as p
        import pybullet_data

        self.config = config or CellConfig()
        self.lock = threading.RLock()
        self.client = p.connect(p.DIRECT)
        c = self.client
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=DT, numSolverIterations=150, physicsClientId=c)
        import tempfile

        from sinref_app.sim.objects import _cache_dir
        from sinref_app.sim.randomiser import table_texture

        self._folder = Path(tempfile.mkdtemp(prefix="cell_", dir=_cache_dir()))
        rng = np.random.default_rng([self.config.seed, 99])
        self.table = add_table(c, texture_rgb=table_texture(rng), folder=self._folder)
        add_floor(c, self._folder)
        self.T_board2world = board_pose_on_table((0.3, -0.2), 0.0)
        self.board = add_board(c, self.T_board2world, self._folder) if self.config.board else None
        self.robot = p.loadURDF(str(Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"),
                                basePosition=[0, 0, 0], useFixedBase=True, physicsClientId=c,
                                flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT)
        for j in FINGER_JOINTS:
            p.changeDynamics(self.robot, j, lateralFriction=1.2, spinningFriction=0.01, frictionAnchor=1,
                             physicsClientId=c)
        self.sim_time = 0.0
        self.objects: dict[str, int] = {}
        self.reset_robot(HOME_JOINTS)
        self.T_tcp2flange = invert_T(self.link_pose(FLANGE_LINK)) @ self.link_pose(TCP_LINK)
        if self.config.objects:
            self._add_default_objects()

    # -- bodies --------------------------------------------------------------------------------

    def _add_default_objects(self) -> None:
        from sinref_app.sim.objects import load_asset, resolve_objects
        from sinref_app.sim.randomiser import LayoutConfig, sample_layout

        rng = np.random.default_rng([self.config.seed, 1])
        assets = [load_asset(s) for s in resolve_objects(list(self.config.objects))]
        placements, _ = sample_layout(rng, assets, [], LayoutConfig(radius_m=0.15, clutter=0.0),
                                      centre=SCENE_CENTRE - [0.05, 0.0, 0.0])
        for pl in placements:
            self.add_asset(pl.asset, pl.T_init, name=pl.asset.name)
        self.step(240)

    def add_asset(self, asset, T_obj2world: np.ndarray, *, name: str | None = None) -> int:
        """A dynamic object (visual mesh + convex collision hull) at ``T_obj2world``."""
        with self.lock:
            pos, q = pose_from_T(T_obj2world)
            b = asset.create_body(self.client, position=pos, quat_xyzw=q)
            self.objects[name or asset.name] = b
            return b

    def add_box(self, name: str, size_m, T_obj2world: np.ndarray, *, mass_kg: float = 0.15,
                rgba=(0.85, 0.35, 0.2, 1.0), friction: float = 1.0) -> int:
        """A dynamic box-shaped object of ``size_m`` (x, y, z) at ``T_obj2world``."""
        import pybullet as p

        with self.lock:
            half = [s / 2 for s in size_m]
            cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
            vs = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=list(rgba), physicsClientId=self.client)
            pos, q = pose_from_T(T_obj2world)
            b = p.createMultiBody(mass_kg, cs, vs, basePosition=pos, baseOrientation=q, physicsClientId=self.client)
            p.changeDynamics(b, -1, lateralFriction=friction, spinningFriction=0.01, physicsClientId=self.client)
            self.objects[name] = b
            return b

    def object_pose(self, name: str) -> np.ndarray:
        """``T_obj2world`` of a named object."""
        import pybullet as p

        with self.lock:
            if name not in self.objects:
                raise SimulationError(f"no object named {name!r} in the cell (have: {', '.join(self.objects)})")
            pos, q = p.getBasePositionAndOrientation(self.objects[name], physicsClientId=self.client)
            return T_from_pose(pos, q)

    # -- robot state -------------------------------------------------------------------------

    def reset_robot(self, joints) -> None:
        """Teleport the arm (setup only, never during a task) and hold it there; fingers open."""
        import pybullet as p

        with self.lock:
            for j, v in zip(ARM_JOINTS, joints):
                p.resetJointState(self.robot, j, float(v), physicsClientId=self.client)
            for j in FINGER_JOINTS:
                p.resetJointState(self.robot, j, PGI_STROKE_M / 2, physicsClientId=self.client)
            self.arm_targets = np.asarray(joints, float).copy()
            self.finger_target = PGI_STROKE_M / 2
            self.finger_force_n = 0.5 * PGI_MAX_FORCE_N
            self.finger_speed = PGI_MAX_FINGER_SPEED_M_S
            self._apply_motors()

    def _apply_motors(self) -> None:
        import pybullet as p

        c = self.client
        p.setJointMotorControlArray(self.robot, list(ARM_JOINTS), p.POSITION_CONTROL,
                                    targetPositions=list(self.arm_targets), forces=[87.0] * 4 + [12.0] * 3,
                                    positionGains=[0.3] * 7, physicsClientId=c)
        for j in FINGER_JOINTS:
            p.setJointMotorControl2(self.robot, j, p.POSITION_CONTROL, targetPosition=self.finger_target,
                                    force=self.finger_force_n, maxVelocity=self.finger_speed, positionGain=0.3,
                                    physicsClientId=c)

    def joints(self) -> np.ndarray:
        import pybullet as p

        with self.lock:
            return np.array([s[0] for s in p.getJointStates(self.robot, list(ARM_JOINTS), physicsClientId=self.client)])

    def finger_positions(self) -> np.ndarray:
        import pybullet as p

        with self.lock:
            return np.array([s[0] for s in p.getJointStates(self.robot, list(FINGER_JOINTS), physicsClientId=self.client)])

    def finger_velocities(self) -> np.ndarray:
        import pybullet as p

        with self.lock:
            return np.array([s[1] for s in p.getJointStates(self.robot, list(FINGER_JOINTS), physicsClientId=self.client)])

    def link_pose(self, link: int) -> np.ndarray:
        """``T_link2world`` of a Panda link (URDF link frame)."""
        import pybullet as p

        with self.lock:
            s = p.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.client)
            return T_from_pose(s[4], s[5])

    def T_flange2base(self) -> np.ndarray:
        return self.link_pose(FLANGE_LINK)

    def T_cam2world(self) -> np.ndarray:
        return self.T_flange2base() @ T_CAM2FLANGE

    def finger_contacts(self) -> list[set[int]]:
        """Bodies (other than the robot and the table) each finger touches."""
        import pybullet as p

        with self.lock:
            out = []
            for j in FINGER_JOINTS:
                cps = p.getContactPoints(bodyA=self.robot, linkIndexA=j, physicsClientId=self.client)
                out.append({cp[2] for cp in cps if cp[2] not in (self.robot, self.table)})
            return out

    @property
    def effective_reach_m(self) -> float:
        return min(self.config.reach_m, PANDA_REACH_M)

    # -- time ----------------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance physics by ``n`` steps of :data:`DT` seconds."""
        import pybullet as p

        with self.lock:
            self._apply_motors()
            for _ in range(int(n)):
                p.stepSimulation(physicsClientId=self.client)
            self.sim_time += n * DT

    def close(self) -> None:
        import pybullet as p

        with self.lock:
            try:
                p.disconnect(self.client)
            except Exception:  # already gone
                pass


_CELLS: dict[tuple, SimCell] = {}
_CELLS_LOCK = threading.Lock()


def cell_key(url: str) -> tuple:
    cfg = CellConfig.from_url(url)
    return (cfg.name, cfg.seed, cfg.objects, cfg.board, cfg.image_scale, cfg.reach_m, cfg.depth_noise, cfg.max_force_n, cfg.realtime)


def get_cell(url: str = "sim://") -> SimCell:
    """The one cell for ``url`` (created on first use); camera, robot and gripper share it."""
    key = cell_key(url)
    with _CELLS_LOCK:
        if key not in _CELLS:
            _CELLS[key] = SimCell(CellConfig.from_url(url))
        return _CELLS[key]


def close_cell(url: str = "sim://") -> None:
    """Disconnect and forget the cell of ``url`` (the next ``get_cell`` builds a fresh one)."""
    key = cell_key(url)
    with _CELLS_LOCK:
        cell = _CELLS.pop(key, None)
    if cell is not None:
        cell.close()
