"""What the simulated cell's control channel offers (runs inside the sim-cell process).

Every method takes and returns plain data (numbers, lists, numpy arrays, small dataclasses) so it
can cross the channel. Three groups:

- **facts** of the cell that a real cell has from its configuration and calibration files
  (:meth:`SceneService.facts`: camera mount, TCP, finger axis, views, bin, safety limits);
- the **arm's kinematic model** (:meth:`reachable`, :meth:`view_joints`, :meth:`fk`): the stand-in
  arm's IK, solved on a kinematic twin (nothing moves);
- **scene actions and ground truth**, for harnesses only (staging an object on the board, trial
  scenes, object poses, visible masks, model vertices).

Frames: world = robot base (z up, table top z = 0); metres.
"""

from __future__ import annotations

import numpy as np

from sinref_app.errors import SimulationError


class SceneService:
    """The control calls of one simulated cell (see module docstring)."""

    def __init__(self, url: str) -> None:
        from sinref_app.drivers.sim.trials import SimCellHooks

        self.hooks = SimCellHooks(url)
        self.cell = self.hooks.cell
        self._pools: dict[str, object] = {}
        self._facts = self._read_facts()  # now, with the fingers open (their axis is read off them)

    # -- facts ---------------------------------------------------------------------------------
    def facts(self) -> dict:
        return dict(self._facts)

    def _read_facts(self) -> dict:
        h = self.hooks
        return {"T_cam2flange": h.T_cam2flange_mount(), "T_tcp2flange": h.T_tcp2flange(),
                "finger_axis_tcp": h.finger_axis_tcp(), "find_view": h.find_view(),
                "extra_views": h.extra_find_views(), "bin_drop": h.bin_drop(), "limits": h.default_limits(),
                "board_centre": h.board_centre() if self.cell.board is not None else None,
                "T_board2world": self.cell.T_board2world, "stand_in": "Franka Panda (pybullet_data) for the MOTOMAN-MH12"}

    # -- kinematic model -------------------------------------------------------------------------
    def reachable(self, T_flange2base) -> bool:
        return bool(self.hooks.reachable(np.asarray(T_flange2base, float)))

    def view_joints(self, T_flange2base):
        return self.hooks.view_joints(np.asarray(T_flange2base, float))

    def fk(self, q) -> np.ndarray:
        return self.hooks.fk(np.asarray(q, float))

    # -- scene actions (harness) -----------------------------------------------------------------
    def object_names(self) -> list[str]:
        return list(self.cell.objects)

    def board_centre(self) -> np.ndarray:
        return self.hooks.board_centre()

    def view_pose(self, target, azim_deg: float, elev_deg: float, dist: float, up=(0.0, 0.0, 1.0)) -> np.ndarray:
        return self.hooks.view_pose(target, azim_deg, elev_deg, dist, up=up)

    def stage_on_board(self, name: str, yaw: float = 0.0):
        return self.hooks.stage_on_board(name, yaw)

    def staged_pose(self, name: str) -> np.ndarray:
        return self.hooks.staged[name]

    def restore(self, token) -> None:
        self.hooks.restore(token)

    def rearrange(self, names: list[str], seed: int) -> None:
        self.hooks.rearrange(names, seed)

    def settle(self, steps: int = 120) -> None:
        self.hooks.settle(steps)

    def clear_objects(self) -> None:
        self.hooks.clear_objects()

    def park_robot(self) -> None:
        self.hooks.park_robot()

    def _pool(self, kind: str) -> list:
        from sinref_app.drivers.sim.trials import distractor_pool, graspable_pool

        if kind not in self._pools:
            self._pools[kind] = graspable_pool() if kind == "graspable" else distractor_pool()
        return self._pools[kind]  # type: ignore[return-value]

    def pool_names(self, kind: str) -> list[str]:
        """Object names of the trial pools (``"graspable"`` or ``"distractor"``)."""
        return [a.name for a in self._pool(kind)]

    def add_box(self, name: str, size_m, T_obj2world, mass_kg: float = 0.15) -> None:
        """A dynamic box-shaped part of ``size_m`` (x, y, z) at ``T_obj2world``, settled."""
        self.cell.add_box(name, tuple(float(v) for v in size_m), np.asarray(T_obj2world, float), mass_kg=mass_kg)
        self.cell.step(60)

    def place_alone(self, name: str) -> None:
        """Only ``name`` (a graspable-pool object) in the cell, resting upright at the trial centre."""
        from sinref_app.drivers.sim.trials import TRIAL_CENTRE
        from sinref_app.geometry.transforms import make_T
        from sinref_app.sim.randomiser import rest_height

        asset = next((a for a in self._pool("graspable") if a.name == name), None)
        if asset is None:
            raise SimulationError(f"{name!r} is not in the graspable pool")
        self.hooks.clear_objects()
        self.hooks.park_robot()
        R = np.eye(3)
        self.cell.add_asset(asset, make_T(R, [TRIAL_CENTRE[0], TRIAL_CENTRE[1], rest_height(asset, R) + 0.003]),
                            name=asset.name)
        self.hooks.assets[asset.name] = asset

    def setup_trial(self, index: int, seed: int, placement: str, target_names: list[str]):
        """Lay out one trial scene (:func:`~sinref_app.drivers.sim.trials.setup_trial`) from the
        graspable objects named and the distractor pool; returns its
        :class:`~sinref_app.drivers.sim.trials.TrialScene`."""
        from sinref_app.drivers.sim.trials import setup_trial

        targets = [a for a in self._pool("graspable") if a.name in set(target_names)]
        return setup_trial(self.hooks, index, seed, placement, targets, self._pool("distractor"))

    # -- ground truth (scoring only) ---------------------------------------------------------------
    def object_pose(self, name: str) -> np.ndarray:
        return self.cell.object_pose(name)

    def in_bin(self, name: str) -> bool:
        return self.hooks.in_bin(name)

    def truth_visible_mask(self, name: str):
        return self.hooks.truth_visible_mask(name)

    def last_T_cam2world(self) -> np.ndarray:
        t = self.hooks.camera.last_truth
        if t is None:
            raise SimulationError("no frame has been captured yet")
        return t.T_cam2world

    def model_vertices(self, name: str) -> np.ndarray:
        return np.asarray(self.hooks.asset(name).vertices, float)

    def hull_vertices(self, name: str) -> np.ndarray:
        return np.asarray(self.hooks.asset(name).hull_vertices, float)

__all__ = ["SceneService"]
