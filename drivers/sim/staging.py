"""Scene set-up in the simulated cell for onboarding: an object standing on the board, and back.

Not robot motion: these teleport bodies (as an operator putting a part down) and let physics
settle them. Views of the board for the wrist camera come from :func:`board_view_pose` (a flange
pose; move there through :class:`sinref_app.drivers.safety.SafeRobot`), or, for benchmarks that
measure the annotator and not the arm, :func:`snapshot` renders the wrist camera at a given pose
exactly as :class:`sinref_app.drivers.sim.camera.SimCamera` does (same intrinsics, noise model).

Frames: world = robot base (z up); the cell's board is at ``cell.T_board2world`` (OpenCV board
frame, z into the table), present only when the cell URL has ``board=1`` (the default).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sinref_app.errors import SimulationError
from sinref_app.geometry.transforms import apply_T, invert_T, look_at, make_T, rotvec_to_R

#: the board quad lies 0.8 mm above the table top (sim.scene.add_board)
BOARD_TOP_Z = 0.0008
SETTLE_STEPS = 480  # 2 s of physics
#: where an object stands on the board by default: 7 cm towards the board's far edge from the robot
#: (world +x), so that most of the board stays visible around it from the robot's side
STAND_OFFSET_M = (0.07, 0.0)
#: the default annotation view: azimuth, elevation (deg), distance (m) of the wrist camera, looking
#: at the board centre shifted half-way to the object and 4 cm up
VIEW_AZIM_ELEV_DIST = (180.0, 65.0, 0.6)


def asset_for(cell, name: str):
    """The :class:`~sinref_app.sim.objects.ObjectAsset` of the cell's object ``name`` (from the cell's
    object list; objects added by hand need their asset passed explicitly)."""
    from sinref_app.sim.objects import load_asset, resolve_objects

    specs = resolve_objects(list(cell.config.objects))
    for spec in specs:
        if spec.name == name:
            return load_asset(spec)
    names = ", ".join(s.name for s in specs) or "none"
    raise SimulationError(f"no object named {name!r} in the simulated cell; its objects: {names}")


#: a standing pose may be at most this many times taller than its footprint's narrow side
MAX_TIP_RATIO = 3.2
#: a trial pose counts as standing if the settled object turned less than this (degrees)
MAX_SETTLE_TILT_DEG = 8.0


def standing_candidates(asset) -> list[np.ndarray]:
    """The six bbox-face-down rotations, smallest footprint first, tippy ones (height above
    :data:`MAX_TIP_RATIO` times the footprint's narrow side) last."""
    from sinref_app.sim.randomiser import face_down_rotation

    scored = []
    for f in range(6):
        R = face_down_rotation(f)
        P = asset.hull_vertices @ R.T
        ext = P.max(axis=0) - P.min(axis=0)
        tippy = ext[2] > MAX_TIP_RATIO * min(ext[0], ext[1])
        scored.append((tippy, round(float(ext[0] * ext[1]), 5), float(-(P[:, 2].min())), f, R))
    scored.sort(key=lambda x: x[:4])
    return [x[-1] for x in scored]


_STANDING: dict[tuple[int, str], np.ndarray] = {}


def standing_rotation(cell, name: str, asset) -> np.ndarray:
    """The first of :func:`standing_candidates` that stays as placed when it settles on the board
    (tried in the cell; remembered per cell and object)."""
    from sinref_app.geometry.transforms import rotation_error_deg

    key = (id(cell), name)
    if key not in _STANDING:
        cands = standing_candidates(asset)
        _STANDING[key] = cands[-1]
        for R in cands:
            T = _put(cell, name, asset, R, (0.0, 0.0), SETTLE_STEPS // 2)
            if rotation_error_deg(T[:3, :3], R) < MAX_SETTLE_TILT_DEG:
                _STANDING[key] = R
                break
    return _STANDING[key]


def _put(cell, name, asset, R, offset_m, settle_steps) -> np.ndarray:
    import pybullet as p

    from sinref_app.sim.randomiser import rest_height
    from sinref_app.sim.scene import pose_from_T

    target = board_centre_world(cell) + np.array([offset_m[0], offset_m[1], 0.0])
    c_model = asset.bbox_min + asset.bbox_size / 2
    pos = target - R @ c_model
    pos[2] = BOARD_TOP_Z + rest_height(asset, R) + 0.002
    body = cell.objects[name]
    with cell.lock:
        q = pose_from_T(make_T(R, pos))[1]
        p.resetBasePositionAndOrientation(body, pos.tolist(), q, physicsClientId=cell.client)
        p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cell.client)
    cell.step(settle_steps)
    return cell.object_pose(name)


def board_centre_world(cell) -> np.ndarray:
    from sinref_app.sim.scene import BOARD_SQUARE_M, BOARD_SQUARES

    if getattr(cell, "board", None) is None:
        raise SimulationError("the cell has no board (open it with board=1)")
    c = np.array([BOARD_SQUARES[0] * BOARD_SQUARE_M / 2, BOARD_SQUARES[1] * BOARD_SQUARE_M / 2, 0.0])
    return apply_T(cell.T_board2world, [c])[0]


def place_on_board(cell, name: str, yaw: float = 0.0, *, asset=None, offset_m=STAND_OFFSET_M,
                   settle_steps: int = SETTLE_STEPS) -> np.ndarray:
    """Stand object ``name`` on the board's centre (+ ``offset_m`` along world x, y), turned by
    ``yaw`` (rad) about the vertical, let it settle; returns its settled ``T_obj2world``."""
    asset = asset or asset_for(cell, name)
    if name not in cell.objects:
        raise SimulationError(f"no object named {name!r} in the cell")
    R = rotvec_to_R([0.0, 0.0, float(yaw)]) @ standing_rotation(cell, name, asset)
    return _put(cell, name, asset, R, offset_m, settle_steps)


def restore(cell, name: str, T_obj2world: np.ndarray, settle_steps: int = 60) -> None:
    """Put object ``name`` back at ``T_obj2world`` (e.g. where it stood before :func:`place_on_board`)."""
    import pybullet as p

    from sinref_app.sim.scene import pose_from_T

    body = cell.objects[name]
    pos, q = pose_from_T(np.asarray(T_obj2world, float))
    with cell.lock:
        p.resetBasePositionAndOrientation(body, pos, q, physicsClientId=cell.client)
        p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cell.client)
    cell.step(settle_steps)


