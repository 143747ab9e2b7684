"""Headless end-to-end job on a cell: teach objects from one view each, find them again, grasp all.

Steps (every robot motion goes through :class:`sinref_app.drivers.safety.SafeRobot`):

1. **Teach**: from an oblique view, one RGB-D frame; each object becomes a reference record
   (written atomically to ``OUT/references/<name>``).
2. **Re-arrange** (simulated cell only): the objects are put down elsewhere, turned about the
   vertical on the same face, as parts arriving on a tray between teaching and production.
3. **Find**: from another viewpoint, one frame; each object's pose ``T_obj2cam`` is estimated and
   mapped into the robot base, ``T_obj2base = T_flange2base . T_cam2flange . T_obj2cam``.
4. **Grasp all**, nearest to the camera first: a top-down grasp at the estimated box centre, the
   fingers closing across the object's narrower horizontal side; lift, verify that the gripper
   still reports the object caught, put it down in a drop zone, open.

Stand-ins on ``sim://`` (said in the report): the teach-time annotation (pose + mask) comes from
the simulator's ground truth instead of the annotator, query masks from the renderer's
segmentation instead of an instance segmenter, and ``T_cam2flange`` from the cell's mount unless a
hand-eye calibration file is given. Estimation, geometry, safety and physics are the real ones.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sinref_app.errors import SinrefError
from sinref_app.geometry.transforms import apply_T, compose, invert_T, look_at, make_T, rotation_error_deg

DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # tool z pointing at the table


@dataclass
class ObjectReport:
    name: str
    estimated: bool = False
    score: float = 0.0
    rot_err_deg: float | None = None
    trans_err_mm: float | None = None
    grasp: str = "not tried"
    lifted_mm: float | None = None
    reason: str = ""


@dataclass
class DemoReport:
    objects: list[ObjectReport] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)
    stand_ins: list[str] = field(default_factory=list)
    safety_events: list[str] = field(default_factory=list)

    @property
    def grasped(self) -> int:
        return sum(o.grasp == "held" for o in self.objects)

    def to_json(self) -> dict:
        return {
            "grasped": self.grasped,
            "objects": [o.__dict__ for o in self.objects],
            "timings_s": self.timings_s,
            "stand_ins": self.stand_ins,
            "safety_events": self.safety_events,
        }


def _view_pose(cell, target: np.ndarray, azim_deg: float, elev_deg: float, dist: float, up=(-1.0, 0.0, 0.0)) -> np.ndarray:
    """Flange pose whose wrist camera looks at ``target`` from the given direction (``up``: the
    world direction that appears at the top of the image; the default, away from the robot, keeps
    the wrist in a comfortable configuration)."""
    from sinref_app.drivers.sim.cell import T_CAM2FLANGE

    a, e = np.radians(azim_deg), np.radians(elev_deg)
    eye = target + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    T_cam2world = look_at(eye, target, up=up)
    return T_cam2world @ invert_T(T_CAM2FLANGE)


#: teach views (azimuth, elevation in degrees, distance in m), tried in order until one is reachable
TEACH_VIEWS = ((180.0, 50.0, 0.42), (180.0, 60.0, 0.40), (165.0, 60.0, 0.38), (195.0, 60.0, 0.38), (180.0, 70.0, 0.40))


def _move_to_first_reachable(safe, poses: list[np.ndarray], speed: float) -> None:
    """Move to the first pose the arm can reach on a straight line (the check runs before motion)."""
    from sinref_app.errors import DeviceFaultError

    last: Exception | None = None
    for T in poses:
        try:
            safe.move_linear(T, speed, 1.0)
            return
        except DeviceFaultError as e:  # no IK solution: refused before anything moved
            last = e
            if safe.fault:
                safe.acknowledge_fault()
    raise DeviceFaultError(f"none of the {len(poses)} teach views is reachable: {last}")


def _rearrange(cell, names: list[str], seed: int) -> None:
    """Put the objects down again elsewhere on the table, turned about the vertical, on the same
    face (as parts arriving on a tray); scene set-up, not part of a grasp."""
    import pybullet as p

    from sinref_app.sim.scene import SCENE_CENTRE, pose_from_T

    rng = np.random.default_rng([seed, 2])
    placed: list[np.ndarray] = []
    with cell.lock:
        for name in names:
            T = cell.object_pose(name)
            for _ in range(200):  # keep 12 cm between object centres
                xy = SCENE_CENTRE[:2] - [0.05, 0.0] + rng.uniform(-0.13, 0.13, 2)
                if all(np.linalg.norm(xy - q) > 0.12 for q in placed):
                    break
            placed.append(xy)
            yaw = rng.uniform(-np.pi, np.pi)
            Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
            T_new = make_T(Rz @ T[:3, :3], [xy[0], xy[1], T[2, 3] + 0.005])
            pos, q = pose_from_T(T_new)
            body = cell.objects[name]
            p.resetBasePositionAndOrientation(body, pos, q, physicsClientId=cell.client)
            p.resetBaseVelocity(body, [0, 0, 0], [0, 0, 0], physicsClientId=cell.client)
    cell.step(480)


def run_grasp_demo(
    out: str | Path,
    url: str = "sim://demo?objects=ycb:009,ycb:010,lm:11&board=0",
    seed: int = 0,
    estimator_name: str = "geometric",
    confirm: Callable | None = None,
    assume_yes: bool = False,
    progress: Callable[[str], None] = print,
) -> DemoReport:
    """Run the job (see module docstring) on a simulated cell; returns the report."""
    from sinref_app.drivers import sim
    from sinref_app.drivers.safety import Box, SafeRobot, SafetyLimits
    from sinref_app.drivers.sim.cell import T_CAM2FLANGE
    from sinref_app.estimation.overlay import draw_pose_overlay
    from sinref_app.estimation.registry import make_estimator
    from sinref_app.io.atomic import atomic_write_image, atomic_write_json
    from sinref_app.io.reference import ReferenceRecord, save_reference
    from sinref_app.sim.scene import SCENE_CENTRE

    out = Path(out)
    report = DemoReport(stand_ins=[
        "teach annotation (pose + mask) from simulator ground truth (annotator not built yet)",
        "query masks from the renderer's segmentation (instance segmentation not built yet)",
        "T_cam2flange = the sim cell's camera mount (what a hand-eye calibration recovers)",
    ])
    t0 = time.perf_counter()
    cam, robot, gripper = sim.open_camera(url), sim.open_robot(url), sim.open_gripper(url)
    cell = sim.get_cell(url)
    from sinref_app.sim.objects import load_asset, resolve_objects

    names = list(cell.objects)
    if not names:
        raise SinrefError(f"the cell {url} has no objects to teach")
    assets = {a.name: a for a in (load_asset(s) for s in resolve_objects(list(cell.config.objects)))}
    limits = SafetyLimits(workspace=Box((0.15, -0.55, 0.005), (0.9, 0.55, 0.8), "cell"),
                          tool_points=((0.0, 0.0, 0.0), tuple(cell.T_tcp2flange[:3, 3])))
    safe = SafeRobot(robot, limits, confirm=confirm, assume_yes=assume_yes, on_event=report.safety_events.append)
    speed = 0.2  # m/s, below the reduced-speed cap
    cam.start()
    gripper.initialize()
    target = SCENE_CENTRE - [0.05, 0.0, 0.0]
    T_home = safe.T_flange2base()  # view changes pass through home: straight lines between far-apart
    # wrist orientations can leave the arm's reachable set

    # 1. teach -------------------------------------------------------------------------------
    progress("teach: one reference view per object, centred on it")
    references: dict[str, ReferenceRecord] = {}
    for name in names:
        # the operator's teach view: oblique, from the robot's side, centred on the object
        centre = cell.object_pose(name)[:3, 3] * [1.0, 1.0, 0.0]
        _move_to_first_reachable(safe, [_view_pose(cell, centre, az, el, d) for az, el, d in TEACH_VIEWS], speed)
        frame = cam.get_frame()
        truth = cam.last_truth
        mask = truth.seg == cell.objects[name]
        asset = assets[name]
        if mask.sum() < 50:
            report.objects.append(ObjectReport(name, reason="not visible in the teach view"))
            continue
        rec = ReferenceRecord(
            name=name, rgb=frame.rgb, depth_m=frame.depth_m, mask=mask, intrinsics=frame.intrinsics,
            T_obj2cam=invert_T(truth.T_cam2world) @ cell.object_pose(name), box_size_m=asset.bbox_size,
            box_center_m=asset.bbox_min + asset.bbox_size / 2, notes="taught in the simulated cell",
        )
        save_reference(rec, out / "references" / name)
        atomic_write_image(out / "references" / f"{name}_teach.png", frame.rgb)
        references[name] = rec
        safe.move_linear(T_home, speed, 1.0)
    report.timings_s["teach"] = time.perf_counter() - t0

    # 2. re-arrange ----------------------------------------------------------------------------
    _rearrange(cell, names, seed)

    # 3. find ----------------------------------------------------------------------------------
    t1 = time.perf_counter()
    progress("find: estimate every taught object from a new viewpoint")
    safe.move_linear(T_home, speed, 1.0)
    safe.move_linear(_view_pose(cell, target, 150.0, 75.0, 0.5, up=(0.0, 0.0, 1.0)), speed, 1.0)
    frame = cam.get_frame()
    truth = cam.last_truth
    T_flange2base = safe.T_flange2base()
    estimator = make_estimator(estimator_name)
    found: list[tuple[float, str, np.ndarray]] = []
    overlay = frame.rgb.copy()
    for name, rec in references.items():
        rep = ObjectReport(name)
        report.objects.append(rep)
        mask = truth.seg == cell.objects[name]
        if mask.sum() < 50:
            rep.reason = "not visible in the find view"
            continue
        est = estimator.estimate(rec, frame.rgb, frame.depth_m, frame.intrinsics, mask)
        if not est.ok:
            rep.reason = est.reason
            continue
        T_obj2base = compose(T_flange2base, T_CAM2FLANGE, est.T_obj2cam)
        T_gt = cell.object_pose(name)
        rep.estimated, rep.score = True, float(est.score)
        rep.rot_err_deg = rotation_error_deg(T_obj2base[:3, :3], T_gt[:3, :3])
        rep.trans_err_mm = float(np.linalg.norm(apply_T(T_obj2base, [rec.box_center_m])[0] - apply_T(T_gt, [rec.box_center_m])[0]) * 1000)
        pts, _ = rec.cloud_obj()
        overlay = draw_pose_overlay(overlay, frame.intrinsics, est.T_obj2cam, pts, rec.box_size_m, rec.box_center_m)
        found.append((float(apply_T(est.T_obj2cam, [rec.box_center_m])[0, 2]), name, T_obj2base))
    atomic_write_image(out / "find_overlay.png", overlay)
    report.timings_s["find"] = time.perf_counter() - t1

    # 4. grasp all, nearest first ----------------------------------------------------------------
    t2 = time.perf_counter()
    safe.move_linear(T_home, speed, 1.0)
    by_name = {o.name: o for o in report.objects}
    drop = np.array([0.35, -0.4, 0.0])
    for k, (_, name, T_obj2base) in enumerate(sorted(found)):
        rep = by_name[name]
        rec = references[name]
        progress(f"grasp {name}")
        try:
            rep.grasp, rep.lifted_mm = _grasp_one(cell, safe, gripper, name, rec, T_obj2base, drop + [0.0, 0.1 * k, 0.0], speed)
        except SinrefError as e:
            rep.grasp, rep.reason = "failed", str(e)
            if safe.fault:  # the safety layer stopped the arm; the operator's "acknowledge" in the app
                safe.acknowledge_fault()
            gripper.open()
            try:  # retreat straight up, then home, before the next object
                up = safe.T_flange2base()
                up[2, 3] += 0.1
                safe.move_linear(up, 0.1, 1.0)
                safe.move_linear(T_home, speed, 1.0)
            except SinrefError as e2:
                report.safety_events.append(f"stopped the job: cannot retreat after a failed grasp ({e2})")
                break
    report.timings_s["grasp"] = time.perf_counter() - t2
    atomic_write_json(out / "report.json", report.to_json())
    return report


def _grasp_one(cell, safe, gripper, name: str, rec, T_obj2base: np.ndarray, drop: np.ndarray, speed: float) -> tuple[str, float]:
    """Top-down grasp at the estimated box centre; returns (outcome, lift of the object in mm)."""
    from sinref_app.drivers.interfaces import GripState

    centre = apply_T(T_obj2base, [rec.box_center_m])[0]
    # fingers close across the narrower horizontal extent of the (estimated) box
    axes = T_obj2base[:3, :3]
    horiz = [(i, np.linalg.norm(axes[:2, i])) for i in range(3)]
    cand = sorted(horiz, key=lambda x: -x[1])[:2]
    close_axis = min(cand, key=lambda x: rec.box_size_m[x[0]])[0]
    width = float(rec.box_size_m[close_axis])
    if width > 0.075:
        return "skipped: wider than the 80 mm stroke", 0.0
    d = axes[:2, close_axis] / np.linalg.norm(axes[:2, close_axis])
    finger_dir_tcp = _finger_axis_in_tcp(cell)
    # rotate the tool about its (downward) z so that its finger axis lies along d
    yaw = np.arctan2(d[1], d[0]) - np.arctan2((DOWN @ finger_dir_tcp)[1], (DOWN @ finger_dir_tcp)[0])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
    grasp_z = max(centre[2], 0.02)
    T_tcp = make_T(Rz @ DOWN, [centre[0], centre[1], grasp_z])
    T_fl = T_tcp @ invert_T(cell.T_tcp2flange)
    above = T_fl.copy()
    above[2, 3] += 0.15
    z0 = float(cell.object_pose(name)[2, 3])
    gripper.open()
    safe.move_linear(above, speed, 1.0)
    safe.move_linear(T_fl, 0.1, 1.0)
    state = gripper.close(force=0.6).state
    safe.move_linear(above, 0.1, 1.0)
    held = gripper.status().state is GripState.OBJECT_CAUGHT and state is GripState.OBJECT_CAUGHT
    lifted = (float(cell.object_pose(name)[2, 3]) - z0) * 1000
    place = make_T(T_fl[:3, :3], [drop[0], drop[1], T_fl[2, 3] + 0.02])
    place_above = place.copy()
    place_above[2, 3] += 0.1
    safe.move_linear(place_above, speed, 1.0)
    gripper.open()
    cell.step(120)
    return ("held" if held and lifted > 50 else "missed"), lifted


def _finger_axis_in_tcp(cell) -> np.ndarray:
    """Unit direction between the two fingertips in the TCP frame (what the fingers close along)."""
    from sinref_app.drivers.sim.cell import FINGER_JOINTS, TCP_LINK

    T_tcp = cell.link_pose(TCP_LINK)
    a = invert_T(T_tcp) @ cell.link_pose(FINGER_JOINTS[0])
    b = invert_T(T_tcp) @ cell.link_pose(FINGER_JOINTS[1])
    v = a[:3, 3] - b[:3, 3]
    return v / np.linalg.norm(v)
