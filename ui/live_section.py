"""Live section: the camera image with the pose overlay (axes + box) and score of every onboarded
object found, on demand or continuously (one find after the other on the worker thread)."""

from __future__ import annotations

from PySide6.QtCore import QTimer
from PySide6.QtWidgets import (QCheckBox, QComboBox, QHBoxLayout, QHeaderView, QLabel, QPushButton, QTableWidget,
                               QTableWidgetItem, QVBoxLayout, QWidget)

from sinref_app.errors import SinrefError
from sinref_app.ui.images import ImageView
from sinref_app.ui.overlays import draw_find_report


def estimator_names() -> list[str]:
    try:
        from sinref_app.app.registry import available_estimators
    except ImportError:
        from sinref_app.app.estimators import available_estimators
    return list(available_estimators())


class LiveSection(QWidget):
    """See module docstring; ``last_report`` holds the latest :class:`~sinref_app.app.find.FindReport`."""

    title = "Live"

    def __init__(self, ctl, parent=None) -> None:
        super().__init__(parent)
        self.ctl = ctl
        self.last_report = None
        self.last_overlay = None
        self.image = ImageView("No find yet.\nPress Find now (Ctrl+F) to locate the onboarded objects: their poses and"
                               " scores appear here.")
        self.find_btn = QPushButton("Find now (Ctrl+F)")
        self.find_btn.clicked.connect(self.find_now)
        self.continuous = QCheckBox("Continuous")
        self.continuous.toggled.connect(self._continuous_toggled)
        self.move_first = QCheckBox("Camera to the find view first")
        self.move_first.setChecked(True)
        self.estimator = QComboBox()
        names = estimator_names()
        self.estimator.addItems(names)
        if ctl.settings.estimator in names:
            self.estimator.setCurrentText(ctl.settings.estimator)
        self.status = QLabel("")
        self.table = QTableWidget(0, 4)
        self.table.setHorizontalHeaderLabels(["object", "found", "score", "reason"])
        self.table.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.table.horizontalHeader().setSectionResizeMode(3, QHeaderView.ResizeMode.Stretch)
        self.table.setMaximumHeight(170)
        bar = QHBoxLayout()
        for w in (self.find_btn, self.continuous, self.move_first, QLabel("Estimator"), self.estimator):
            bar.addWidget(w)
        bar.addStretch(1)
        bar.addWidget(self.status)
        lay = QVBoxLayout(self)
        lay.addLayout(bar)
        lay.addWidget(self.image, 1)
        lay.addWidget(self.table)
        self._again = QTimer(self)
        self._again.setSingleShot(True)
        self._again.timeout.connect(self._continue)
        ctl.stopped.connect(lambda r: self.continuous.setChecked(False))

    def find_now(self) -> None:
        try:
            self._find(move=self.move_first.isChecked())
        except SinrefError as e:
            self.ctl.error(str(e))
            self.continuous.setChecked(False)

    def _find(self, move: bool) -> None:
        session = self.ctl.require_session()
        if self.ctl.project is None:
            raise SinrefError("open a project with onboarded objects first (Ctrl+O)")
        project = self.ctl.project
        if not project.object_names():
            raise SinrefError("no onboarded objects: teach or import one in the Objects section")
        est = self.estimator.currentText()

        def job(state):  # records loaded and the overlay drawn here, off the GUI thread
            from sinref_app.app.find import find_all  # on the worker: a first import takes a second

            refs = project.load_references()
            report = find_all(session, refs, estimator=est, progress=state.progress, cancel=state.cancel,
                              move_to_view=move)
            return report, draw_find_report(report, refs)

        def done(out) -> None:
            self.show_report(*out)
            if self.continuous.isChecked():
                self._again.start(int(self.ctl.settings.live_period_s * 1000))

        if self.ctl.run_job("find", job, on_done=done, on_error=lambda m: self.continuous.setChecked(False)) is None:
            self.continuous.setChecked(False)

    def show_report(self, report, overlay) -> None:
        self.last_report = report
        self.last_overlay = overlay
        self.image.set_image(self.last_overlay)
        self.table.setRowCount(len(report.objects))
        for r, fo in enumerate(report.objects):
            found = "accepted" if fo.accepted else ("pose rejected" if fo.T_obj2cam is not None
                                                    else ("found" if fo.found else "no"))
            for c, v in enumerate((fo.name, found, f"{fo.score:.3f}", fo.reason)):
                self.table.setItem(r, c, QTableWidgetItem(v))
        n = len(report.accepted)
        self.status.setText(f"{n} of {len(report.objects)} found with a pose, "
                            f"{report.timings_s.get('total', 0.0):.1f} s")

    def _continuous_toggled(self, on: bool) -> None:
        if on and not self.ctl.runner.busy:
            self.find_now()

    def _continue(self) -> None:
        if self.continuous.isChecked():
            try:
                self._find(move=False)  # the camera is at the view already
            except SinrefError as e:
                self.ctl.error(str(e))
                self.continuous.setChecked(False)
