"""The simulated table scene: table, floor, ChArUco board, support props, objects, physics settling.

World frame: z up, table top at z = 0, robot base at the origin. The table spans
``TABLE_X`` x ``TABLE_Y``; scenes are laid out around :data:`SCENE_CENTRE`.

Settling runs in a fresh, collision-only pybullet client per scene (:func:`settle`), so the
resting poses depend only on the layout (deterministic for a seed, whatever was simulated
before); rendering uses a long-lived client whose bodies are only re-posed (:class:`RenderWorld`).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sinref_app.errors import SimulationError
from sinref_app.geometry.transforms import R_to_quat_xyzw, make_T, quat_xyzw_to_R
from sinref_app.sim.objects import ObjectAsset, _cache_dir

TABLE_X = (-0.25, 1.35)  # m, world x range of the table top
TABLE_Y = (-0.75, 0.75)
TABLE_THICKNESS = 0.04
FLOOR_Z = -0.75
SCENE_CENTRE = np.array([0.55, 0.0, 0.0])
PARK_POSITION = (50.0, 50.0, -20.0)  # far outside every view frustum

#: ChArUco board lying on the table (same layout as shared/data/calib/charuco_photos/board.json):
#: 5 x 7 squares of 40 mm, 20 mm markers, DICT_6X6_250. OpenCV board frame: origin at the top-left
#: chessboard corner, x right, y down, z into the board (so z points into the table here).
BOARD_SQUARES = (5, 7)
BOARD_SQUARE_M = 0.04
BOARD_MARKER_M = 0.02
BOARD_DICT = "DICT_6X6_250"


def charuco_board():
    """The simulated board as an OpenCV CharucoBoard."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, BOARD_DICT))
    return cv2.aruco.CharucoBoard(BOARD_SQUARES, BOARD_SQUARE_M, BOARD_MARKER_M, d)


def _write_quad_obj(folder: Path, name: str, corners: np.ndarray, texture_rgb: np.ndarray, cells: tuple[int, int] = (1, 1)
                    ) -> Path:
    """OBJ of one textured quad, split into ``cells`` (nu, nv) sub-quads. ``corners`` (4, 3): texture
    top-left, top-right, bottom-right, bottom-left in the body frame. The triangles face along
    (BL - TL) x (BR - TL).

    Large quads are tessellated because TinyRenderer rasterises a triangle's whole screen-space
    bounding box without clipping it to the viewport first: a table top made of two triangles costs
    ~100 ms per frame, a 24 x 24 grid a few ms.
    """
    import cv2

    folder.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(folder / f"{name}.png"), cv2.cvtColor(np.ascontiguousarray(texture_rgb), cv2.COLOR_RGB2BGR))
    nu, nv = cells
    TL, TR, BR, BL = (np.asarray(c, float) for c in corners)
    lines = [f"mtllib {name}.mtl", "usemtl m0"]
    for j in range(nv + 1):
        b = j / nv
        for i in range(nu + 1):
            a = i / nu
            P = (1 - a) * (1 - b) * TL + a * (1 - b) * TR + a * b * BR + (1 - a) * b * BL
            lines.append(f"v {P[0]:.6f} {P[1]:.6f} {P[2]:.6f}")
    for j in range(nv + 1):
        for i in range(nu + 1):
            lines.append(f"vt {i / nu:.6f} {1.0 - j / nv:.6f}")  # OBJ v points up the image
    for j in range(nv):
        for i in range(nu):
            tl = j * (nu + 1) + i + 1
            tr, bl = tl + 1, tl + nu + 1
            br = bl + 1
            lines.append(f"f {tl}/{tl} {bl}/{bl} {br}/{br}")
            lines.append(f"f {tl}/{tl} {br}/{br} {tr}/{tr}")
    (folder / f"{name}.obj").write_text("\n".join(lines) + "\n")
    (folder / f"{name}.mtl").write_text(f"newmtl m0\nKa 1 1 1\nKd 1 1 1\nmap_Kd {name}.png\n")
    return folder / f"{name}.obj"


def T_from_pose(pos, quat_xyzw) -> np.ndarray:
    return make_T(quat_xyzw_to_R(quat_xyzw), pos)


def pose_from_T(T: np.ndarray) -> tuple[list[float], list[float]]:
    return list(map(float, T[:3, 3])), list(map(float, R_to_quat_xyzw(T[:3, :3])))


