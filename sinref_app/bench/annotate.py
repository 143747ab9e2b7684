"""``sinref bench annotate``: the annotator on every bench object standing on the sim cell's board.

Per object and seed: the object stands on the board turned by a random yaw; the wrist camera looks
at it from a jittered teach view (rendered as the sim camera does); the annotator proposes a box;
the simulated operator nudges it to the tolerance (5 mm / 5 mm / 2 deg). Reported: the proposal's
box error before any press, the presses, the software time per proposal (board pose + proposal)
and per press (nudge + mask + image overlay [+ the 3-D preview render with ``--preview``]).

Pose recall: the object is then put down elsewhere on the table (another yaw) and seen from
``--queries`` other views; the geometric estimator runs against the annotator's reference and
against a reference made from ground truth (same teach frame, true pose and renderer mask). The
annotator's object frame is not the model's, so it is scored frame-independently: the estimated
relative motion ``T_q . T_r^-1`` applied to the true reference pose, against the true query pose,
ADD(-S) below 0.1 d with the object's true model. Query masks come from the renderer's segmentation
(stand-in for an instance segmenter, as in the demo).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

BOARD = "opencv_tutorial_5x7"
ADD_THRESHOLD = 0.1  # of the diameter


@dataclass
class ObjectRun:
    name: str
    seed: int
    ok: bool = True
    reason: str = ""
    proposal_error: dict = field(default_factory=dict)
    final_error: dict = field(default_factory=dict)
    presses: int = 0
    within: bool = False
    proposal_s: float = 0.0
    save_s: float = 0.0
    proposal_cpu_s: float = 0.0
    press_s: list[float] = field(default_factory=list)
    preview_s: list[float] = field(default_factory=list)
    #: CPU seconds of this process (all its threads, llvmpipe's included): what the step costs on
    #: cores of its own, meaningful on a shared, loaded machine where wall time is not
    press_cpu_s: list[float] = field(default_factory=list)
    preview_cpu_s: list[float] = field(default_factory=list)
    add_annot: list[float] = field(default_factory=list)  # ADD(-S) / diameter per query
    add_gt: list[float] = field(default_factory=list)


def _rng(seed: int, k: int) -> np.random.Generator:
    return np.random.default_rng([2027, seed, k])


def run_object(cell, asset, seed: int, k: int, *, queries: int = 2, estimator=None, preview=None,
               board=None, out_root=None, widget=None) -> ObjectRun:
    """One object, one seed (see the module docstring). ``preview``: a renderer with
    ``render(session) -> image`` timed per press, or None. ``out_root``: a folder; the press time
    then includes the autosave (as in the product) and the record is saved there. ``widget``: an
    :class:`~sinref_app.ui.annotator_widget.AnnotatorWidget`; presses are then key events sent to it
    (press time = key event to updated image view; preview time = its 3-D preview render)."""
    from sinref_app.annotation.draw import draw_annotation
    from sinref_app.annotation.session import AnnotationSession
    from sinref_app.annotation.sim_operator import SimulatedOperator
    from sinref_app.annotation.store import Autosaver, save_annotation
    from sinref_app.annotation.truth import true_box
    from sinref_app.drivers.sim import staging
    from sinref_app.errors import SinrefError
    from sinref_app.geometry.transforms import invert_T, make_T, rotvec_to_R
    from sinref_app.io.reference import ReferenceRecord
    from sinref_app.metrics.pose_errors import add_or_adds
    from sinref_app.sim.scene import SCENE_CENTRE

    name = asset.name
    run = ObjectRun(name, seed)
    rng = _rng(seed, k)
    snap, T_r = staging.staged_view(cell, name, float(rng.uniform(-np.pi, np.pi)), asset=asset, noise_seed=seed,
                                    azim_deg=180.0 + rng.uniform(-15, 15), elev_deg=rng.uniform(58, 70))
    truth = true_box(asset.hull_vertices, T_r, cell.T_board2world)
    timed: list[float] = []

    def press(session, a):
        if widget is not None:  # through the widget: the key event -> model -> image view (synchronous)
            from PySide6.QtCore import Qt
            from PySide6.QtTest import QTest

            from sinref_app.annotation.nudges import binding_for
            from sinref_app.ui.annotator_widget import qt_key_for

            key, coarse = binding_for(a)
            mod = Qt.KeyboardModifier.ShiftModifier if coarse else Qt.KeyboardModifier.NoModifier
            t, c = time.perf_counter(), time.process_time()
            QTest.keyClick(widget, qt_key_for(key), mod)
            timed.append(time.perf_counter() - t)
            run.press_cpu_s.append(time.process_time() - c)
            t, c = time.perf_counter(), time.process_time()
            widget.render_preview_now()
            run.preview_s.append(time.perf_counter() - t)
            run.preview_cpu_s.append(time.process_time() - c)
            return
        t, c = time.perf_counter(), time.process_time()
        session.apply(a)
        draw_annotation(session.rgb, session.intrinsics, session.observation.T_board2cam, session.box, session.mask())
        timed.append(time.perf_counter() - t)
        run.press_cpu_s.append(time.process_time() - c)
        if preview is not None:
            t, c = time.perf_counter(), time.process_time()
            preview.render(session)
            run.preview_s.append(time.perf_counter() - t)
            run.preview_cpu_s.append(time.process_time() - c)

    op = SimulatedOperator(truth, press=press)
    try:
        t, c = time.perf_counter(), time.process_time()
        s = AnnotationSession.start(snap.rgb, snap.depth_m, snap.intrinsics, board or BOARD, name=name)
        run.proposal_s = time.perf_counter() - t
        run.proposal_cpu_s = time.process_time() - c
        if out_root is not None:  # the product path: autosave after every press, atomic save at the end
            saver = Autosaver(out_root / f"{name}_{seed}")
            saver.write_frame(s)
            s.on_change.append(saver)
        run.proposal_error = op.box_error(s.proposal.box).to_dict()
        if widget is not None:
            widget.set_session(s)
            widget.render_preview_now()
        run.presses = op(s)
        fe = op.box_error(s.box)
        run.final_error, run.within = fe.to_dict(), fe.within()
        run.press_s = timed
        rec = s.to_record()
        if out_root is not None:
            t = time.perf_counter()
            save_annotation(s, out_root / f"{name}_{seed}")
            run.save_s = time.perf_counter() - t
    except SinrefError as e:
        run.ok, run.reason = False, str(e)
        staging.park(cell, name)
        return run
    body = cell.objects[name]
    T_cam_r = snap.T_cam2world
    T_r_true = invert_T(T_cam_r) @ T_r
    gt_rec = ReferenceRecord(name=name, rgb=snap.rgb, depth_m=snap.depth_m, mask=snap.seg == body,
                             intrinsics=snap.intrinsics, T_obj2cam=T_r_true, box_size_m=asset.bbox_size,
                             box_center_m=asset.bbox_min + asset.bbox_size / 2)
    # put it down elsewhere on the table, turned, on the face it stood on
    yaw = float(rng.uniform(-np.pi, np.pi))
    R = rotvec_to_R([0.0, 0.0, yaw]) @ T_r[:3, :3]
    xy = SCENE_CENTRE[:2] + rng.uniform(-0.06, 0.06, 2)
    staging.restore(cell, name, make_T(R, [xy[0], xy[1], T_r[2, 3] + 0.004]), settle_steps=240)
    T_q_obj = cell.object_pose(name)
    pts = asset.vertices[:: max(1, len(asset.vertices) // 2000)]
    symmetric = bool(getattr(asset.spec, "symmetries_discrete_mm", ()))
    d = float(asset.diameter)
    target = T_q_obj[:3, 3] + [0.0, 0.0, 0.03]
    for j in range(queries):
        T_cam_q = staging.camera_pose_looking_at(target, rng.uniform(120, 240), rng.uniform(40, 75), rng.uniform(0.45, 0.6))
        q = staging.snapshot(cell, T_cam_q, noise_seed=1000 * seed + 10 * k + j)
        mask = q.seg == body
        if mask.sum() < 50:
            continue
        T_q_true = invert_T(T_cam_q) @ T_q_obj
        e_a = estimator.estimate(rec, q.rgb, q.depth_m, q.intrinsics, mask)
        e_g = estimator.estimate(gt_rec, q.rgb, q.depth_m, q.intrinsics, mask)
        # annotator: relative motion estimated (T_q . T_r^-1 in its own frame) applied to the true reference pose
        run.add_annot.append(np.inf if not e_a.ok else
                             add_or_adds(e_a.T_obj2cam @ invert_T(rec.T_obj2cam) @ T_r_true, T_q_true, pts, symmetric) / d)
        run.add_gt.append(np.inf if not e_g.ok else add_or_adds(e_g.T_obj2cam, T_q_true, pts, symmetric) / d)
    staging.park(cell, name)
    return run


def run_benchmark(objects: list[str], seeds: list[int], *, queries: int = 2, scale: float = 1.0,
                  estimator_name: str = "geometric", preview: bool = False, widget: bool = False,
                  progress: Callable | None = None) -> list[ObjectRun]:
    """Every object x seed (see the module docstring). Ctrl-C keeps the runs done so far."""
    from sinref_app.drivers.sim import staging
    from sinref_app.drivers.sim.cell import close_cell, get_cell
    from sinref_app.app.estimators import make_estimator
    from sinref_app.geometry.transforms import make_T
    from sinref_app.sim.objects import load_asset, resolve_objects
    from sinref_app.sim.scene import PARK_POSITION

    import open3d  # noqa: F401 - its one-time import (~2 s) would otherwise land in the first proposal

    specs = resolve_objects(objects)
    assets = [load_asset(s) for s in specs]
    estimator = make_estimator(estimator_name)
    renderer = w = None
    if preview or widget:
        from sinref_app.ui.preview3d import PreviewRenderer

        renderer = PreviewRenderer()
    if widget:
        from PySide6.QtWidgets import QApplication

        from sinref_app.ui.annotator_widget import AnnotatorWidget

        app = QApplication.instance() or QApplication([])  # noqa: F841 - kept alive for the widget
        w = AnnotatorWidget(preview=renderer)
        w.resize(1200, 620)
        w.show()
    import tempfile
    from pathlib import Path

    runs: list[ObjectRun] = []
    bar = progress(total=len(assets) * len(seeds)) if progress else None
    tmp = tempfile.TemporaryDirectory(prefix="bench_annotate_")
    try:
        for seed in seeds:
            url = f"sim://bench-annotate?objects=none&seed={seed}&scale={scale}"
            cell = get_cell(url)
            try:
                for k, a in enumerate(assets):
                    if a.name not in cell.objects:
                        cell.add_asset(a, make_T(np.eye(3), np.array(PARK_POSITION) + [0.5 * k, 0, 0]), name=a.name)
                        staging.park(cell, a.name)
                    runs.append(run_object(cell, a, seed, k, queries=queries, estimator=estimator, preview=renderer,
                                           out_root=Path(tmp.name), widget=w))
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix_str(f"{a.name} presses={runs[-1].presses}")
            finally:
                close_cell(url)
    except KeyboardInterrupt:
        pass
    finally:
        if bar is not None:
            bar.close()
        tmp.cleanup()
    return runs


@dataclass
class TeachFlowRun:
    """One object through the app's own teach flow (``--teach-flow``): ``looks`` views the camera
    took, the proposal's ``size_mm`` and its border contact (``border_px`` object pixels on the
    image border, ``corners_out`` box corners outside the image), the simulated operator's
    ``presses`` and whether it reached the tolerance (``within``)."""

    name: str
    seed: int
    ok: bool = True
    reason: str = ""
    looks: int = 0
    size_mm: list = field(default_factory=list)
    border_px: int = 0
    corners_out: int = 0
    presses: int = 0
    within: bool = False
    seconds: float = 0.0


def run_teach_flow(objects: list[str], seeds: list[int], *, scale: float = 1.0,
                   progress: Callable | None = None) -> list[TeachFlowRun]:
    """Every object x seed through :func:`sinref_app.app.teach.prepare_teach_view`, the path the
    window's "Teach on board" / "Annotate frame" take: the simulated cell (its own process, reached
    through the drivers) stands the object on the board turned by a seeded yaw, the wrist camera
    goes to the teach view (looking again while the object is cut off), the annotator proposes, the
    simulated operator presses. One cell per seed with all the objects."""
    from sinref_app.annotation.framing import check_session
    from sinref_app.annotation.session import AnnotationSession
    from sinref_app.annotation.sim_operator import operator_for_scene
    from sinref_app.app.cell import CellSession
    from sinref_app.app.teach import _default_board, finish_teach_view, prepare_teach_view
    from sinref_app.drivers.registry import scene_for
    from sinref_app.drivers.sim.process import close_cell_process
    from sinref_app.errors import SinrefError

    board = _default_board()
    runs: list[TeachFlowRun] = []
    bar = None
    for seed in seeds:
        url = f"sim://bench-teach-flow?objects={','.join(objects)}&seed={seed}&scale={scale}"
        session = CellSession.open(url, url, url, assume_yes=True, auto_recover=True)
        try:
            scene = scene_for(session.requested_urls)
            names = scene.object_names()
            if bar is None and progress is not None:
                bar = progress(total=len(names) * len(seeds))
            for k, name in enumerate(names):
                run = TeachFlowRun(name, seed)
                framed: list = []
                t0 = time.perf_counter()
                try:
                    yaw = float(_rng(seed, k).uniform(-np.pi, np.pi))
                    frame, staged, T_back = prepare_teach_view(session, name, staging=scene, yaw=yaw,
                                                               on_framed=framed.append)
                    try:
                        s = AnnotationSession.start(frame.rgb, frame.depth_m, frame.intrinsics, board, name=name)
                        c = check_session(s)
                        run.looks = framed[0].looks if framed else 1
                        run.size_mm = [round(v * 1000) for v in s.proposal.box.size_m]
                        run.border_px, run.corners_out = c.border_px, c.corners_out
                        op = operator_for_scene(scene, name)  # the truth of the object as staged
                        run.presses = op(s)
                        run.within = op.box_error(s.box).within()
                    finally:
                        finish_teach_view(session, staged, T_back)
                except SinrefError as e:
                    run.ok, run.reason = False, str(e)
                    if session.robot.fault is not None:
                        session.recover_fault()
                run.seconds = time.perf_counter() - t0
                runs.append(run)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"{name} presses={run.presses}")
        finally:
            session.close()
            close_cell_process(url)
    return runs


def summarise_teach_flow(runs: list[TeachFlowRun]) -> dict:
    """Median and max presses, how many proposals touched the border, how many runs failed."""
    ok = [r for r in runs if r.ok]
    presses = sorted(r.presses for r in ok)
    return {"runs": len(runs), "failed": len(runs) - len(ok),
            "presses_median": float(np.median(presses)) if presses else None,
            "presses_max": max(presses) if presses else None,
            "on_border": sum(1 for r in ok if r.border_px or r.corners_out),
            "looked_again": sum(1 for r in ok if r.looks > 1),
            "within_tolerance": sum(1 for r in ok if r.within)}


def summarise(runs: list[ObjectRun]) -> dict:
    """Medians / maxima over the runs, recall at 0.1 d (annotator vs ground-truth references)."""
    ok = [r for r in runs if r.ok]
    presses = [r.presses for r in ok]
    press_s = [t for r in ok for t in r.press_s]
    prev_s = [t for r in ok for t in r.preview_s]
    prop_s = [r.proposal_s for r in ok]
    save_s = [r.save_s for r in ok if r.save_s > 0]
    a = [x for r in ok for x in r.add_annot]
    g = [x for r in ok for x in r.add_gt]

    def stats(v):
        return {"median": float(np.median(v)), "max": float(np.max(v)), "n": len(v)} if v else {"n": 0}

    pe = {k: stats([r.proposal_error[k] for r in ok]) for k in ("pos_mm", "size_mm", "yaw_deg")}
    return {
        "runs": len(runs), "failed": [(r.name, r.seed, r.reason) for r in runs if not r.ok],
        "proposal_error": pe,
        "presses": stats(presses), "presses_over_25": sum(p > 25 for p in presses),
        "within_tolerance": sum(r.within for r in ok),
        "per_object_max_presses": {n: max(r.presses for r in ok if r.name == n) for n in dict.fromkeys(r.name for r in ok)},
        "proposal_ms": {k: v * 1000 if k != "n" else v for k, v in stats(prop_s).items()},
        "press_ms": {k: v * 1000 if k != "n" else v for k, v in stats(press_s).items()},
        "save_ms": {k: v * 1000 if k != "n" else v for k, v in stats(save_s).items()},
        "load_average_1min": __import__("os").getloadavg()[0],
        "preview_render_ms": {k: v * 1000 if k != "n" else v for k, v in stats(prev_s).items()},
        "proposal_cpu_ms": {k: v * 1000 if k != "n" else v for k, v in stats([r.proposal_cpu_s for r in ok]).items()},
        "press_cpu_ms": {k: v * 1000 if k != "n" else v for k, v in stats([t for r in ok for t in r.press_cpu_s]).items()},
        "preview_cpu_ms": {k: v * 1000 if k != "n" else v for k, v in stats([t for r in ok for t in r.preview_cpu_s]).items()},
        "queries": len(a),
        "recall_annotator": float(np.mean(np.array(a) < ADD_THRESHOLD)) if a else None,
        "recall_gt_reference": float(np.mean(np.array(g) < ADD_THRESHOLD)) if g else None,
    }
