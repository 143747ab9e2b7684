"""Start the simulated cell as its own process and talk to it (the launcher's side).

:func:`cell_process` starts ``python -m sinref_app.drivers.sim.server`` for a ``sim://`` URL (one
process per cell: the same name and options share it, as the in-process cells did), waits for its
ready line and returns a :class:`SimCellProcess`: the device URLs the product opens with its real
drivers (``hses://``, ``dh-modbus-tcp://``, ``rgbd-stream://``) and :attr:`SimCellProcess.scene`,
the control channel (:class:`RemoteScene`) that only harnesses and the cell's kinematic model use.

Nothing here imports pybullet: the window's process stays free of the simulator. The server
process exits when this process dies (even by SIGKILL: it polls its parent), on :meth:`close`,
and at interpreter exit.
"""

from __future__ import annotations

import atexit
import json
import os
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from multiprocessing.connection import Client

import numpy as np

from sinref_app import errors
from sinref_app.errors import DeviceConnectionError, SimulationError

#: seconds to wait for the server's ready line (building the cell loads meshes and textures)
START_TIMEOUT_S = 120.0


class RemoteScene:
    """Client of the sim cell's control channel: each method is one call of
    :class:`~sinref_app.drivers.sim.scene_service.SceneService` (see there for what they do).
    Thread-safe (one lock per connection)."""

    def __init__(self, address, authkey: bytes) -> None:
        self._address, self._authkey = tuple(address), authkey
        self._lock = threading.Lock()
        try:
            self._conn = Client(self._address, authkey=authkey)
        except OSError as e:
            raise DeviceConnectionError(f"cannot reach the simulated cell's control channel at {address}: {e}") from e
        self._facts: dict | None = None

    def call(self, name: str, *args, **kwargs):
        with self._lock:
            try:
                self._conn.send((name, args, kwargs))
                status, *rest = self._conn.recv()
            except (EOFError, OSError) as e:
                raise DeviceConnectionError(f"the simulated cell's control channel closed during {name!r}: {e}") from e
        if status == "ok":
            return rest[0]
        cls = getattr(errors, rest[0], SimulationError)
        if not (isinstance(cls, type) and issubclass(cls, errors.SinrefError)):
            cls = SimulationError
        raise cls(rest[1])

    def close(self) -> None:
        with self._lock:
            try:
                self._conn.close()
            except OSError:
                pass

    # -- facts and kinematics ------------------------------------------------------------------
    def facts(self) -> dict:
        if self._facts is None:
            self._facts = self.call("facts")
        return self._facts

    def reachable(self, T_flange2base) -> bool:
        return bool(self.call("reachable", np.asarray(T_flange2base, float)))

    def view_joints(self, T_flange2base):
        return self.call("view_joints", np.asarray(T_flange2base, float))

    def fk(self, q) -> np.ndarray:
        return self.call("fk", np.asarray(q, float))

    # -- scene actions (harness) -------------------------------------------------------------
    def object_names(self) -> list[str]:
        return self.call("object_names")

    def board_centre(self) -> np.ndarray:
        return self.call("board_centre")

    def view_pose(self, target, azim_deg: float, elev_deg: float, dist: float, up=(0.0, 0.0, 1.0)) -> np.ndarray:
        return self.call("view_pose", np.asarray(target, float), float(azim_deg), float(elev_deg), float(dist),
                         up=tuple(up))

    def stage_on_board(self, name: str, yaw: float = 0.0):
        return self.call("stage_on_board", name, yaw)

    def staged_pose(self, name: str) -> np.ndarray:
        return self.call("staged_pose", name)

    def restore(self, token) -> None:
        self.call("restore", token)

    def rearrange(self, names: list[str], seed: int) -> None:
        self.call("rearrange", list(names), int(seed))

    def settle(self, steps: int = 120) -> None:
        self.call("settle", int(steps))

    def clear_objects(self) -> None:
        self.call("clear_objects")

    def park_robot(self) -> None:
        self.call("park_robot")

    def pool_names(self, kind: str) -> list[str]:
        return self.call("pool_names", kind)

    def add_box(self, name: str, size_m, T_obj2world, mass_kg: float = 0.15) -> None:
        self.call("add_box", name, list(size_m), np.asarray(T_obj2world, float), mass_kg)

    def place_alone(self, name: str) -> None:
        self.call("place_alone", name)

    def setup_trial(self, index: int, seed: int, placement: str, target_names: list[str]):
        return self.call("setup_trial", int(index), int(seed), placement, list(target_names))

    # -- ground truth (scoring) ----------------------------------------------------------------
    def object_pose(self, name: str) -> np.ndarray:
        return self.call("object_pose", name)

    def in_bin(self, name: str) -> bool:
        return bool(self.call("in_bin", name))

    def truth_visible_mask(self, name: str):
        return self.call("truth_visible_mask", name)

    def last_T_cam2world(self) -> np.ndarray:
        return self.call("last_T_cam2world")

    def model_vertices(self, name: str) -> np.ndarray:
        return self.call("model_vertices", name)

    def hull_vertices(self, name: str) -> np.ndarray:
        return self.call("hull_vertices", name)


