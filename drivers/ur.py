"""Universal Robots arms through ur-rtde (optional extra ``sinref-studio[ur]``): a thin adapter.

Conversions (pure, tested without a robot): UR poses are ``[x, y, z, rx, ry, rz]`` in metres with
an axis-angle rotation vector, expressed in the base frame, for the *TCP*. The flange pose is
``T_flange2base = T_tcp2base @ inv(T_tcp2flange)`` with the TCP offset from the controller
(``getTCPOffset``), so targets given for the flange are converted back before ``moveL``. Speeds
m/s (linear) and rad/s (joint) are what ur-rtde takes, unchanged.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.drivers.interfaces import RobotMode, RobotStatus
from sinref_app.errors import DeviceConnectionError, DeviceFaultError, DriverError, MissingExtraError
from sinref_app.geometry.transforms import R_to_rotvec, invert_T, make_T, rotvec_to_R

UR_ROBOT_MODES = {-1: "no controller", 0: "disconnected", 1: "confirm safety", 2: "booting", 3: "power off",
                  4: "power on", 5: "idle", 6: "backdrive", 7: "running", 8: "updating firmware"}
UR_SAFETY_MODES = {1: "normal", 2: "reduced", 3: "protective stop", 4: "recovery", 5: "safeguard stop",
                   6: "system emergency stop", 7: "robot emergency stop", 8: "violation", 9: "fault",
                   10: "validate joint id", 11: "undefined", 12: "automatic mode safeguard stop",
                   13: "system three-position enabling stop"}


def pose_to_T(pose: ArrayLike) -> NDArray[np.float64]:
    """UR pose ``[x, y, z, rx, ry, rz]`` (m, axis-angle rad) to a 4x4 transform (frame → base)."""
    p = np.asarray(pose, float).reshape(6)
    return make_T(rotvec_to_R(p[3:]), p[:3])


def T_to_pose(T: ArrayLike) -> list[float]:
    """Inverse of :func:`pose_to_T`; the rotation vector has norm in [0, π]."""
    T = np.asarray(T, float)
    return [*map(float, T[:3, 3]), *map(float, R_to_rotvec(T[:3, :3]))]


def flange_from_tcp(tcp_pose: ArrayLike, tcp_offset: ArrayLike) -> NDArray[np.float64]:
    """``T_flange2base`` from the TCP pose in base and the TCP offset (TCP in flange), both UR poses."""
    return pose_to_T(tcp_pose) @ invert_T(pose_to_T(tcp_offset))


def tcp_target_from_flange(T_flange2base: ArrayLike, tcp_offset: ArrayLike) -> list[float]:
    """The UR TCP pose that puts the flange at ``T_flange2base``."""
    return T_to_pose(np.asarray(T_flange2base, float) @ pose_to_T(tcp_offset))


class UrRobot:
    """A UR arm via RTDE. ``status()`` maps robot mode 7 (running) to servo on."""

    def __init__(self, host: str, *, frequency: float = -1.0) -> None:
        try:
            import rtde_control
            import rtde_receive
        except ImportError as e:
            raise MissingExtraError(
                "Universal Robots support needs ur-rtde: pip install sinref-studio[ur]"
            ) from e
        self.host = host
        self._lock = threading.RLock()
        try:
            self._rx = rtde_receive.RTDEReceiveInterface(host, frequency)
            self._ctl = rtde_control.RTDEControlInterface(host, frequency)
        except RuntimeError as e:
            raise DeviceConnectionError(
                f"cannot connect to the UR controller at {host}: {e}; check the address, that the robot is powered"
                " and in remote control mode"
            ) from e

    def disconnect(self) -> None:
        self._ctl.disconnect()
        self._rx.disconnect()

    def _tcp_offset(self) -> list[float]:
        return list(self._ctl.getTCPOffset())

    def T_flange2base(self) -> NDArray[np.float64]:
        with self._lock:
            return flange_from_tcp(self._rx.getActualTCPPose(), self._tcp_offset())

    def joints(self) -> NDArray[np.float64]:
        with self._lock:
            return np.asarray(self._rx.getActualQ(), float)

    def status(self) -> RobotStatus:
        with self._lock:
            rmode = int(self._rx.getRobotMode())
            smode = int(self._rx.getSafetyMode())
            alarms = () if smode in (1, 2) else (f"safety mode {smode}: {UR_SAFETY_MODES.get(smode, 'unknown')}",)
            qd = np.asarray(self._rx.getActualQd(), float)
            return RobotStatus(
                T_flange2base=self.T_flange2base(), joints_rad=self.joints(),
                mode=RobotMode.REMOTE if rmode == 7 else RobotMode.UNKNOWN, servo_on=rmode == 7,
                moving=bool(np.max(np.abs(qd)) > 1e-3), alarms=alarms,
                extra={"robot_mode": UR_ROBOT_MODES.get(rmode, str(rmode)),
                       "safety_mode": UR_SAFETY_MODES.get(smode, str(smode))},
            )

    def _check(self, ok: bool, what: str) -> None:
        if not ok:
            raise DeviceFaultError(f"UR controller refused or aborted {what}; check the pendant for a protective stop")

    def move_linear(self, T_flange2base: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        with self._lock:
            target = tcp_target_from_flange(T_flange2base, self._tcp_offset())
            if not self._ctl.isPoseWithinSafetyLimits(target):
                raise DeviceFaultError(f"target {np.round(target, 4).tolist()} is outside the UR safety limits")
            self._check(self._ctl.moveL(target, float(speed), float(accel), not wait), "moveL")

    def move_joints(self, joints_rad: ArrayLike, speed: float, accel: float, *, wait: bool = True,
                    timeout_s: float = 60.0) -> None:
        q = [float(v) for v in np.asarray(joints_rad, float).reshape(6)]
        with self._lock:
            self._check(self._ctl.moveJ(q, float(speed), float(accel), not wait), "moveJ")

    def stop(self) -> None:
        self._ctl.stopL(2.0)  # no lock: must work while another thread waits in a move

    def set_servo(self, on: bool) -> None:
        raise DriverError("UR arms power on/off from the pendant or the dashboard server, not RTDE")

    def reset_alarms(self) -> None:
        raise DriverError("clear UR protective stops on the pendant (or the dashboard server 'unlock protective stop')")


__all__: Sequence[str] = ["UrRobot", "pose_to_T", "T_to_pose", "flange_from_tcp", "tcp_target_from_flange"]
