"""The simulated operator: knows the simulator's true box and presses, each time, the key that
reduces the box error most, until the box is within tolerance or the press budget is spent.

Used by the demos, the benchmark and the tests (never by a product flow on real data). The error
it minimises is ``|centre error| + sum |side error| + |yaw error| * r`` (metres; ``r`` = half the
true footprint's diagonal, so a yaw error counts as the distance it moves the box's corners). The
stop rule is the issue's tolerance (:func:`sinref_app.annotation.truth.BoxError.within`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sinref_app.annotation.box import Box
from sinref_app.annotation.nudges import Action, all_actions, apply_action
from sinref_app.annotation.truth import BoxError, TrueBox, box_error, matched_truth, true_box

DEFAULT_BUDGET = 60


class SimulatedOperator:
    """``operator(session) -> presses`` (the :func:`sinref_app.annotation.onboard.onboard_view`
    protocol). ``press(session, action)`` performs a press (default: ``session.apply``; the widget
    test sends the action's key instead)."""

    def __init__(self, truth: TrueBox, *, budget: int = DEFAULT_BUDGET,
                 press: Callable[[object, Action], None] | None = None) -> None:
        self.truth = truth
        self.budget = int(budget)
        self.press = press or (lambda session, a: session.apply(a))
        self._actions = all_actions()
        #: what the teach flow lists among the run's stand-ins
        self.stand_in = "annotator key presses from the simulated operator (it knows the simulator's truth)"
        self._r = float(np.linalg.norm(truth.box.size[:2]) / 2)
        self.log: list[tuple[str, BoxError]] = []

    def box_error(self, box: Box) -> BoxError:
        return box_error(box, self.truth)

    def cost(self, box: Box) -> float:
        ref, dyaw = matched_truth(self.truth, box.yaw_rad)
        return float(np.linalg.norm(box.centre - ref.centre) + np.abs(box.size - ref.size).sum() + dyaw * self._r)

    def best_action(self, box: Box) -> Action | None:
        """The action that lowers :meth:`cost` most, or None if none lowers it."""
        c0 = self.cost(box)
        best, best_c = None, c0 - 1e-9
        for a in self._actions:
            c = self.cost(apply_action(box, a))
            if c < best_c:
                best, best_c = a, c
        return best

    def __call__(self, session) -> int:
        presses = 0
        while presses < self.budget and not self.box_error(session.box).within():
            a = self.best_action(session.box)
            if a is None:
                break
            self.press(session, a)
            presses += 1
            self.log.append((a.name, self.box_error(session.box)))
        return presses


def operator_for_sim_object(cell, name: str, asset=None, **kw) -> SimulatedOperator:
    """A simulated operator for object ``name`` of a sim cell, from its current pose (truth)."""
    from sinref_app.drivers.sim.staging import asset_for

    asset = asset or asset_for(cell, name)
    return SimulatedOperator(true_box(asset.hull_vertices, cell.object_pose(name), cell.T_board2world), **kw)


def operator_for_scene(scene, name: str, **kw) -> SimulatedOperator:
    """A simulated operator for object ``name`` of a simulated cell reached through its scene
    control (:class:`~sinref_app.drivers.sim.process.RemoteScene`): the truth is read over the
    control channel (the object's pose, its hull, the board's pose)."""
    T_board2world = scene.facts()["T_board2world"]
    return SimulatedOperator(true_box(scene.hull_vertices(name), scene.object_pose(name), T_board2world), **kw)


class SceneOperator:
    """A simulated operator that reads the truth when the annotation starts (after the object was
    staged on the board), through a simulated cell's scene control; for harnesses only."""

    stand_in = "annotator key presses from the simulated operator (it knows the simulator's truth)"

    def __init__(self, scene, name: str, **kw) -> None:
        self.scene, self.name, self.kw = scene, name, kw
        self.log: list[tuple[str, BoxError]] = []

    def __call__(self, session) -> int:
        op = operator_for_scene(self.scene, self.name, **self.kw)
        presses = op(session)
        self.log = op.log
        return presses