@dataclass
class SimCellProcess:
    """A running sim-cell process: its device URLs, its control channel, its pid."""

    sim_url: str
    urls: dict[str, str]
    scene: RemoteScene
    proc: subprocess.Popen
    _closed: bool = field(default=False, repr=False)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the process (shutdown over the channel, then SIGTERM, then SIGKILL)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.scene.call("shutdown")
        except Exception:
            pass
        self.scene.close()
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                self.proc.wait(3)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def start_cell_process(sim_url: str, *, timeout_s: float = START_TIMEOUT_S) -> SimCellProcess:
    """Start a new sim-cell process for ``sim_url`` and wait until it serves."""
    from sinref_app.drivers.sim.cell import CellConfig

    CellConfig.from_url(sim_url)  # a bad URL is refused here, before a process starts
    proc = subprocess.Popen([sys.executable, "-m", "sinref_app.drivers.sim.server", "--url", sim_url,
                             "--parent-pid", str(os.getpid())],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=None, text=True)
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(proc.stdout.readline()), daemon=True)
    reader.start()
    reader.join(timeout_s)
    if not line or not line[0].strip():
        proc.kill()
        proc.wait()
        raise SimulationError(f"the simulated cell {sim_url!r} did not start within {timeout_s:.0f} s"
                              if not line else f"the simulated cell {sim_url!r} exited while starting (code {proc.returncode})")
    try:
        ready = json.loads(line[0])
    except ValueError:
        proc.kill()
        raise SimulationError(f"the simulated cell {sim_url!r} printed {line[0][:200]!r} instead of its ready line") from None
    if not ready.get("ready"):
        proc.wait(5)
        raise SimulationError(f"the simulated cell {sim_url!r} refused to start: {ready.get('error', 'no reason')}")
    scene = RemoteScene(ready["control"], bytes.fromhex(ready["authkey"]))
    return SimCellProcess(sim_url, {k: ready[k] for k in ("camera", "robot", "gripper")}, scene, proc)


_PROCESSES: dict[tuple, SimCellProcess] = {}
_LOCK = threading.Lock()


def cell_process(sim_url: str) -> SimCellProcess:
    """The running process of the cell behind ``sim_url`` (started on first use; one per cell)."""
    from sinref_app.drivers.sim.cell import cell_key

    key = cell_key(sim_url)
    with _LOCK:
        p = _PROCESSES.get(key)
        if p is None or not p.alive():
            p = start_cell_process(sim_url)
            _PROCESSES[key] = p
        return p


def find_cell_process(sim_url: str) -> SimCellProcess | None:
    """The running process of ``sim_url``'s cell, or None (never starts one)."""
    from sinref_app.drivers.sim.cell import cell_key

    with _LOCK:
        p = _PROCESSES.get(cell_key(sim_url))
    return p if p is not None and p.alive() else None


def close_cell_process(sim_url: str) -> None:
    """Stop the cell's process (the next :func:`cell_process` starts a fresh cell)."""
    from sinref_app.drivers.sim.cell import cell_key

    with _LOCK:
        p = _PROCESSES.pop(cell_key(sim_url), None)
    if p is not None:
        p.close()


@atexit.register
def _close_all() -> None:
    with _LOCK:
        procs = list(_PROCESSES.values())
        _PROCESSES.clear()
    for p in procs:
        try:
            p.close(timeout_s=3)
        except Exception:
            pass


__all__ = ["RemoteScene", "SimCellProcess", "cell_process", "close_cell_process", "find_cell_process",
           "start_cell_process"]