@dataclass(frozen=True)
class Prop:
    """A static support box (wedge, block, shelf) for non-planar placements; pose T_prop2world."""

    half_extents: tuple[float, float, float]
    T_prop2world: np.ndarray
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0)


def add_table(client: int, *, texture_rgb: np.ndarray | None = None, folder: Path | None = None) -> int:
    """Static table (collision box + textured top quad); returns its body id."""
    import pybullet as p

    hx = (TABLE_X[1] - TABLE_X[0]) / 2
    hy = (TABLE_Y[1] - TABLE_Y[0]) / 2
    cx = (TABLE_X[1] + TABLE_X[0]) / 2
    cy = (TABLE_Y[1] + TABLE_Y[0]) / 2
    cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, TABLE_THICKNESS / 2], physicsClientId=client)
    vs = -1
    if texture_rgb is not None:
        folder = folder or Path(tempfile.mkdtemp(prefix="table_", dir=_cache_dir()))
        corners = np.array([[-hx, hy, 0], [hx, hy, 0], [hx, -hy, 0], [-hx, -hy, 0]], float)
        corners[:, 2] = TABLE_THICKNESS / 2
        obj = _write_quad_obj(folder, "table", corners, texture_rgb, cells=(32, 30))
        vs = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), physicsClientId=client)
    body = p.createMultiBody(0.0, cs, vs, basePosition=[cx, cy, -TABLE_THICKNESS / 2], physicsClientId=client)
    p.changeDynamics(body, -1, lateralFriction=0.9, restitution=0.05, physicsClientId=client)
    return body


def add_floor(client: int, folder: Path, rgb=(90, 84, 76)) -> int:
    """A large visual-only floor under the table (what the camera sees past the table edge)."""
    import pybullet as p

    h = 4.0
    corners = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
    obj = _write_quad_obj(folder, "floor", corners, np.full((4, 4, 3), rgb, np.uint8), cells=(40, 40))
    vs = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), physicsClientId=client)
    return p.createMultiBody(0.0, -1, vs, basePosition=[0.5, 0, FLOOR_Z], physicsClientId=client)


def board_image(px_per_square: int = 100) -> np.ndarray:
    """RGB texture of the board, exactly the board area (no margin)."""
    import cv2

    b = charuco_board()
    sx, sy = BOARD_SQUARES
    img = b.generateImage((sx * px_per_square, sy * px_per_square), marginSize=0, borderBits=1)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)


def board_pose_on_table(xy=(0.35, -0.35), yaw: float = 0.0) -> np.ndarray:
    """``T_board2world`` of a board lying face up on the table (board z points down into the table)."""
    c, s = np.cos(yaw), np.sin(yaw)
    ex = np.array([c, s, 0.0])
    ey = np.array([s, -c, 0.0])  # board y = image down; with z_board = -z_world this stays right-handed
    ez = np.cross(ex, ey)
    return make_T(np.stack([ex, ey, ez], 1), [xy[0], xy[1], 0.0008])


def add_board(client: int, T_board2world: np.ndarray, folder: Path | None = None) -> int:
    """The ChArUco board as a visual-only textured quad (0.8 mm above the table top)."""
    import pybullet as p

    folder = folder or Path(tempfile.mkdtemp(prefix="board_", dir=_cache_dir()))
    W = BOARD_SQUARES[0] * BOARD_SQUARE_M
    H = BOARD_SQUARES[1] * BOARD_SQUARE_M
    # corners in the board frame: texture TL (0,0), TR (W,0), BR (W,H), BL (0,H)
    corners = np.array([[0, 0, 0], [W, 0, 0], [W, H, 0], [0, H, 0]], float)
    # _write_quad_obj's winding (TL, BL, BR) has its normal along -z of the board frame, i.e. up
    obj = _write_quad_obj(folder, "board", corners, board_image(), cells=(5, 7))
    vs = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), physicsClientId=client)
    pos, q = pose_from_T(T_board2world)
    return p.createMultiBody(0.0, -1, vs, basePosition=pos, baseOrientation=q, physicsClientId=client)


def add_prop(client: int, prop: Prop, *, visual: bool = True, collision: bool = True) -> int:
    import pybullet as p

    cs = p.createCollisionShape(p.GEOM_BOX, halfExtents=list(prop.half_extents), physicsClientId=client) if collision else -1
    vs = p.createVisualShape(p.GEOM_BOX, halfExtents=list(prop.half_extents), rgbaColor=list(prop.rgba),
                             physicsClientId=client) if visual else -1
    pos, q = pose_from_T(prop.T_prop2world)
    body = p.createMultiBody(0.0, cs, vs, basePosition=pos, baseOrientation=q, physicsClientId=client)
    if collision:
        p.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=client)
    return body


