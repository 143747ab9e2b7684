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


def _device(url: str, attr: str, factory):
    """The cell's single device stored as ``cell.<attr>``, created on first use."""
    cell = get_cell(url)
    with cell.lock:
        if getattr(cell, attr, None) is None:
            setattr(cell, attr, factory(cell))
        return getattr(cell, attr)


def open_camera(url: str = "sim://"):
    """The cell's eye-in-hand :class:`~sinref_app.drivers.sim.camera.SimCamera` (one per cell)."""
    from sinref_app.drivers.sim.camera import SimCamera

    return _device(url, "_camera", SimCamera)


def open_robot(url: str = "sim://"):
    """The cell's :class:`~sinref_app.drivers.sim.robot.SimRobot` (one per cell)."""
    from sinref_app.drivers.sim.robot import SimRobot

    return _device(url, "_robot", SimRobot)


def open_gripper(url: str = "sim://"):
    """The cell's :class:`~sinref_app.drivers.sim.gripper.SimGripper` (one per cell)."""
    from sinref_app.drivers.sim.gripper import SimGripper

    return _device(url, "_gripper", SimGripper)
