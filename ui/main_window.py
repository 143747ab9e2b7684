"""The operator's main window: five sections, an always-visible STOP, a job bar and the log.

Layout: a top bar (STOP, Acknowledge, the cell-state banner, the project), the job bar below it (the
running job's stage, its forward-only progress, what remains, Cancel), the sections as tabs
(Devices, Calibration, Objects, Live, Grasp) and a log panel with the safety events below. The
banner (:mod:`sinref_app.ui.banner`) is the persistent state; the status bar only shows transient
messages.

Keyboard (application-wide): Esc STOP, in every window of the app and in modal dialogs too
(:mod:`sinref_app.ui.stop_guard`; every dialog also gets a STOP button); Ctrl+Shift+A acknowledge; Ctrl+1..5 sections; Ctrl+D
connect/disconnect; Ctrl+O open project; Ctrl+B detect board; Ctrl+H hand-eye wizard; Ctrl+T teach;
Ctrl+N annotate; Ctrl+I import record; F2 rename; Ctrl+F find; Ctrl+P plan preview; Ctrl+G grasp
all; Ctrl+. cancel the running job; Ctrl+Q quit.
"""

from __future__ import annotations

import time
from pathlib import Path

from PySide6.QtCore import Qt
from PySide6.QtGui import QAction, QColor, QKeySequence, QTextCharFormat
from PySide6.QtWidgets import (QDockWidget, QFileDialog, QHBoxLayout, QLabel, QMainWindow, QPlainTextEdit,
                               QProgressBar, QPushButton, QSizePolicy, QTabWidget, QVBoxLayout, QWidget)

from sinref_app.ui.banner import CellStateBanner

from sinref_app.ui.calibration_section import CalibrationSection
from sinref_app.ui.controller import AppController
from sinref_app.ui.devices_section import DevicesSection
from sinref_app.ui.grasp_section import GraspSection
from sinref_app.ui.live_section import LiveSection
from sinref_app.ui.objects_section import ObjectsSection
from sinref_app.ui.stop_guard import StopGuard

SECTIONS = ("devices", "calibration", "objects", "live", "grasp")
LOG_COLOURS = {"info": "#d0d0d0", "warn": "#f5b942", "error": "#ff6b6b", "safety": "#ff9e4a"}


