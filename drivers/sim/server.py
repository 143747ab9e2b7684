"""The simulated cell as its own process: pybullet behind the real device protocols.

``python -m sinref_app.drivers.sim.server --url sim://NAME?... [--parent-pid PID]`` (or
``sinref sim-cell``) builds one :class:`~sinref_app.drivers.sim.cell.SimCell` and serves, on
127.0.0.1 (ports chosen by the system):

- the **arm** through HSES (UDP, :mod:`sinref_app.drivers.hses_protocol`'s layout): status,
  alarms, pulse and cartesian position, linear and pulse moves, HOLD, servo, reset. The stand-in
  arm has 7 axes (``axes=7`` in the ``hses://`` URL, as a SIA-series controller); a target the
  arm cannot reach is refused before anything moves (added status 0x5200, out of range), as a
  controller does; a move that ends off target raises an alarm whose text says why.
- the **gripper** through Modbus TCP (MBAP) with the DH PGI register map (``hardware-facts.md``
  §1.1: 0x0100-0x0104 commands, 0x0200-0x0202 state), backed by the simulated hand;
- the **wrist camera** through an RGB-D frame stream (:mod:`sinref_app.drivers.rgbd_stream`);
- a **control channel** (``multiprocessing.connection``, authenticated with a per-process key)
  for what only a harness may do: stage an object on the board, lay out a trial scene, read the
  ground truth for scoring, and the arm's kinematic model (IK reachability, forward kinematics).

On start it prints one line of JSON on stdout: ``{"ready": true, "camera": URL, "robot": URL,
"gripper": URL, "control": [host, port], "authkey": hex}``; the launcher
(:mod:`sinref_app.drivers.sim.process`) reads it. The process exits when its parent dies (it polls
the parent's pid), on SIGTERM, or when a control client sends ``shutdown``.

Physics: simulated time advances while the arm or the fingers move (each device command steps the
cell, as in-process), while the fingers have not come to rest (a part shifting in the hand), and for
:data:`RELEASE_SETTLE_STEPS` after the fingers open (a released part falls).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import signal
import socket
import socketserver
import struct
import sys
import threading
import time
from multiprocessing.connection import Listener

import numpy as np

from sinref_app.drivers import hses_protocol as hp
from sinref_app.drivers.emulators.dh_modbus_emulator import DhModbusEmulator
from sinref_app.drivers.sim.camera import DEPTH_UNIT_M
from sinref_app.errors import CollisionError, DeviceTimeoutError, SinrefError, UnreachableError

#: simulated encoder pulses per radian on every axis of the stand-in arm
PULSES_PER_RAD = 1e5
#: the joint speed that 100 % link speed means (rad/s); the HSES client uses the same default
JOINT_MAX_SPEED_RAD_S = float(np.deg2rad(610.0))
LINEAR_ACCEL = 1.0  # m/s^2 (HSES moves carry no acceleration: the controller's own setting)
JOINT_ACCEL = 1.5  # rad/s^2
#: physics steps after the fingers open (a released part falls into the bin)
RELEASE_SETTLE_STEPS = 120
#: alarm codes the simulated controller raises, listed by the alarm read: a collision uses the
#: YRC controllers' collision-detection code (the HSES driver maps it to CollisionError); the
#: others are the simulator's own numbering
ALARM_BLOCKED = 4315
ALARM_TIMEOUT = 4110
ALARM_FAULT = 4199


# ---------------------------------------------------------------------------------------------- arm (HSES)

class SimHsesServer:
    """HSES on UDP backed by a :class:`~sinref_app.drivers.sim.robot.SimRobot` (see module docstring)."""

    def __init__(self, robot, host: str = "127.0.0.1") -> None:
        self.robot = robot
        self.axes = len(robot.joints())
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self._hold = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._motion_lock = threading.Lock()  # one move command is solved at a time

    def url(self) -> str:
        ppr = ",".join(f"{PULSES_PER_RAD:g}" for _ in range(self.axes))
        # the sim arm settles within 2 mm / 0.5 deg (drivers.sim.robot); moves solve their IK path
        # before the reply, hence the longer reply timeout
        return (f"hses://127.0.0.1:{self.port}?axes={self.axes}&pulses_per_rad={ppr}&timeout=20&retries=1"
                f"&tol_mm=2&tol_deg=0.5&joint_tol_deg=0.5")

    def start(self) -> "SimHsesServer":
        threading.Thread(target=self._serve, name="sim-hses", daemon=True).start()
        return self

    def close(self) -> None:
        self._stop.set()
        self.sock.close()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except socket.timeout:
                continue
            except OSError:
                return
            try:
                req = hp.decode_request(data)
            except Exception:
                continue  # a controller ignores garbage
            if req.command in (hp.CMD_MOVE_CARTESIAN, hp.CMD_MOVE_PULSE):
                # solved on its own thread: status reads and HOLD stay answered meanwhile
                threading.Thread(target=self._answer, args=(req, addr), daemon=True).start()
            else:
                self._answer(req, addr)

    def _answer(self, req: hp.Request, addr) -> None:
        try:
            rep = self._handle(req)
        except Exception as e:  # never let the server thread die on one request
            rep = hp.Reply(req.request_id, req.service, hp.STATUS_ADDED, 0x1010, str(e).encode()[:32])
        try:
            self.sock.sendto(hp.encode_reply(rep), addr)
        except OSError:
            pass

    def _reply(self, req: hp.Request, payload: bytes = b"", status: int = hp.STATUS_OK, added: int = 0) -> hp.Reply:
        return hp.Reply(req.request_id, req.service, status, added, payload)

    def _err(self, req: hp.Request, added: int) -> hp.Reply:
        return self._reply(req, status=hp.STATUS_ADDED, added=added)

    def _alarms(self) -> list[tuple[int, str]]:
        out = []
        for err in list(self.robot._alarms):
            code = (ALARM_BLOCKED if isinstance(err, CollisionError) else ALARM_TIMEOUT if isinstance(err, DeviceTimeoutError)
                    else ALARM_FAULT)
            out.append((code, _alarm_name(code, str(err))))
        return out

    def _status_words(self) -> tuple[int, int]:
        d1 = hp.D1_PLAY | hp.D1_REMOTE | hp.D1_CONTINUOUS
        if self.robot._moving:
            d1 |= hp.D1_RUNNING
        d2 = (hp.D2_HOLD_COMMAND if self._hold else 0) | (hp.D2_SERVO if self.robot._servo else 0)
        if self.robot._alarms:
            d2 |= hp.D2_ALARM
        return d1, d2

    def _refusal(self) -> int | None:
        if self.robot._alarms:
            return hp.ADDED_ALARM
        if self._hold:
            return hp.ADDED_CMD_HOLD
        if not self.robot._servo:
            return hp.ADDED_SERVO_OFF
        if self.robot._moving:
            return hp.ADDED_MOVING
        return None

    def _handle(self, req: hp.Request) -> hp.Reply:
        c = req.command
        if c == hp.CMD_STATUS:
            return self._reply(req, hp.pack_ints(*self._status_words()))
        if c == hp.CMD_ALARM_DATA:
            if not 1 <= req.instance <= 4:
                return self._reply(req, status=hp.STATUS_INSTANCE_INVALID)
            al = self._alarms()
            if req.instance - 1 < len(al):
                code, name = al[req.instance - 1]
                return self._reply(req, hp.ALARM_STRUCT.pack(code, 0, 0, time.strftime("%Y/%m/%d %H:%M").encode(),
                                                              name.encode()[:32]))
            return self._reply(req, hp.ALARM_STRUCT.pack(0, 0, 0, b"", b""))
        if c == hp.CMD_POSITION:
            if req.instance == hp.POS_R1_PULSE:
                p = np.round(self.robot.joints() * PULSES_PER_RAD).astype(int).tolist()
                return self._reply(req, hp.pack_ints(0, 0, 0, 0, 0, *(p + [0] * (8 - len(p)))))
            if req.instance == hp.POS_R1_CARTESIAN:
                xyz, rxyz = hp.T_to_cartesian(self.robot.T_flange2base())
                return self._reply(req, hp.pack_ints(16, 0, 0, 0, 0, *xyz, *rxyz, 0, 0))
            return self._reply(req, status=hp.STATUS_INSTANCE_INVALID)
        if c == hp.CMD_RESET:
            if len(req.payload) != 4:
                return self._err(req, 0x1013)
            if req.instance == hp.INST_ALARM_RESET:
                self.robot.reset_alarms()
            return self._reply(req)
        if c == hp.CMD_HOLD_SERVO:
            if len(req.payload) != 4:
                return self._err(req, 0x1013)
            (val,) = struct.unpack("<i", req.payload)
            if val not in (hp.ON, hp.OFF):
                return self._err(req, 0x1012)
            if req.instance == hp.INST_HOLD:
                with self._lock:
                    self._hold = val == hp.ON
                if val == hp.ON:
                    self.robot.stop()
                return self._reply(req)
            if req.instance == hp.INST_SERVO:
                if val == hp.ON and self.robot._alarms:
                    return self._err(req, hp.ADDED_ALARM)
                self.robot.set_servo(val == hp.ON)
                return self._reply(req)
            return self._reply(req, status=hp.STATUS_INSTANCE_INVALID)
        if c == hp.CMD_MOVE_CARTESIAN:
            if len(req.payload) != 4 * hp.CART_MOVE_WORDS:
                return self._err(req, 0x1013)
            w = struct.unpack(f"<{hp.CART_MOVE_WORDS}i", req.payload)
            _grp, _st, sclass, speed, coord = w[:5]
            if req.instance != hp.MOVE_LINEAR_ABS or coord != hp.COORD_BASE or sclass != hp.SPEED_V or speed <= 0:
                return self._err(req, 0x1012)  # the linear-absolute base-frame V move only
            T = hp.cartesian_to_T(w[5:8], w[8:11])
            return self._move(req, lambda: self.robot.move_linear(T, speed * 1e-4, LINEAR_ACCEL, wait=False))
        if c == hp.CMD_MOVE_PULSE:
            if len(req.payload) != 4 * hp.PULSE_MOVE_WORDS:
                return self._err(req, 0x1013)
            w = struct.unpack(f"<{hp.PULSE_MOVE_WORDS}i", req.payload)
            _grp, _st, sclass, speed = w[:4]
            if sclass != hp.SPEED_LINK_PCT or not 0 < speed <= 10000:
                return self._err(req, 0x1012)
            q = np.asarray(w[4:4 + self.axes], float) / PULSES_PER_RAD
            return self._move(req, lambda: self.robot.move_joints(q, JOINT_MAX_SPEED_RAD_S * speed / 1e4, JOINT_ACCEL,
                                                                  wait=False))
        return self._reply(req, status=hp.STATUS_CMD_NOT_DEFINED)

    def _move(self, req: hp.Request, start) -> hp.Reply:
        with self._motion_lock:
            refusal = self._refusal()
            if refusal:
                return self._err(req, refusal)
            try:
                start()  # solves the path, then runs it on the robot's motion thread
            except UnreachableError:  # no IK path, beyond the reach, outside the joint limits
                return self._err(req, hp.ADDED_OUT_OF_RANGE)
            except SinrefError as e:
                self.robot._alarms.append(e)
                return self._err(req, hp.ADDED_ALARM)
            return self._reply(req)


def _alarm_name(code: int, text: str) -> str:
    """A 32-byte alarm name: for a collision the distance it stopped short by."""
    if code == ALARM_BLOCKED:
        m = re.search(r"([\d.]+) mm", text)
        return f"blocked: {m.group(1)} mm off target" if m else "blocked by a collision"
    if code == ALARM_TIMEOUT:
        return "motion did not finish"
    return text[:32]


# ---------------------------------------------------------------------------------------------- gripper (Modbus TCP)

class SimModbusGripperServer(DhModbusEmulator):
    """The DH PGI register map over Modbus TCP (MBAP) backed by a
    :class:`~sinref_app.drivers.sim.gripper.SimGripper`; each position command runs on a worker
    thread that steps the cell until the fingers settle, as the in-process ``move_to(wait=True)``.
    The pymodbus server itself (start, stop, register blocks) is the emulator's; only the registers'
    meaning (:meth:`_action`) comes from the simulated hand."""

    def __init__(self, gripper, host: str = "127.0.0.1", device_id: int = 1) -> None:
        super().__init__(device_id, host=host, port=0, framing="tcp")
        self.gripper = gripper
        self.force, self.speed, self.target = 30, 50, 1000
        self.init_state = 0
        self._busy = threading.Event()

    @property
    def url(self) -> str:
        return super().url + "&timeout=2"

    def _command(self, fn) -> None:
        """Run one finger command on a worker thread (the Modbus reply does not wait for it)."""
        def work() -> None:
            try:
                fn()
            except Exception as e:  # surfaces as the grip state the fingers end in
                print(f"sim gripper command failed: {e}", file=sys.stderr)
            finally:
                self._busy.clear()

        self._busy.set()
        threading.Thread(target=work, name="sim-gripper-command", daemon=True).start()

    def _initialise(self) -> None:
        self.gripper.initialize()
        self.init_state = 1

    def _move(self, target: int, force: int, speed: int) -> None:
        g = self.gripper
        opening = target / 1000.0 > g.status().position + 0.01
        g.move_to(target / 1000.0, force / 100.0, speed / 100.0, wait=True)
        if opening:
            g.cell.step(RELEASE_SETTLE_STEPS)

    async def _action(self, fc, start, address, count, regs, set_values):
        from sinref_app.drivers.interfaces import GripState

        with self._lock:
            if set_values is not None and fc == 6:
                value = int(set_values[0])
                if address == 0x0100 and value in (0x01, 0xA5):
                    self.init_state = 2
                    self._command(self._initialise)
                elif address == 0x0101:
                    self.force = max(20, min(100, value))
                elif address == 0x0104:
                    self.speed = max(1, min(100, value))
                elif address == 0x0103 and self.init_state == 1:  # ignored until initialised, as the device
                    self.target = max(0, min(1000, value))
                    t, f, s = self.target, self.force, self.speed
                    self._command(lambda: self._move(t, f, s))
            busy = self._busy.is_set()
            st = self.gripper.status()
            grip = {GripState.MOVING: 0, GripState.ARRIVED: 1, GripState.OBJECT_CAUGHT: 2,
                    GripState.OBJECT_DROPPED: 3}[st.state]
            if busy and grip != 3:
                grip = 0  # a command in progress reads as moving until it settles
            vals = {0x0200: self.init_state if not (busy and self.init_state == 2) else 2, 0x0201: grip,
                    0x0202: int(round(np.clip(st.position, 0, 1) * 1000)), 0x0101: self.force, 0x0103: self.target,
                    0x0102: 0, 0x0104: self.speed}
            for addr, v in vals.items():
                i = addr - start
                if 0 <= i < len(regs) and not (fc == 6 and addr == address):  # a write reply echoes the request
                    regs[i] = v
        return None

    @property
    def busy(self) -> bool:
        return self._busy.is_set()


# ---------------------------------------------------------------------------------------------- camera (frame stream)

class FrameStreamServer:
    """The wrist camera over the RGB-D frame stream (:mod:`sinref_app.drivers.rgbd_stream`)."""

    def __init__(self, camera, host: str = "127.0.0.1") -> None:
        from sinref_app.drivers.rgbd_stream import send_message

        camera.start()
        cam = camera

        def info() -> dict:
            k = cam.intrinsics
            return {"ok": True, "serial": cam.serial, "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                    "width": k.width, "height": k.height, "depth_scale_m": DEPTH_UNIT_M}

        class Handler(socketserver.StreamRequestHandler):
            def handle(self) -> None:
                self.connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                for line in self.rfile:
                    try:
                        op = json.loads(line).get("op")
                    except ValueError:
                        send_message(self.connection, {"ok": False, "error": "request is not JSON"})
                        continue
                    if op == "info":
                        send_message(self.connection, info())
                    elif op == "frame":
                        try:
                            f = cam.get_frame()
                        except SinrefError as e:
                            send_message(self.connection, {"ok": False, "error": str(e)})
                            continue
                        rgb = np.ascontiguousarray(f.rgb, np.uint8).tobytes()
                        depth = np.ascontiguousarray(f.depth_raw, "<u2").tobytes()
                        h = info() | {"timestamp": f.timestamp, "depth_scale_m": f.depth_scale_m,
                                      "rgb_bytes": len(rgb), "depth_bytes": len(depth)}
                        send_message(self.connection, h, rgb + depth)
                    else:
                        send_message(self.connection, {"ok": False, "error": f"unknown op {op!r}"})

        class Server(socketserver.ThreadingTCPServer):
            daemon_threads = True
            allow_reuse_address = True

        self.server = Server((host, 0), Handler)
        self.port = self.server.server_address[1]

    def url(self) -> str:
        return f"rgbd-stream://127.0.0.1:{self.port}"

    def start(self) -> "FrameStreamServer":
        threading.Thread(target=self.server.serve_forever, name="sim-rgbd-stream", daemon=True).start()
        return self

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


# ---------------------------------------------------------------------------------------------- control channel

class ControlServer:
    """The harness's channel: calls ``(method, args, kwargs)`` on a
    :class:`~sinref_app.drivers.sim.scene_service.SceneService`; replies ``("ok", value)`` or
    ``("error", error class name, message)``."""

    def __init__(self, service, host: str = "127.0.0.1") -> None:
        self.service = service
        self.authkey = secrets.token_bytes(16)
        self.listener = Listener((host, 0), authkey=self.authkey)
        self.address = self.listener.address
        self.shutdown = threading.Event()

    def start(self) -> "ControlServer":
        threading.Thread(target=self._accept, name="sim-control", daemon=True).start()
        return self

    def _accept(self) -> None:
        while not self.shutdown.is_set():
            try:
                conn = self.listener.accept()
            except Exception:  # a client that failed the authentication, or the listener closed
                if self.shutdown.is_set():
                    return
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def _serve(self, conn) -> None:
        with conn:
            while True:
                try:
                    name, args, kwargs = conn.recv()
                except (EOFError, OSError):
                    return
                if name == "shutdown":
                    conn.send(("ok", None))
                    self.shutdown.set()
                    return
                fn = getattr(self.service, name, None) if not name.startswith("_") else None
                if fn is None or not callable(fn):
                    conn.send(("error", "SimulationError", f"the simulated cell has no control call {name!r}"))
                    continue
                try:
                    conn.send(("ok", fn(*args, **kwargs)))
                except SinrefError as e:
                    conn.send(("error", type(e).__name__, str(e)))
                except Exception as e:  # reported, never kills the channel
                    conn.send(("error", "SimulationError", f"{name}: {type(e).__name__}: {e}"))


# ---------------------------------------------------------------------------------------------- the process

class CellServer:
    """Every server of one simulated cell (see module docstring)."""

    def __init__(self, url: str) -> None:
        from sinref_app.drivers import sim
        from sinref_app.drivers.sim.scene_service import SceneService

        self.url = url
        self.cell = sim.get_cell(url)
        self.robot = sim.open_robot(url)
        self.gripper = sim.open_gripper(url)
        self.camera = sim.open_camera(url)
        self.hses = SimHsesServer(self.robot).start()
        self.modbus = SimModbusGripperServer(self.gripper).start()
        self.frames = FrameStreamServer(self.camera).start()
        self.service = SceneService(url)
        self.control = ControlServer(self.service).start()
        threading.Thread(target=self._world, name="sim-world", daemon=True).start()

    def _busy(self) -> bool:
        return bool(self.robot._moving or self.modbus.busy)

    def _world(self) -> None:
        """Time passes while the fingers have not come to rest and no command steps the cell."""
        while not self.control.shutdown.is_set():
            time.sleep(0.01)
            try:
                if not self._busy() and self.gripper._initialized and not self.gripper._settled():
                    self.cell.step(12)
            except Exception:  # the cell is closing
                return

    def endpoints(self) -> dict:
        return {"ready": True, "camera": self.frames.url(), "robot": self.hses.url(), "gripper": self.modbus.url,
                "control": list(self.control.address), "authkey": self.control.authkey.hex(), "pid": os.getpid(),
                "sim_url": self.url}

    def close(self) -> None:
        for s in (self.frames, self.modbus, self.hses):
            try:
                s.close()
            except Exception:
                pass
        self.cell.close()


def _watch_parent(parent_pid: int, stop: threading.Event) -> None:
    """Exit when the parent is gone (re-parented: the launcher died, even by SIGKILL)."""
    while not stop.is_set():
        if os.getppid() != parent_pid:
            os._exit(0)
        time.sleep(0.25)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sinref sim-cell", description="run the simulated cell behind the real protocols")
    ap.add_argument("--url", default="sim://", help="the cell's sim:// URL (objects, board, seed, scale, ...)")
    ap.add_argument("--parent-pid", type=int, default=None, help="exit when this process is gone")
    args = ap.parse_args(argv)
    stop = threading.Event()
    if args.parent_pid:
        threading.Thread(target=_watch_parent, args=(args.parent_pid, stop), daemon=True).start()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    try:
        server = CellServer(args.url)
    except SinrefError as e:
        print(json.dumps({"ready": False, "error": str(e)}), flush=True)
        return 2
    print(json.dumps(server.endpoints()), flush=True)
    try:
        while not stop.is_set() and not server.control.shutdown.is_set():
            stop.wait(0.2)
    except KeyboardInterrupt:
        pass
    server.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
