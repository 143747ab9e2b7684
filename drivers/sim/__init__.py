"""Simulated cell backends (``sim://`` URLs): camera, robot and gripper sharing one pybullet cell.

URL: ``sim://[NAME][?seed=N&objects=ycb:003,lm:ape|none&board=0|1&scale=0.5&reach=1.44&noise=0|1&force=140]``.
All ``open_*`` calls with the same URL (same name and options) share ONE :class:`SimCell`, so
robot motion moves the eye-in-hand camera and the gripper acts on the same objects.
See :mod:`sinref_app.drivers.sim.cell` for the stand-ins (Franka Panda for the MOTOMAN-MH12,
Panda fingers with the DH PGI-140-80's stroke and force range).
"""

from __future__ import annotations

from sinref_app.drivers.sim.cell import CellConfig, SimCell, close_cell, get_cell

__all__ = ["CellConfig", "SimCell", "close_cell", "get_cell", "open_camera", "open_gripper", "open_robot"]


def open_camera(url: str = "sim://"):
    """The cell's eye-in-hand :class:`~sinref_app.drivers.sim.camera.SimCamera` (one per cell)."""
    from sinref_app.drivers.sim.camera import SimCamera

    cell = get_cell(url)
    with cell.lock:
        if getattr(cell, "_camera", None) is None:
            cell._camera = SimCamera(cell)
        return cell._camera


def open_robot(url: str = "sim://"):
    """The cell's :class:`~sinref_app.drivers.sim.robot.SimRobot` (one per cell)."""
    from sinref_app.drivers.sim.robot import SimRobot

    cell = get_cell(url)
    with cell.lock:
        if getattr(cell, "_robot", None) is None:
            cell._robot = SimRobot(cell)
        return cell._robot


def open_gripper(url: str = "sim://"):
    """The cell's :class:`~sinref_app.drivers.sim.gripper.SimGripper` (one per cell)."""
    from sinref_app.drivers.sim.gripper import SimGripper

    cell = get_cell(url)
    with cell.lock:
        if getattr(cell, "_gripper", None) is None:
            cell._gripper = SimGripper(cell)
        return cell._gripper
