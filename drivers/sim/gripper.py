"""Simulated parallel gripper (``Gripper`` protocol): the Panda fingers as a DH PGI-140-80.

``force`` in [0, 1] maps to the PGI's force register (clipped to its 20-100 % range) of 140 N
(``CellConfig.max_force_n``, URL option ``force=``) and
becomes each finger motor's force limit; ``speed`` scales the finger speed (50 mm/s at 100 %, at least 10 %).
``position`` is the opening as a fraction of the 80 mm stroke (0 closed, 1 open), as the DH
registers. A close that stops short of its target with both fingers touching the same object
reports ``OBJECT_CAUGHT`` (the DH "object caught" state); if the object later slips out and the
fingers travel on, the status becomes ``OBJECT_DROPPED``. Nothing is attached or teleported:
whether an object stays in the hand is decided by contact friction alone.

The catch is latched by the command, never by a status read: a waited move (``wait=True``, what
the flows use) that ends with the part caught latches it, and a later ``status()`` reports
``OBJECT_DROPPED`` once the fingers travel on. ``status()`` only reads (polling it, or not, changes
nothing); after a ``wait=False`` close it reads the fingers as they are, without the latch.
"""

from __future__ import annotations

import numpy as np

from sinref_app.drivers.interfaces import GripperStatus, GripState
from sinref_app.drivers.sim.cell import (
    PGI_MAX_FINGER_SPEED_M_S,
    PGI_MIN_FORCE_FRACTION,
    PGI_STROKE_M,
    SimCell,
)
from sinref_app.errors import DeviceFaultError

CAUGHT_GAP_M = 0.002  # stopped this far (total opening) before the target = blocked by an object
SETTLED_SPEED_M_S = 0.002  # finger speed below which the fingers count as stopped


class SimGripper:
    """Gripper protocol on a :class:`SimCell`."""

    def __init__(self, cell: SimCell) -> None:
        self.cell = cell
        self._initialized = False
        self._target = 1.0
        self._caught = False
        self._held: int | None = None

    # -- helpers -----------------------------------------------------------------------------

    def _opening_m(self) -> float:
        return float(self.cell.finger_positions().sum())

    def _settled(self) -> bool:
        return bool(np.abs(self.cell.finger_velocities()).max() < SETTLED_SPEED_M_S)

    def _common_contact(self) -> int | None:
        left, right = self.cell.finger_contacts()
        both = left & right
        return min(both) if both else None

    def _state(self) -> tuple[GripState, int | None]:
        """(state, body held) from the fingers and the latch; reads only."""
        opening = self._opening_m()
        target_m = self._target * PGI_STROKE_M
        held = self._common_contact()
        blocked = opening > target_m + CAUGHT_GAP_M
        if self._caught and not (blocked and held is not None):
            return GripState.OBJECT_DROPPED, None  # the fingers moved on after a catch: the object slipped out
        if not self._settled():
            return GripState.MOVING, held
        if blocked and held is not None:
            return GripState.OBJECT_CAUGHT, held
        return GripState.ARRIVED, None

    # -- protocol ------------------------------------------------------------------------------

    def initialize(self, timeout_s: float = 10.0) -> None:
        """Home (open fully), like the DH 0x01 initialisation."""
        self._initialized = True
        self.move_to(1.0, 0.5, 1.0, wait=True, timeout_s=timeout_s)
        self._caught, self._held = False, None

    def open(self, speed: float = 0.5, *, wait: bool = True, timeout_s: float = 5.0) -> GripperStatus:
        st = self.move_to(1.0, 0.3, speed, wait=wait, timeout_s=timeout_s)
        self._caught, self._held = False, None
        return st

    def close(self, force: float = 0.3, speed: float = 0.5, *, wait: bool = True, timeout_s: float = 5.0) -> GripperStatus:
        return self.move_to(0.0, force, speed, wait=wait, timeout_s=timeout_s)

    def move_to(self, position: float, force: float = 0.3, speed: float = 0.5, *, wait: bool = True,
                timeout_s: float = 5.0) -> GripperStatus:
        if not self._initialized:
            raise DeviceFaultError("gripper not initialised; call initialize() first")
        for name, v in (("position", position), ("force", force), ("speed", speed)):
            if not (0.0 <= float(v) <= 1.0):
                raise ValueError(f"{name} must be a fraction in [0, 1], got {v}")
        cell = self.cell
        with cell.lock:
            self._target = float(position)
            cell.finger_target = float(position) * PGI_STROKE_M / 2
            cell.finger_force_n = max(float(force), PGI_MIN_FORCE_FRACTION) * cell.config.max_force_n
            cell.finger_speed = max(float(speed), 0.1) * PGI_MAX_FINGER_SPEED_M_S  # slower would read as "stopped"
            self._caught, self._held = False, None
        if wait:
            t0 = cell.sim_time
            cell.step(24)  # let the fingers start moving
            while cell.sim_time - t0 < timeout_s:
                cell.step(12)
                if self._settled():
                    break
            state, held = self._state()
            if state in (GripState.OBJECT_CAUGHT, GripState.MOVING) and held is not None \
                    and self._opening_m() > self._target * PGI_STROKE_M + CAUGHT_GAP_M:
                # the command's own result (a part still settling counts): latched for "dropped"
                self._caught, self._held = True, held
        return self.status()

    def status(self) -> GripperStatus:
        opening = self._opening_m()
        return GripperStatus(self._initialized, opening / PGI_STROKE_M, self._state()[0], opening * 1000.0)

    @property
    def force_n(self) -> float:
        """The current force limit per finger (N)."""
        return float(self.cell.finger_force_n)