# --------------------------------------------------------------------------------------------
# Physics settling


@dataclass
class Placement:
    """One object to drop: asset, requested placement kind, initial ``T_obj2world``, role."""

    asset: ObjectAsset
    kind: str  # "planar" | "inverted" | "tilted" | "leaning" | "stacked"
    T_init: np.ndarray
    role: str = "target"  # "target" (annotated) | "distractor"


@dataclass
class SettledObject:
    placement: Placement
    T_obj2world: np.ndarray
    planar: bool  # rests on the table in a pose it keeps with every other body removed
    supports: tuple[str, ...] = ()
    on_table: bool = True  # False if it fell off the table


@dataclass
class SettleResult:
    objects: list[SettledObject] = field(default_factory=list)
    steps: int = 0


def settle(placements: list[Placement], props: list[Prop], *, max_time_s: float = 3.0, dt: float = 1.0 / 240.0,
           lin_tol: float = 0.002, ang_tol: float = 0.02) -> SettleResult:
    """Drop the objects (in list order, all at once from their initial poses) and simulate until
    everything rests; returns resting poses and which body each object leans on.

    Runs in its own DIRECT client without visuals, so it is deterministic for its inputs.
    """
    import pybullet as p

    c = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=dt, numSolverIterations=60, deterministicOverlappingPairs=1,
                                    physicsClientId=c)
        table = add_table(c)
        prop_ids = [add_prop(c, pr, visual=False) for pr in props]
        bodies = []
        for pl in placements:
            pos, q = pose_from_T(pl.T_init)
            bodies.append(pl.asset.create_body(c, visual=False, position=pos, quat_xyzw=q))
        steps = 0
        n_max = int(max_time_s / dt)
        while steps < n_max:
            for _ in range(24):
                p.stepSimulation(physicsClientId=c)
            steps += 24
            if steps < 96:
                continue
            moving = False
            for b in bodies:
                v, w = p.getBaseVelocity(b, physicsClientId=c)
                if np.linalg.norm(v) > lin_tol or np.linalg.norm(w) > ang_tol:
                    pos, _ = p.getBasePositionAndOrientation(b, physicsClientId=c)
                    if pos[2] > FLOOR_Z:  # things falling to the floor do not count
                        moving = True
                        break
            if not moving:
                break
        names = {table: "table"}
        names.update({pid: f"prop{i}" for i, pid in enumerate(prop_ids)})
        names.update({b: f"obj{pl.asset.obj_id}" for b, pl in zip(bodies, placements)})
        res = SettleResult(steps=steps)
        for b, pl in zip(bodies, placements):
            pos, q = p.getBasePositionAndOrientation(b, physicsClientId=c)
            contacts = {names.get(cp[2], "?") for cp in p.getContactPoints(bodyA=b, physicsClientId=c)}
            T = T_from_pose(pos, q)
            c_w = T[:3, :3] @ pl.asset.hull_vertices.mean(0) + T[:3, 3]  # the origin may lie outside the object
            on_table = bool(TABLE_X[0] < c_w[0] < TABLE_X[1] and TABLE_Y[0] < c_w[1] < TABLE_Y[1] and c_w[2] > 0.0)
            planar = on_table and "table" in contacts and rests_alone(pl.asset, T)
            res.objects.append(SettledObject(pl, T, planar, tuple(sorted(contacts)), on_table))
        return res
    finally:
        p.disconnect(c)


def rests_alone(asset: ObjectAsset, T_obj2world: np.ndarray, *, time_s: float = 0.4, dt: float = 1.0 / 240.0,
                tol_m: float = 0.004, tol_deg: float = 3.0) -> bool:
    """True if the object keeps ``T_obj2world`` on the bare table (nothing else holding it up or
    tilting it): the physical meaning of a *planar* placement (resting on a face / stable pose)."""
    import pybullet as p

    c = p.connect(p.DIRECT)
    try:
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(fixedTimeStep=dt, numSolverIterations=60, physicsClientId=c)
        add_table(c)
        pos, q = pose_from_T(T_obj2world)
        b = asset.create_body(c, visual=False, position=pos, quat_xyzw=q)
        for _ in range(int(time_s / dt)):
            p.stepSimulation(physicsClientId=c)
        pos2, q2 = p.getBasePositionAndOrientation(b, physicsClientId=c)
        T2 = T_from_pose(pos2, q2)
        dR = T2[:3, :3].T @ T_obj2world[:3, :3]
        ang = np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1)))
        return bool(np.linalg.norm(T2[:3, 3] - T_obj2world[:3, 3]) < tol_m and ang < tol_deg)
    finally:
        p.disconnect(c)