class MainWindow(QMainWindow):
    """See module docstring. ``ctl`` is the :class:`AppController`; ``sections`` by lower-case name."""

    def __init__(self, ctl: AppController | None = None, *, settings_path: str | Path | None = None) -> None:
        super().__init__()
        self.setWindowTitle("SinRef Studio")
        self.resize(1280, 800)
        self.ctl = ctl or AppController(settings_path, self)
        self.ctl.dialog_parent = self
        self.log_lines: list[tuple[str, str]] = []

        # top bar ---------------------------------------------------------------------------
        self.stop_btn = QPushButton("STOP  (Esc)")
        self.stop_btn.setObjectName("stop")
        self.stop_btn.setMinimumSize(170, 48)
        self.stop_btn.setStyleSheet("QPushButton#stop { background: #c62828; color: white; font-size: 16pt;"
                                    " font-weight: bold; border-radius: 6px; }"
                                    "QPushButton#stop:pressed { background: #8e0000; }")
        self.stop_btn.setFocusPolicy(Qt.FocusPolicy.NoFocus)
        self.stop_btn.clicked.connect(self.stop)
        self.ack_btn = QPushButton("Acknowledge")
        self.ack_btn.clicked.connect(self.ctl.acknowledge)
        self.banner = CellStateBanner(self.ctl)
        self.job_label = QLabel("idle")
        # a long stage message must not widen the window (clipped labels at 1280 px): the label may
        # shrink, its tooltip keeps the whole line
        self.job_label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.job_bar = QProgressBar()
        self.job_bar.setRange(0, 1000)
        self.job_bar.setValue(0)
        self.job_bar.setTextVisible(True)
        self.job_bar.setFormat("%p %")
        self.cancel_btn = QPushButton("Cancel job")
        self.cancel_btn.setEnabled(False)
        self.cancel_btn.clicked.connect(self.ctl.runner.cancel)
        self.project_label = QLabel("no project")
        self.project_btn = QPushButton("Project ...")
        self.project_btn.clicked.connect(self.choose_project)
        # one row beside STOP: the banner over the job bar (a second row would cost the sections
        # the height a 1280 x 800 screen does not have)
        job = QHBoxLayout()
        job.addWidget(self.job_label, 3)
        job.addWidget(self.job_bar, 2)
        job.addWidget(self.cancel_btn)
        state = QVBoxLayout()
        state.setSpacing(2)
        state.addWidget(self.banner)
        state.addLayout(job)
        top = QHBoxLayout()
        top.addWidget(self.stop_btn)
        top.addWidget(self.ack_btn)
        top.addSpacing(8)
        top.addLayout(state, 1)
        top.addSpacing(8)
        top.addWidget(self.project_label)
        top.addWidget(self.project_btn)

        # sections --------------------------------------------------------------------------
        self.tabs = QTabWidget()
        self.sections = {
            "devices": DevicesSection(self.ctl),
            "calibration": CalibrationSection(self.ctl),
            "objects": ObjectsSection(self.ctl),
            "live": LiveSection(self.ctl),
            "grasp": GraspSection(self.ctl),
        }
        for k, (name, w) in enumerate(self.sections.items()):
            self.tabs.addTab(w, f"{w.title}")
            self.tabs.setTabToolTip(k, f"Ctrl+{k + 1}")
        central = QWidget()
        cl = QVBoxLayout(central)
        cl.setContentsMargins(6, 6, 6, 0)
        cl.addLayout(top)
        cl.addWidget(self.tabs, 1)
        self.setCentralWidget(central)

        # log ---------------------------------------------------------------------------------
        self.log = QPlainTextEdit()
        self.log.setReadOnly(True)
        self.log.setMaximumBlockCount(5000)
        self.log.setStyleSheet("QPlainTextEdit { background: #17181a; font-family: monospace; }")
        dock = QDockWidget("Log and safety events", self)
        dock.setObjectName("log")
        dock.setWidget(self.log)
        dock.setFeatures(QDockWidget.DockWidgetFeature.NoDockWidgetFeatures)
        self.addDockWidget(Qt.DockWidgetArea.BottomDockWidgetArea, dock)
        self.log.setMinimumHeight(90)
        # the sections get the height; the log keeps a few lines (the operator can drag it taller)
        self.resizeDocks([dock], [140], Qt.Orientation.Vertical)

        self.ctl.log_line.connect(self.append_log)
        self.ctl.runner.started.connect(self._job_started)
        self.ctl.runner.progress.connect(self._job_progress)
        self.ctl.runner.finished.connect(self._job_finished)
        self.ctl.project_changed.connect(self._project_changed)
        self._install_shortcuts()
        # Esc in any of the app's windows, modal dialogs included, and a STOP in every dialog
        self.stop_guard = StopGuard(self.stop, self, self).install()
        for m in self.ctl.startup_messages():
            self.ctl.warn(m)
        # the banner shows the state; the status bar only hints (a transient message)
        self.statusBar().showMessage("Devices -> Connect (Ctrl+D) opens the devices of the settings", 15000)

    # ------------------------------------------------------------------ shortcuts
    def _action(self, keys: str, slot, text: str) -> QAction:
        a = QAction(text, self)
        a.setShortcut(QKeySequence(keys))
        a.setShortcutContext(Qt.ShortcutContext.ApplicationShortcut)
        a.triggered.connect(slot)
        self.addAction(a)
        self.shortcuts[keys] = a
        return a

    def _install_shortcuts(self) -> None:
        self.shortcuts: dict[str, QAction] = {}
        s = self.sections
        self._action("Esc", self.stop, "STOP")
        self._action("Ctrl+Shift+A", self.ctl.acknowledge, "Acknowledge")
        for k, name in enumerate(SECTIONS):
            self._action(f"Ctrl+{k + 1}", lambda _=False, n=name: self.show_section(n), f"Show {name}")
        self._action("Ctrl+D", s["devices"].toggle_connection, "Connect / disconnect")
        self._action("Ctrl+O", self.choose_project, "Open project")
        self._action("Ctrl+B", s["calibration"].detect, "Detect board")
        self._action("Ctrl+H", s["calibration"].run_handeye, "Hand-eye wizard")
        self._action("Ctrl+T", lambda: s["objects"].teach(), "Teach object")
        self._action("Ctrl+N", lambda: s["objects"].annotate(), "Annotate")
        self._action("Ctrl+I", lambda: s["objects"].import_record(), "Import record")
        self._action("F2", lambda: s["objects"].rename(), "Rename object")
        self._action("Ctrl+F", s["live"].find_now, "Find")
        self._action("Ctrl+P", s["grasp"].preview, "Plan preview")
        self._action("Ctrl+G", s["grasp"].grasp_all, "Grasp all")
        self._action("Ctrl+.", self.ctl.runner.cancel, "Cancel job")
        self._action("Ctrl+Q", self.close, "Quit")

    # ------------------------------------------------------------------ actions
    def show_section(self, name: str) -> None:
        self.tabs.setCurrentWidget(self.sections[name])

    def stop(self) -> None:
        self.ctl.stop("STOP pressed")
        self.banner.refresh()  # at once, not on the next signal

    def choose_project(self, folder: str | None = None) -> None:
        """Open a project; a folder without one is made a project only after the operator says so
        (a mis-click must not create and remember an empty project)."""
        from sinref_app.app.project import is_project
        from sinref_app.errors import SinrefError

        d = folder or QFileDialog.getExistingDirectory(self, "Open or create a project folder")
        if not d:
            return
        create = False
        if not is_project(d):
            if not self.ctl.asker("New project", f"{d} holds no SinRef project.\n\nCreate a new, empty project "
                                                 "there?"):
                self.ctl.info(f"no project opened: {d} is not a project")
                return
            create = True
        try:
            self.ctl.open_project(d, create=create)
        except SinrefError as e:
            self.ctl.error(str(e))

    # ------------------------------------------------------------------ view updates
    def append_log(self, level: str, text: str) -> None:
        stamp = time.strftime("%H:%M:%S")
        self.log_lines.append((level, text))
        fmt = QTextCharFormat()
        fmt.setForeground(QColor(LOG_COLOURS.get(level, "#d0d0d0")))
        cur = self.log.textCursor()
        cur.movePosition(cur.MoveOperation.End)
        if not self.log.document().isEmpty():
            cur.insertBlock()
        cur.insertText(f"{stamp} {level:6s} {text}", fmt)
        self.log.setTextCursor(cur)
        self.log.ensureCursorVisible()
        if level in ("error", "safety"):
            self.statusBar().showMessage(text.splitlines()[0][:160], 8000)

    def _set_job_text(self, text: str) -> None:
        self.job_label.setText(text)
        self.job_label.setToolTip(text)

    def _job_started(self, name: str) -> None:
        self._set_job_text(f"{name} - starting ...")
        self.job_bar.setRange(0, 1000)
        self.job_bar.setValue(0)
        self.cancel_btn.setEnabled(True)

    def _job_progress(self, fraction: float, message: str) -> None:
        # the runner's fraction is forward-only already (MonotoneProgress); max() keeps the bar so
        # even if a report of another job slipped in
        view = self.ctl.runner.view
        if view.fraction <= 0.0 and view.message:
            # working, nothing to measure yet (grasp all's first find reports 0): a busy bar, not an
            # empty one that looks stuck
            self.job_bar.setRange(0, 0)
        else:
            self.job_bar.setRange(0, 1000)
            self.job_bar.setValue(max(self.job_bar.value(), int(round(view.fraction * 1000))))
        self._set_job_text(view.text(self.ctl.runner.name or ""))

    def _job_finished(self, name: str) -> None:
        view = self.ctl.runner.view
        self.job_bar.setRange(0, 1000)
        self.job_bar.setValue(int(round(view.fraction * 1000)))
        # a job that failed or was stopped keeps its bar where it ended (it did not finish)
        self._set_job_text(f"idle (last: {name}, {view.fraction * 100:.0f} %)")
        self.cancel_btn.setEnabled(False)

    def _project_changed(self, project) -> None:
        self.project_label.setText(f"project: {project.folder.name}" if project is not None else "no project")

    def closeEvent(self, e) -> None:  # noqa: N802 (Qt name)
        self.stop_guard.uninstall()
        if self.ctl.runner.busy:
            self.ctl.stop("window closed during a job")
        self.sections["devices"].shutdown()
        self.ctl.runner.pool.waitForDone(10000)
        if self.ctl.session is not None:
            self.ctl.disconnect_devices()
        super().closeEvent(e)
