r"""``sinref device``: probe devices and run bench tests at the cell.

Examples::

    sinref device probe hses://192.168.255.1
    sinref device probe dh-modbus:///dev/ttyUSB0?baud=115200&id=1
    sinref device gripper dh-modbus:///dev/ttyUSB0 init
    sinref device gripper dh-modbus:///dev/ttyUSB0 close --force 0.3 --speed 0.2
    sinref device robot hses://192.168.255.1 move --delta 0 0 0.02 --speed 0.05 \
        --workspace 0.3 -0.3 0.1 0.8 0.3 0.6 --confirm
    sinref device emulate hses          # a protocol emulator for demos; prints its URL

Gripper force / speed are fractions (0.3 = 30 %): force 0.2-1.0 (the DH force register takes 20-100 %),
speed 0.01-1.0 (1-100 %); other values are refused before connecting. Robot moves always go through the safety layer
(workspace box required, 250 mm/s cap); ``--confirm`` confirms a headless run, otherwise the move
is shown and confirmed on the terminal. Unreachable devices exit with code 2 and one line.
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from sinref_app.errors import InvalidOptionError, SafetyViolation

#: allowed gripper ``--force`` / ``--speed`` fractions: the DH registers take 20-100 % force and
#: 1-100 % speed (``drivers.dh_common.fraction_to_percent`` refuses anything else)
GRIPPER_FORCE_RANGE = (0.2, 1.0)
GRIPPER_SPEED_RANGE = (0.01, 1.0)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("device", help="probe devices; gripper and robot bench tests",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="device_command", metavar="ACTION")
    sub.required = True

    pr = sub.add_parser("probe", help="connect and print the device status as JSON")
    pr.add_argument("url")
    pr.set_defaults(func=cmd_probe)

    g = sub.add_parser("gripper", help="initialise, open or close a gripper")
    g.add_argument("url")
    g.add_argument("action", choices=("init", "open", "close", "status"))
    g.add_argument("--force", type=float, default=0.3, help="fraction of max force, 0.2-1.0 (default 0.3)")
    g.add_argument("--speed", type=float, default=0.5, help="fraction of max speed, 0.01-1.0 (default 0.5)")
    g.add_argument("--full", action="store_true", help="init: full stroke re-calibration (DH 0xA5)")
    g.add_argument("--timeout", type=float, default=10.0, help="seconds to wait (default 10)")
    g.set_defaults(func=cmd_gripper)

    r = sub.add_parser("robot", help="robot bench test: move, servo, stop, reset")
    r.add_argument("url")
    r.add_argument("action", choices=("move", "servo-on", "servo-off", "stop", "reset", "status"))
    tgt = r.add_mutually_exclusive_group()
    tgt.add_argument("--xyz", type=float, nargs=3, metavar=("X", "Y", "Z"), help="absolute flange position, m")
    tgt.add_argument("--delta", type=float, nargs=3, metavar=("DX", "DY", "DZ"), help="relative move in base, m")
    tgt.add_argument("--joints-deg", type=float, nargs="+", help="joint target, degrees")
    r.add_argument("--speed", type=float, default=0.05, help="m/s (linear) or rad/s (joints); default 0.05")
    r.add_argument("--accel", type=float, default=0.5, help="m/s^2 or rad/s^2; default 0.5")
    r.add_argument("--workspace", type=float, nargs=6, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="allowed flange box in the base frame, m (required for cartesian moves)")
    r.add_argument("--keep-out", type=float, nargs=6, action="append", default=[],
                   metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"), help="keep-out box (repeatable)")
    r.add_argument("--joint-limits-deg", type=float, nargs="+", help="lower.. then upper.. limits (2 x N values)")
    r.add_argument("--max-speed", type=float, default=None, help="raise the linear speed cap (m/s; default 0.25)")
    r.add_argument("--confirm", action="store_true", help="confirm the move (needed when not on a terminal)")
    r.add_argument("--dry-run", action="store_true", help="check the move, do not send it")
    r.add_argument("--timeout", type=float, default=60.0, help="seconds for the move (default 60)")
    r.set_defaults(func=cmd_robot)

    e = sub.add_parser("emulate", help="run a protocol emulator on 127.0.0.1 (prints its URL; Ctrl-C stops)")
    e.add_argument("kind", choices=("hses", "dh-modbus", "dh-can"))
    e.add_argument("--port", type=int, default=0, help="port to bind (default: any free port)")
    e.add_argument("--channel", default="sinref-demo", help="dh-can: python-can virtual channel name")
    e.set_defaults(func=cmd_emulate)


def _json(obj) -> str:
    def default(o):
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        if hasattr(o, "value"):
            return o.value
        return str(o)

    return json.dumps(obj, indent=2, default=default)


def gripper_status_dict(st) -> dict:
    return {"initialized": st.initialized, "position": round(st.position, 4),
            "position_mm": None if st.position_mm is None else round(st.position_mm, 2), "state": st.state.value}


def robot_status_dict(st) -> dict:
    joints = np.asarray(st.joints_rad, float)
    return {"T_flange2base": np.round(st.T_flange2base, 6).tolist(),
            "joints_rad": [None if not np.isfinite(v) else round(float(v), 6) for v in joints],
            "mode": st.mode.value, "servo_on": st.servo_on, "moving": st.moving, "alarms": list(st.alarms),
            "extra": st.extra}


def probe(url: str) -> dict:
    from sinref_app.drivers import registry

    out: dict = {"url": url}
    for kind in registry.device_kinds(url):
        if kind == "gripper":
            dev = registry.open_gripper(url)
            try:
                out["gripper"] = gripper_status_dict(dev.status())
            finally:
                registry.disconnect(dev)
        elif kind == "robot":
            dev = registry.open_robot(url)
            try:
                out["robot"] = robot_status_dict(dev.status())
            finally:
                registry.disconnect(dev)
        else:
            dev = registry.open_camera(url)
            try:
                out["camera"] = {"serial": dev.serial, "intrinsics": dev.intrinsics.to_dict()}
            finally:
                dev.stop()
    return out


def _quiet_vendor_logs() -> None:
    # pymodbus logs frame dumps on failures; the CLI reports one line per error instead
    import logging

    logging.getLogger("pymodbus").setLevel(logging.CRITICAL)


def cmd_probe(args: argparse.Namespace) -> int:
    _quiet_vendor_logs()
    print(_json(probe(args.url)))
    return 0


def check_gripper_options(force: float, speed: float) -> None:
    """Refuse a ``--force`` / ``--speed`` the gripper cannot take (NaN included), before connecting."""
    for name, value, (lo, hi), what in (("--force", force, GRIPPER_FORCE_RANGE, "force"),
                                        ("--speed", speed, GRIPPER_SPEED_RANGE, "speed")):
        if not lo <= value <= hi:  # False for NaN
            raise InvalidOptionError(f"{name} must be a fraction of the gripper's maximum {what} in {lo:g}-{hi:.1f}"
                                     f" ({lo * 100:g}-{hi * 100:g} %), got {value:g}")


def cmd_gripper(args: argparse.Namespace) -> int:
    from sinref_app.drivers import registry

    check_gripper_options(args.force, args.speed)
    _quiet_vendor_logs()
    g = registry.open_gripper(args.url)
    try:
        if args.action == "init":
            if args.full and hasattr(g, "initialize"):
                try:
                    g.initialize(args.timeout, full=True)
                except TypeError:
                    g.initialize(args.timeout)
            else:
                g.initialize(args.timeout)
            st = g.status()
        elif args.action == "open":
            st = g.open(args.speed, timeout_s=args.timeout)
        elif args.action == "close":
            st = g.close(args.force, args.speed, timeout_s=args.timeout)
        else:
            st = g.status()
        print(_json(gripper_status_dict(st)))
    finally:
        registry.disconnect(g)
    return 0


def _terminal_confirm(req) -> bool:
    if not sys.stdin.isatty():
        return False
    ans = input(f"{req.describe()}\nMove? Type 'yes' to move: ")
    return ans.strip().lower() == "yes"


def build_limits(args: argparse.Namespace, n_joints: int = 6):
    from sinref_app.drivers.safety import REDUCED_LINEAR_SPEED, Box, SafetyLimits

    ws = Box(tuple(args.workspace[:3]), tuple(args.workspace[3:]), "workspace") if args.workspace else None
    keep = tuple(Box(tuple(k[:3]), tuple(k[3:]), f"keep-out {i + 1}") for i, k in enumerate(args.keep_out))
    lo = hi = None
    if args.joint_limits_deg:
        v = np.deg2rad(args.joint_limits_deg)
        if len(v) % 2:
            raise SafetyViolation("--joint-limits-deg needs 2 x N values (all lower limits, then all upper limits)")
        lo, hi = tuple(v[: len(v) // 2]), tuple(v[len(v) // 2:])
    return SafetyLimits(workspace=ws, keep_out=keep, joint_lower=lo, joint_upper=hi,
                        max_linear_speed=args.max_speed or REDUCED_LINEAR_SPEED)


def cmd_robot(args: argparse.Namespace) -> int:
    from sinref_app.drivers import registry
    from sinref_app.drivers.safety import SafeRobot

    robot = registry.open_robot(args.url)
    try:
        if args.action == "status":
            print(_json(robot_status_dict(robot.status())))
            return 0
        if args.action == "stop":
            robot.stop()
        elif args.action == "reset":
            robot.reset_alarms()
        elif args.action in ("servo-on", "servo-off"):
            robot.set_servo(args.action == "servo-on")
        else:
            safe = SafeRobot(robot, build_limits(args), confirm=None if args.confirm else _terminal_confirm,
                             assume_yes=args.confirm, dry_run=args.dry_run, move_timeout_s=args.timeout,
                             on_event=lambda m: print(f"safety: {m}", file=sys.stderr))
            if args.joints_deg:
                safe.move_joints(np.deg2rad(args.joints_deg), args.speed, args.accel, timeout_s=args.timeout)
            elif args.xyz or args.delta:
                T = np.asarray(robot.T_flange2base(), float).copy()
                if args.xyz:
                    T[:3, 3] = args.xyz
                else:
                    T[:3, 3] += args.delta
                safe.move_linear(T, args.speed, args.accel, timeout_s=args.timeout)
            else:
                raise SafetyViolation("move needs a target: --xyz, --delta or --joints-deg")
        print(_json(robot_status_dict(robot.status())))
    finally:
        registry.disconnect(robot)
    return 0


def cmd_emulate(args: argparse.Namespace) -> int:
    """Serve an emulator until interrupted (a virtual CAN channel is only reachable in-process)."""
    import threading

    if args.kind == "hses":
        from sinref_app.drivers.emulators.hses_emulator import HsesEmulator

        emu = HsesEmulator(port=args.port)
    elif args.kind == "dh-modbus":
        from sinref_app.drivers.emulators.dh_modbus_emulator import DhModbusEmulator

        emu = DhModbusEmulator(port=args.port)
    else:
        from sinref_app.drivers.emulators.dh_can_emulator import DhCanEmulator

        emu = DhCanEmulator(args.channel)
    _quiet_vendor_logs()
    with emu:
        print(emu.url, flush=True)
        try:
            threading.Event().wait()
        except KeyboardInterrupt:
            pass
    return 0
