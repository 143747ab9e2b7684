"""Simulated robot (``Robot`` protocol): the Panda stand-in of the MOTOMAN-MH12, moved by IK.

``move_linear`` follows a straight Cartesian line of the flange (waypoints every 5 mm / 3 deg, each
solved by pybullet's IK on a kinematic twin so the simulated arm is never teleported) at ``speed``
m/s; joint motors track the interpolated targets while physics runs, so a held object is carried
by friction only. ``move_joints`` interpolates in joint space at ``speed`` rad/s.
Targets beyond the reach (``min(MH12 reach parameter, Panda reach)`` from the shoulder) raise
:class:`~sinref_app.errors.SafetyViolation`; poses IK cannot reach raise
:class:`~sinref_app.errors.DeviceFaultError`.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.drivers.interfaces import RobotMode, RobotStatus
from sinref_app.drivers.sim.cell import ARM_JOINTS, DT, FLANGE_LINK, SimCell
from sinref_app.errors import CollisionError, DeviceFaultError, DeviceTimeoutError, SafetyViolation, UnreachableError
from sinref_app.geometry.transforms import R_to_quat_xyzw, check_T, make_T, rotation_angle
from sinref_app.sim.scene import T_from_pose

SHOULDER_Z = 0.333  # Panda joint-2 height above the base (m)
POS_TOL_M = 0.002
ROT_TOL_RAD = np.radians(0.5)


class _IkTwin:
    """A kinematic copy of the arm in its own pybullet client, used only to solve IK."""

    def __init__(self) -> None:
        import pybullet as p
        import pybullet_data

        self.client = p.connect(p.DIRECT)
        self.robot = p.loadURDF(str(Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"),
                                useFixedBase=True, physicsClientId=self.client)
        info = [p.getJointInfo(self.robot, j, physicsClientId=self.client) for j in ARM_JOINTS]
        self.lower = [i[8] for i in info]
        self.upper = [i[9] for i in info]

    def fk(self, q) -> np.ndarray:
        import pybullet as p

        for j, v in zip(ARM_JOINTS, q):
            p.resetJointState(self.robot, j, float(v), physicsClientId=self.client)
        s = p.getLinkState(self.robot, FLANGE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return T_from_pose(s[4], s[5])

    def solve(self, T_target: np.ndarray, seed) -> np.ndarray | None:
        """Joint angles putting the flange at ``T_target`` (near ``seed``), or None."""
        import pybullet as p

        q = np.asarray(seed, float).copy()
        pos = list(map(float, T_target[:3, 3]))
        quat = list(map(float, R_to_quat_xyzw(T_target[:3, :3])))
        ranges = [u - l for l, u in zip(self.lower, self.upper)]
        for _ in range(30):
            self.fk(q)
            sol = p.calculateInverseKinematics(
                self.robot, FLANGE_LINK, pos, quat, lowerLimits=self.lower, upperLimits=self.upper,
                jointRanges=ranges, restPoses=list(q), maxNumIterations=200, residualThreshold=1e-6,
                physicsClientId=self.client)
            q = np.clip(np.asarray(sol[:7], float), self.lower, self.upper)
            T = self.fk(q)
            if (np.linalg.norm(T[:3, 3] - T_target[:3, 3]) < 1e-4
                    and rotation_angle(T[:3, :3].T @ T_target[:3, :3]) < 1e-3):
                return q
        T = self.fk(q)
        if np.linalg.norm(T[:3, 3] - T_target[:3, 3]) < POS_TOL_M and rotation_angle(T[:3, :3].T @ T_target[:3, :3]) < ROT_TOL_RAD:
            return q
        return None


def _slerp(R0: np.ndarray, R1: np.ndarray, s: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation, Slerp

    return Slerp([0.0, 1.0], Rotation.from_matrix([R0, R1]))([s]).as_matrix()[0]


class SimRobot:
    """Robot protocol on a :class:`SimCell` (Franka Panda standing in for the MOTOMAN-MH12)."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        self._ik = _IkTwin()
        self._servo = True
        self._moving = False
        self._alarms: list[BaseException] = []  # the errors that stopped the arm, newest last
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None

    # -- state ---------------------------------------------------------------------------------

    def T_flange2base(self) -> NDArray[np.float64]:
        return self.cell.T_flange2base()

    def joints(self) -> NDArray[np.float64]:
        return self.cell.joints()

    def status(self) -> RobotStatus:
        return RobotStatus(self.T_flange2base(), self.joints(), RobotMode.REMOTE, self._servo, self._moving,
                           tuple(str(a) for a in self._alarms), {"sim_time_s": self.cell.sim_time,
                                                 "stand_in": "Franka Panda (pybullet_data) for MOTOMAN-MH12",
                                                 "reach_m": self.cell.effective_reach_m})

    # -- motion --------------------------------------------------------------------------------

    def _check_ready(self) -> None:
        if not self._servo:
            raise SafetyViolation("servo power is off; switch it on before moving")
        if self._alarms:
            raise DeviceFaultError(f"robot alarm active: {self._alarms[-1]}; reset alarms first")
        if self._moving:
            raise SafetyViolation("robot is already moving")

    def _check_reach(self, T: np.ndarray) -> None:
        d = float(np.linalg.norm(T[:3, 3] - np.array([0.0, 0.0, SHOULDER_Z])))
        if d > self.cell.effective_reach_m:
            raise UnreachableError(f"target {np.round(T[:3, 3], 3).tolist()} m is {d:.3f} m from the shoulder, beyond"
                                  f" the reach of {self.cell.effective_reach_m:.3f} m")

    def move_linear(self, T_flange2base: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        T_goal = check_T(T_flange2base)
        if not (speed > 0 and accel > 0):
            raise ValueError(f"speed and accel must be positive, got {speed}, {accel}")
        self._check_ready()
        self._stop.clear()  # a stop from here on (the path is solved first) halts this move
        self._check_reach(T_goal)
        T0 = self.T_flange2base()
        dist = float(np.linalg.norm(T_goal[:3, 3] - T0[:3, 3]))
        ang = rotation_angle(T0[:3, :3].T @ T_goal[:3, :3])
        n = max(1, int(np.ceil(max(dist / 0.005, ang / np.radians(3.0)))))
        q = self.joints()
        path = []
        for k in range(1, n + 1):
            s = k / n
            Tk = make_T(_slerp(T0[:3, :3], T_goal[:3, :3], s), (1 - s) * T0[:3, 3] + s * T_goal[:3, 3])
            qk = self._ik.solve(Tk, q)
            if qk is None:
                raise UnreachableError(f"no inverse-kinematics solution along the line to {np.round(T_goal[:3, 3], 3).tolist()}")
            path.append(qk)
            q = qk
        duration = max(dist / speed, ang / (speed * 4.0), 2 * np.sqrt(max(dist, 1e-9) / accel))
        self._run(np.array(path), duration, T_goal, wait, timeout_s)

    def move_joints(self, joints_rad: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        q_goal = np.asarray(joints_rad, float).reshape(7)
        if not (speed > 0 and accel > 0):
            raise ValueError(f"speed and accel must be positive, got {speed}, {accel}")
        self._check_ready()
        self._stop.clear()  # a stop from here on halts this move
        if np.any(q_goal < np.array(self._ik.lower) - 1e-6) or np.any(q_goal > np.array(self._ik.upper) + 1e-6):
            raise UnreachableError("joint target outside the joint limits")
        q0 = self.joints()
        T_goal = self._ik.fk(q_goal)
        self._check_reach(T_goal)
        delta = float(np.abs(q_goal - q0).max())
        n = max(1, int(np.ceil(delta / 0.02)))
        path = np.array([q0 + (q_goal - q0) * (k / n) for k in range(1, n + 1)])
        self._run(path, max(delta / speed, 2 * np.sqrt(max(delta, 1e-9) / accel)), T_goal, wait, timeout_s)

    def _run(self, path: np.ndarray, duration: float, T_goal: np.ndarray, wait: bool, timeout_s: float) -> None:
        # the stop flag was cleared when the move was accepted: a stop that arrived while its path
        # was being solved is kept, and the move ends before the arm moves (_execute checks it first)
        self._moving = True
        self._error = None
        if wait:
            try:
                self._execute(path, duration, T_goal, timeout_s)
            finally:
                self._moving = False
            return

        def bg() -> None:
            try:
                self._execute(path, duration, T_goal, timeout_s)
            except BaseException as e:  # reported through status().alarms
                self._error = e
                self._alarms.append(e)
            finally:
                self._moving = False

        self._thread = threading.Thread(target=bg, name="sim-robot-motion", daemon=True)
        self._thread.start()

    def _execute(self, path: np.ndarray, duration: float, T_goal: np.ndarray, timeout_s: float) -> None:
        cell = self.cell
        steps = max(1, int(np.ceil(duration / DT)))
        t_start = cell.sim_time
        full = np.vstack([cell.joints()[None], path])
        last = len(full) - 1
        rt = float(cell.config.realtime)
        w0 = time.monotonic()
        # piecewise-linear joint targets along the path, time-parameterised over `duration`
        for i in range(steps):
            if self._stop.is_set():
                with cell.lock:
                    cell.arm_targets = cell.joints()
                    cell.step(1)
                return
            s = (i + 1) / steps * last
            k = min(int(np.floor(s)), last - 1)
            frac = s - k
            with cell.lock:
                cell.arm_targets = full[k] + (full[k + 1] - full[k]) * frac
                cell.step(1)
            if rt > 0:  # paced like a real arm (a STOP test can catch it mid-move on any machine)
                lag = w0 + (i + 1) * DT / rt - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
        with cell.lock:
            cell.arm_targets = path[-1].copy()
        # settle onto the final target
        while cell.sim_time - t_start < timeout_s:
            if self._stop.is_set():
                return
            cell.step(12)
            T = cell.T_flange2base()
            if (np.linalg.norm(T[:3, 3] - T_goal[:3, 3]) < POS_TOL_M * 0.5
                    and rotation_angle(T[:3, :3].T @ T_goal[:3, :3]) < ROT_TOL_RAD * 0.5):
                return
            if cell.sim_time - t_start > duration + 3.0:
                break
        T = cell.T_flange2base()
        err = float(np.linalg.norm(T[:3, 3] - T_goal[:3, 3]))
        if err < POS_TOL_M and rotation_angle(T[:3, :3].T @ T_goal[:3, :3]) < ROT_TOL_RAD:
            return
        if cell.sim_time - t_start >= timeout_s:
            raise DeviceTimeoutError(f"motion did not finish within {timeout_s:.1f} s (simulated)")
        raise CollisionError(f"arm stopped {err * 1000:.1f} mm from its target (blocked by a collision?)")

    def wait(self, timeout_s: float = 60.0) -> None:
        """Wait for a ``wait=False`` motion to end; re-raises its error."""
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                raise DeviceTimeoutError("motion still running")
        if self._error is not None:
            e, self._error = self._error, None
            raise e

    def stop(self) -> None:
        self._stop.set()

    def set_servo(self, on: bool) -> None:
        if not on:
            self.stop()
        self._servo = bool(on)

    def reset_alarms(self) -> None:
        self._alarms.clear()
        self._error = None
