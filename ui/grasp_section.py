"""Grasp section: plan preview (pick order + grasp poses on the image), "Grasp all" behind a
confirmation dialog, progress through the objects, result and reason of each pick, the tally.

Both jobs call the Qt-free flows of :mod:`sinref_app.app.find` / :mod:`sinref_app.app.grasp_all`;
"Grasp all" runs with ``approve_motions=True`` (the operator approved the job, its motions are
confirmed with it and logged) and stops at STOP (the flow checks the session's stop flag).
"""

from __future__ import annotations

from PySide6.QtWidgets import (QComboBox, QHBoxLayout, QHeaderView, QLabel, QListWidget, QPushButton, QSplitter,
                               QTableWidget, QTableWidgetItem, QVBoxLayout, QWidget)

from sinref_app.errors import SinrefError
from sinref_app.ui.images import ImageView
from sinref_app.ui.overlays import draw_find_report, draw_grasp_plan

PLANNERS = ("pose", "paper")  # the first is the default (the grasp flows' choice for the demo)


def pick_rows(report) -> list:
    """The per-object entries of a grasp-all report, whatever the report calls them."""
    for attr in ("picks", "objects", "results"):
        v = getattr(report, attr, None)
        if v is not None:
            return list(v)
    return []


def _field(obj, *names, default=""):
    for n in names:
        v = getattr(obj, n, None)
        if v is not None and v != "":
            return getattr(v, "value", v)
    return default


def tally_text(report) -> str:
    """``"2 of 3 placed (placed 2, not caught 1)"`` from a :class:`~sinref_app.app.grasp_all.GraspAllReport`."""
    rows = pick_rows(report)
    ok = sum(1 for r in rows if getattr(r, "placed", False))
    tally = report.tally() if callable(getattr(report, "tally", None)) else {}
    detail = ", ".join(f"{k} {v}" for k, v in sorted(tally.items()))
    stop = f"; stopped: {report.stop_reason}" if getattr(report, "stopped", False) else ""
    return f"{ok} of {len(rows)} placed ({detail}){stop}"