def park(cell, name: str) -> None:
    """Move object ``name`` far out of every view (set-up only)."""
    from sinref_app.sim.scene import PARK_POSITION

    restore(cell, name, make_T(np.eye(3), PARK_POSITION), settle_steps=0)


def camera_pose_looking_at(target: np.ndarray, azim_deg: float, elev_deg: float, dist: float,
                           up=(-1.0, 0.0, 0.0)) -> np.ndarray:
    """``T_cam2world`` of a camera at ``dist`` from ``target`` seen from azimuth/elevation (deg);
    ``up`` = the world direction at the top of the image."""
    a, e = np.radians(azim_deg), np.radians(elev_deg)
    eye = np.asarray(target, float) + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return look_at(eye, target, up=up)


def annotation_target(cell) -> np.ndarray:
    """World point the default annotation view looks at (see :data:`VIEW_AZIM_ELEV_DIST`)."""
    return board_centre_world(cell) + np.array([STAND_OFFSET_M[0] / 2, STAND_OFFSET_M[1] / 2, 0.04])


def board_camera_pose(cell, azim_deg: float | None = None, elev_deg: float | None = None,
                      dist: float | None = None, target=None) -> np.ndarray:
    """``T_cam2world`` of the wrist camera looking at the board (defaults: :data:`VIEW_AZIM_ELEV_DIST`
    at :func:`annotation_target`)."""
    a0, e0, d0 = VIEW_AZIM_ELEV_DIST
    t = annotation_target(cell) if target is None else np.asarray(target, float)
    return camera_pose_looking_at(t, a0 if azim_deg is None else azim_deg, e0 if elev_deg is None else elev_deg,
                                  d0 if dist is None else dist)


