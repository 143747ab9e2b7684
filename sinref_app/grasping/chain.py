"""The transform chain from a camera-frame pose estimate to robot targets, and the confidence gate.

Conventions (``T_a2b`` maps points of frame a into frame b; metres):

- ``T_obj2cam``: the estimator's pose of the object in the (eye-in-hand) camera frame;
- ``T_cam2flange``: the hand-eye calibration (camera mounted on the flange);
- ``T_flange2base``: the robot's reported flange pose at the moment of the capture;
- ``T_tcp2flange``: the tool centre point (between the fingertips) in the flange frame.

``T_obj2base = T_flange2base . T_cam2flange . T_obj2cam``. A grasp is planned as a TCP target
``T_tcp2base``; the robot is commanded with the flange target ``T_flange2base = T_tcp2base .
T_flange2tcp`` where ``T_flange2tcp = inv(T_tcp2flange)``. The paper's ``T_o2t`` (object in the
tool frame at the grasp) is ``inv(T_tcp2base) . T_obj2base``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sinref_app.geometry.transforms import check_T, compose, invert_T

#: default minimum estimator score for a pose to be grasped (the geometric estimator's fit score,
#: in [0, 1]); below it the pose is rejected with a reason. Chosen on the sim cell (docs/grasping.md):
#: poses within 1.5 cm scored 0.06-0.96 there, the implausible ones 0.0-0.04 (the score does not
#: separate axis flips: those scored up to 0.29).
DEFAULT_MIN_SCORE = 0.05


def obj2base(T_flange2base: ArrayLike, T_cam2flange: ArrayLike, T_obj2cam: ArrayLike) -> NDArray[np.float64]:
    """``T_obj2base = T_flange2base . T_cam2flange . T_obj2cam`` (each checked rigid)."""
    return compose(check_T(T_flange2base, atol=1e-4), check_T(T_cam2flange, atol=1e-4), check_T(T_obj2cam, atol=1e-4))


def flange_target(T_tcp2base: ArrayLike, T_tcp2flange: ArrayLike) -> NDArray[np.float64]:
    """The flange pose that puts the TCP at ``T_tcp2base``: ``T_tcp2base . inv(T_tcp2flange)``."""
    return compose(check_T(T_tcp2base, atol=1e-4), invert_T(check_T(T_tcp2flange, atol=1e-4)))


def obj2tool(T_obj2base: ArrayLike, T_tcp2base: ArrayLike) -> NDArray[np.float64]:
    """The paper's ``T_o2t``: the object's pose in the tool frame when the TCP is at ``T_tcp2base``."""
    return compose(invert_T(check_T(T_tcp2base, atol=1e-4)), check_T(T_obj2base, atol=1e-4))


@dataclass(frozen=True)
class GateResult:
    accepted: bool
    reason: str = ""


def confidence_gate(score: float, min_score: float = DEFAULT_MIN_SCORE, *, identity_score: float | None = None,
                    min_identity: float = 0.0) -> GateResult:
    """Accept a pose for grasping only if its fit score (and identification score, when given) is high
    enough; otherwise say why. Non-finite scores are rejected."""
    if not np.isfinite(score):
        return GateResult(False, f"pose score is not finite ({score})")
    if score < min_score:
        return GateResult(False, f"pose score {score:.2f} is below the grasp threshold {min_score:.2f}")
    if identity_score is not None and (not np.isfinite(identity_score) or identity_score < min_identity):
        return GateResult(False, f"identification score {identity_score:.2f} is below {min_identity:.2f}")
    return GateResult(True)




#: the gripper's opening after a close may differ from the annotated box side by this much (mm)
#: before it is flagged: the annotated box reads short by up to ~6 mm, the pads sit ~2 mm inside
#: the reported opening, and round or tapered parts are narrower than their box at the grasp
GRIP_WIDTH_TOL_MM = 12.0
#: an opening at or below this (mm) is a close on nothing
GRIP_EMPTY_MM = 3.0


def grip_width_check(opening_mm: float | None, expected_mm: float, tol_mm: float = GRIP_WIDTH_TOL_MM) -> str:
    """Compare the gripper's reported opening after a close with the width the plan expected (the
    annotated box side across the fingers): "empty" (closed on nothing), "narrower" (caught on an
    edge, a smaller part, or a round part off its widest line), "wider" (a bigger part than planned:
    the wrong one, or a pose turned so another side is between the fingers), "ok", or "unknown"
    when the gripper reports no opening."""
    if opening_mm is None or not np.isfinite(opening_mm):
        return "unknown"
    if opening_mm <= GRIP_EMPTY_MM:
        return "empty"
    if opening_mm < expected_mm - tol_mm:
        return "narrower"
    if opening_mm > expected_mm + tol_mm:
        return "wider"
    return "ok"


__all__ = ["DEFAULT_MIN_SCORE", "GRIP_EMPTY_MM", "GRIP_WIDTH_TOL_MM", "GateResult", "confidence_gate", "flange_target",
           "grip_width_check", "obj2base", "obj2tool"]