class GraspSection(QWidget):
    """See module docstring."""

    title = "Grasp"

    def __init__(self, ctl, parent=None) -> None:
        super().__init__(parent)
        self.ctl = ctl
        self.last_plans = None
        self.last_report = None
        self.messages: list[str] = []
        self.planner = QComboBox()
        self.planner.addItems(PLANNERS)
        self.planner.setToolTip("pose: grasp axes from the annotated box and the gripper's stroke, candidates checked for"
                                " reach and collision; paper: the SinRef-6D paper's strategy")
        self.preview_btn = QPushButton("Preview plan (Ctrl+P)")
        self.grasp_btn = QPushButton("Grasp all (Ctrl+G)")
        self.grasp_btn.setStyleSheet("QPushButton { font-weight: bold; padding: 6px 18px; }")
        self.preview_btn.clicked.connect(self.preview)
        self.grasp_btn.clicked.connect(self.grasp_all)
        self.tally = QLabel("no run yet")
        self.tally.setStyleSheet("QLabel { font-size: 14pt; font-weight: bold; }")
        bar = QHBoxLayout()
        for w in (QLabel("Planner"), self.planner, self.preview_btn, self.grasp_btn):
            bar.addWidget(w)
        bar.addStretch(1)
        bar.addWidget(self.tally)
        self.image = ImageView("No plan yet.\nTeach objects in the Objects section, then press Preview plan (Ctrl+P) to see"
                               " the pick order and grasp poses, or Grasp all (Ctrl+G).")
        self.plan_table = QTableWidget(0, 3)
        self.plan_table.setHorizontalHeaderLabels(["#", "object", "grasp"])
        self.plan_table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.plan_table.horizontalHeader().setSectionResizeMode(2, QHeaderView.ResizeMode.Stretch)
        self.result_table = QTableWidget(0, 4)
        self.result_table.setHorizontalHeaderLabels(["object", "result", "attempts", "reason"])
        self.result_table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.result_table.horizontalHeader().setSectionResizeMode(3, QHeaderView.ResizeMode.Stretch)
        self.progress_list = QListWidget()
        right = QSplitter()
        right.setOrientation(right.orientation().Vertical)
        for w in (self.plan_table, self.result_table, self.progress_list):
            right.addWidget(w)
        split = QSplitter()
        split.addWidget(self.image)
        split.addWidget(right)
        split.setStretchFactor(0, 3)
        split.setStretchFactor(1, 2)
        lay = QVBoxLayout(self)
        lay.addLayout(bar)
        lay.addWidget(split, 1)
        ctl.runner.progress.connect(self._progress)

    # ------------------------------------------------------------------ helpers
    def _inputs(self):
        session = self.ctl.require_session()
        if self.ctl.project is None:
            raise SinrefError("open a project with onboarded objects first (Ctrl+O)")
        names = self.ctl.project.object_names()
        if not names:
            raise SinrefError("no onboarded objects: teach or import one in the Objects section")
        return session, self.ctl.project, names  # the records are loaded by the job, off the GUI thread

    def _progress(self, fraction: float, message: str) -> None:
        name = self.ctl.runner.name or ""
        if name.startswith("grasp all") and message and (not self.messages or self.messages[-1] != message):
            self.messages.append(message)
            self.progress_list.addItem(f"{fraction * 100:3.0f} %  {message}")
            self.progress_list.scrollToBottom()

    # ------------------------------------------------------------------ preview
    def preview(self) -> None:
        try:
            session, project, _names = self._inputs()
        except SinrefError as e:
            self.ctl.error(str(e))
            return
        planner = self.planner.currentText()

        def job(state):
            from sinref_app.app.find import find_all  # on the worker: a first import takes a second
            from sinref_app.app.grasp_all import plan_grasps

            refs = project.load_references()
            rep = find_all(session, refs, progress=lambda f, m: state.progress(0.9 * f, m), cancel=state.cancel)
            state.progress(0.95, "planning grasps")
            plans = plan_grasps(rep, refs, planner=planner, session=session)
            base = draw_find_report(rep, refs, labels=False)
            rep_img = type("R", (), {"rgb": base, "intrinsics": rep.intrinsics, "T_cam2base": rep.T_cam2base})
            return rep, plans, draw_grasp_plan(rep_img, plans)

        def done(out) -> None:
            rep, plans, image = out
            self.last_plans = plans
            self.image.set_image(image)
            self.plan_table.setRowCount(len(plans))
            for k, p in enumerate(plans):
                desc = (f"width {p.width_m * 1000:.0f} mm, score {p.score:.2f}" if p.ok else f"no grasp: {p.reason}")
                for c, v in enumerate((str(k + 1), _field(p, "name", default="?"), str(desc))):
                    self.plan_table.setItem(k, c, QTableWidgetItem(v))
            self.ctl.info(f"plan: {len(plans)} grasps ({planner})")

        self.ctl.run_job("plan preview", job, on_done=done)

    # ------------------------------------------------------------------ grasp all
    def grasp_all(self) -> None:
        try:
            session, project, names = self._inputs()
        except SinrefError as e:
            self.ctl.error(str(e))
            return
        if self.ctl.runner.busy:
            self.ctl.warn(f"busy with {self.ctl.runner.name!r}")
            return
        planner = self.planner.currentText()
        if not self.ctl.asker("Grasp all", f"Pick all {len(names)} onboarded objects ({', '.join(names)}) and put "
                                           f"them in the bin with the {planner!r} planner?\n\nThe robot will move "
                                           "without asking again; STOP (Esc) halts it at any time."):
            self.ctl.info("grasp all: declined by the operator")
            return
        self.messages.clear()
        self.progress_list.clear()
        self.result_table.setRowCount(0)
        self.tally.setText("running ...")

        def job(state):
            from sinref_app.app.grasp_all import run_grasp_all  # on the worker (a first import is slow)

            refs = project.load_references()
            return run_grasp_all(session, refs, planner=planner, progress=state.progress, cancel=state.cancel)

        def failed(msg: str) -> None:
            self.tally.setText("stopped: " + msg.splitlines()[0][:80])

        self.ctl.run_job("grasp all", job, approve_motions=True, on_done=self.show_report, on_error=failed)

    def show_report(self, report) -> None:
        self.last_report = report
        rows = pick_rows(report)
        self.result_table.setRowCount(len(rows))
        for r, p in enumerate(rows):
            vals = (p.name, p.outcome, p.attempts, p.reason)
            for c, v in enumerate(vals):
                self.result_table.setItem(r, c, QTableWidgetItem(str(v)))
        self.tally.setText(tally_text(report))
        self.ctl.info(f"grasp all: {self.tally.text()}")
