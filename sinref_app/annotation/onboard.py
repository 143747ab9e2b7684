"""The onboarding API every flow calls (teach, demo, grasp-all trials, the app, the CLI).

``onboard_view(rgb, depth_m, intrinsics, board, *, name, operator=None, out=None)`` annotates one
RGB-D view: board pose, proposed box, the operator's nudges, the reference record. ``operator`` is
``operator(session) -> presses``: the simulated operator in tests and demos, the widget's human
in the app (it drives the same session), None = accept the proposal. With ``out`` the work in
progress is autosaved next to it and the record + ``annotation.json`` are saved there (atomic).

``add_view(object_dir, rgb, depth_m, intrinsics, board, ...)`` annotates another picture of the
same object, registers it against the object's first view with the geometric estimator, and
(when accepted) stores it as ``object_dir/views/<k>`` in the first view's object frame.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sinref_app.annotation.session import AnnotationSession
from sinref_app.annotation.truth import BoxError
from sinref_app.errors import EstimationError
from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord


@dataclass
class OnboardResult:
    """``record``: the reference; ``presses``: key presses the operator made; ``proposal_error`` /
    ``final_error``: box errors against the truth where the operator knows it (simulated), else None;
    ``timings``: seconds (``board_s``, ``proposal_s``, ``operator_s``, ``save_s``, ``total_s``)."""

    record: ReferenceRecord
    session: AnnotationSession
    presses: int
    proposal_error: BoxError | None = None
    final_error: BoxError | None = None
    timings: dict[str, float] = field(default_factory=dict)
    out: Path | None = None
    resumed: bool = False


def onboard_view(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, board, *, name: str,
                 operator=None, out: str | os.PathLike | None = None) -> OnboardResult:
    """Annotate one view (see the module docstring). ``board``: a BoardSpec or a board name/path.

    Raises
    ------
    BoardNotVisibleError, ObjectNotFoundError, InvalidDepthError, IntrinsicsError, InvalidMaskError,
    AutosaveMismatchError, OutputNotWritableError
    """
    from sinref_app.annotation.store import open_session, save_annotation

    t0 = time.perf_counter()
    resumed = False
    if out is not None:
        session, resumed = open_session(rgb, depth_m, intrinsics, board, name=name, out=out)
    else:
        session = AnnotationSession.start(rgb, depth_m, intrinsics, board, name=name)
    err_fn = getattr(operator, "box_error", None)
    proposal_error = err_fn(session.proposal.box) if err_fn else None
    t1 = time.perf_counter()
    presses = int(operator(session)) if operator is not None else 0
    t2 = time.perf_counter()
    record = session.to_record()
    if out is not None:
        save_annotation(session, out, extra={"operator": type(operator).__name__ if operator else "accepted proposal"})
    t3 = time.perf_counter()
    timings = dict(session.timings_s)
    timings.update({"operator_s": t2 - t1, "save_s": t3 - t2, "total_s": t3 - t0})
    return OnboardResult(record, session, presses, proposal_error, err_fn(session.box) if err_fn else None,
                         timings, None if out is None else Path(out), resumed)


@dataclass
class AddViewResult:
    """A further view registered against the object's first view (not stored until accepted)."""

    record: ReferenceRecord | None
    estimate: object  # PoseEstimate
    overlay: np.ndarray  # the new view's rgb with the first view's points drawn at the estimate
    session: AnnotationSession
    presses: int
    saved: Path | None = None
    estimator_name: str = "geometric"


def default_registration_estimator():
    """The geometric estimator with the plausibility gates: what registers a further view unless
    the caller (the app, through its estimator registry) passes another one."""
    from sinref_app.estimation.geometric import GeometricEstimator
    from sinref_app.estimation.plausibility import gate_estimator

    return gate_estimator(GeometricEstimator())


def register_view(object_dir: str | os.PathLike, session: AnnotationSession, *, estimator=None) -> AddViewResult:
    """Register the annotated view ``session`` (its box gives the mask) against the first view of
    the object in ``object_dir``: ``T_obj2cam`` in the FIRST view's object frame, plus the overlay
    for the operator's check. Nothing is stored (see :func:`accept_view`).

    Raises
    ------
    EstimationError
        the registration found no pose.
    """
    from sinref_app.annotation.store import load_object_views
    from sinref_app.estimation.overlay import draw_pose_overlay

    estimator = estimator if estimator is not None else default_registration_estimator()
    first = load_object_views(object_dir)[0]
    mask = session.mask()
    intr = session.intrinsics
    est = estimator.estimate(first, session.rgb, session.depth_m, intr, mask)
    if not est.ok:
        raise EstimationError(f"the new view could not be registered against {object_dir}: {est.reason}")
    pts, _ = first.cloud_obj()
    overlay = draw_pose_overlay(session.rgb, intr, est.T_obj2cam, pts, first.box_size_m, first.box_center_m)
    rec = ReferenceRecord(name=first.name, rgb=session.rgb, depth_m=session.depth_m, mask=mask, intrinsics=intr,
                          T_obj2cam=np.asarray(est.T_obj2cam), box_size_m=first.box_size_m,
                          box_center_m=first.box_center_m, obj_id=first.obj_id, symmetric=first.symmetric,
                          notes=f"further view registered with {estimator.name} (score {est.score:.3f})")
    rec.validate()
    return AddViewResult(rec, est, overlay, session, session.presses, estimator_name=estimator.name)


def accept_view(result: AddViewResult, object_dir: str | os.PathLike) -> Path:
    """Store a registered view as ``object_dir/views/<k>`` (atomic); returns its folder."""
    from sinref_app.annotation.store import save_view

    hist = result.session.history()
    hist["registration"] = {"estimator": result.estimator_name, **result.estimate.to_json()}
    result.saved = save_view(result.record, hist, object_dir)
    return result.saved


def add_view(object_dir: str | os.PathLike, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics,
             board, *, operator=None, estimator=None, accept: bool | None = True) -> AddViewResult:
    """Annotate another view of the object in ``object_dir`` (``operator`` nudges its box, which
    gives the mask), register it against the first view (:func:`register_view`) and, if ``accept``,
    store it (:func:`accept_view`). ``estimator``: a :class:`~sinref_app.estimation.interface.PoseEstimator`
    (default :func:`default_registration_estimator`).

    Raises
    ------
    EstimationError
        the registration found no pose (the view is not stored).
    """
    from sinref_app.annotation.store import load_object_views

    first = load_object_views(object_dir)[0]
    session = AnnotationSession.start(rgb, depth_m, intrinsics, board, name=first.name)
    if operator is not None:
        operator(session)
    res = register_view(object_dir, session, estimator=estimator)
    if accept:
        accept_view(res, object_dir)
    return res