def board_view_pose(cell, azim_deg: float | None = None, elev_deg: float | None = None,
                    dist: float | None = None, target=None) -> np.ndarray:
    """Flange pose (``T_flange2base``) whose wrist camera has :func:`board_camera_pose`; move there
    through :class:`sinref_app.drivers.safety.SafeRobot`."""
    from sinref_app.drivers.sim.cell import T_CAM2FLANGE

    return board_camera_pose(cell, azim_deg, elev_deg, dist, target) @ invert_T(T_CAM2FLANGE)


@dataclass(frozen=True)
class Snapshot:
    """A rendered wrist-camera frame: rgb uint8, depth metres (noisy like the sim L515), truth."""

    rgb: np.ndarray
    depth_m: np.ndarray
    seg: np.ndarray
    T_cam2world: np.ndarray
    intrinsics: object


def snapshot(cell, T_cam2world: np.ndarray, *, noise_seed: int = 0) -> Snapshot:
    """Render the cell from ``T_cam2world`` as the sim wrist camera would (same intrinsics, same
    depth noise model, quantised to its 0.25 mm unit)."""
    from sinref_app.drivers.sim.camera import DEPTH_UNIT_M
    from sinref_app.sim.depth_noise import DepthNoiseModel
    from sinref_app.sim.render import L515_COLOR_640x480, Light, render

    s = cell.config.image_scale
    intr = L515_COLOR_640x480 if s == 1.0 else L515_COLOR_640x480.scaled(s)
    with cell.lock:
        res = render(cell.client, intr, T_cam2world, light=Light(shadow=False))
    depth = res.depth_m
    if cell.config.depth_noise:
        depth = DepthNoiseModel().apply(depth, res.rgb, intr, np.random.default_rng([cell.config.seed, 55, noise_seed]))
    depth = np.round(depth / DEPTH_UNIT_M) * DEPTH_UNIT_M
    return Snapshot(res.rgb, depth, res.seg, np.asarray(T_cam2world, float), intr)


def staged_view(cell, name: str, yaw: float = 0.0, *, asset=None, noise_seed: int = 0, **view) -> tuple[Snapshot, np.ndarray]:
    """Stand ``name`` on the board (:func:`place_on_board`) and render the default annotation view
    (``view``: :func:`board_camera_pose` options). Returns ``(snapshot, T_obj2world)``."""
    T = place_on_board(cell, name, yaw, asset=asset)
    return snapshot(cell, board_camera_pose(cell, **view), noise_seed=noise_seed), T


def move_camera_to_board(url: str, *, name: str | None = None, yaw: float = 0.0, speed: float = 0.2) -> None:
    """Scene set-up for annotating from a ``sim://`` camera: optionally stand object ``name`` on
    the board, then move the wrist camera to the default annotation view THROUGH the safety layer
    (:class:`sinref_app.drivers.safety.SafeRobot`, the cell's workspace box)."""
    from sinref_app.drivers import sim
    from sinref_app.drivers.safety import Box, SafeRobot, SafetyLimits

    cell = sim.get_cell(url)
    if name is not None:
        place_on_board(cell, name, yaw)
    limits = SafetyLimits(workspace=Box((0.15, -0.55, 0.005), (0.9, 0.55, 0.8), "cell"),
                          tool_points=((0.0, 0.0, 0.0), tuple(cell.T_tcp2flange[:3, 3])))
    safe = SafeRobot(sim.open_robot(url), limits, assume_yes=True)
    safe.move_linear(board_view_pose(cell), speed, 1.0)