# --------------------------------------------------------------------------------------------
# Render world


class RenderWorld:
    """A long-lived, visual-only pybullet client: table, floor, optional board, object bodies.

    Each object's visual shape (mesh + texture) loads once; scene bodies are created from it per
    scene and removed afterwards, so the renderer only rasterises what is in the scene.
    """

    def __init__(self, *, board: bool = True, table_texture: np.ndarray | None = None) -> None:
        import pybullet as p

        self.client = p.connect(p.DIRECT)
        self._folder = Path(tempfile.mkdtemp(prefix="world_", dir=_cache_dir()))
        tex = table_texture if table_texture is not None else np.full((8, 8, 3), 200, np.uint8)
        self.table = add_table(self.client, texture_rgb=tex, folder=self._folder)
        self.floor = add_floor(self.client, self._folder)
        self.T_board2world = board_pose_on_table()
        self.board = add_board(self.client, self.T_board2world, self._folder) if board else None
        self._visuals: dict[int, int] = {}
        self._objects: list[int] = []
        self._props: list[int] = []
        self._textures: dict[str, int] = {}

    def add_object(self, asset: ObjectAsset, T_obj2world: np.ndarray) -> int:
        """Add a visual-only body of ``asset`` at ``T_obj2world``; its mesh and texture load once."""
        import pybullet as p

        if asset.obj_id not in self._visuals:
            vs = p.createVisualShape(p.GEOM_MESH, fileName=str(asset.pybullet_obj()), physicsClientId=self.client)
            if vs < 0:
                raise SimulationError(f"pybullet could not load the visual mesh of {asset.name}")
            self._visuals[asset.obj_id] = vs
        pos, q = pose_from_T(T_obj2world)
        b = p.createMultiBody(0.0, -1, self._visuals[asset.obj_id], basePosition=pos, baseOrientation=q,
                              physicsClientId=self.client)
        self._objects.append(b)
        return b

    def clear_objects(self) -> None:
        """Remove every object body and prop of the current scene."""
        import pybullet as p

        for b in self._objects + self._props:
            p.removeBody(b, physicsClientId=self.client)
        self._objects, self._props = [], []

    @property
    def scene_bodies(self) -> list[int]:
        """Object and prop bodies of the current scene (the ones that can occlude)."""
        return self._objects + self._props

    def set_pose(self, body: int, T_obj2world: np.ndarray) -> None:
        import pybullet as p

        pos, q = pose_from_T(T_obj2world)
        p.resetBasePositionAndOrientation(body, pos, q, physicsClientId=self.client)

    def park(self, body: int) -> None:
        import pybullet as p

        p.resetBasePositionAndOrientation(body, PARK_POSITION, [0, 0, 0, 1], physicsClientId=self.client)

    def add_props(self, props: list[Prop]) -> list[int]:
        self._props += [add_prop(self.client, pr, collision=False) for pr in props]
        return list(self._props)

    def set_board_visible(self, visible: bool) -> None:
        if self.board is None:
            return
        if visible:
            self.set_pose(self.board, self.T_board2world)
        else:
            self.park(self.board)

    def set_table_texture(self, key: str, texture_rgb: np.ndarray) -> None:
        """Swap the table-top texture (loaded once per key)."""
        import cv2
        import pybullet as p

        if key not in self._textures:
            path = self._folder / f"tex_{key}.png"
            cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(texture_rgb), cv2.COLOR_RGB2BGR))
            tid = p.loadTexture(str(path), physicsClientId=self.client)
            if tid < 0:
                raise SimulationError(f"pybullet could not load texture {path}")
            self._textures[key] = tid
        p.changeVisualShape(self.table, -1, textureUniqueId=self._textures[key], physicsClientId=self.client)

    def close(self) -> None:
        import pybullet as p

        try:
            p.disconnect(self.client)
        except Exception:  # already disconnected
            pass
