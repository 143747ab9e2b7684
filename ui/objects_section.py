"""Objects section: the project's onboarded objects with thumbnails; teach/annotate, import, rename,
delete, re-annotate.

"Teach on board" brings the object on the board into a view that shows it whole (on ``sim://`` the
simulated cell stages it) and opens the annotator widget (``sinref_app.ui.annotator_widget``) for
the person at the window, as "Annotate frame" does. Nobody else presses the keys: the simulated
operator, which reads the simulator's truth, annotates only where a harness asks for it
(``simulated_operator = True``, the app benchmark and the docs' screenshots) or passes its own
``teach_operator``; it is then named in the log as a stand-in. "Import record" copies a reference
record folder made elsewhere (validated).
"""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import QSize, Qt
from PySide6.QtGui import QIcon, QPixmap
from PySide6.QtWidgets import (QFileDialog, QHBoxLayout, QInputDialog, QLabel, QListWidget, QListWidgetItem,
                               QPushButton, QVBoxLayout, QWidget)

from sinref_app.errors import SinrefError


def annotator_available() -> bool:
    try:
        import sinref_app.ui.annotator_widget  # noqa: F401
    except ImportError:
        return False
    return True


class ObjectsSection(QWidget):
    """See module docstring. ``ask_name(title, default) -> str | None`` is injectable (tests)."""

    title = "Objects"

    def __init__(self, ctl, parent=None) -> None:
        super().__init__(parent)
        self.ctl = ctl
        self.ask_name = self._ask_name_dialog
        self.pick_folder = self._pick_folder_dialog
        #: the operator function handed to the teach flow (None: a person annotates in the widget;
        #: a harness may pass its own)
        self.teach_operator = None
        #: harnesses only: on a simulated cell, let the truth-driven simulated operator annotate
        #: (logged as a stand-in); the window never does this on its own
        self.simulated_operator = False
        self.annotator_dialog = None
        self.annotator = None
        #: the annotator's 3-D preview (False in tests: the Open3D renderer takes a second to start)
        self.annotator_preview = True
        self.list = QListWidget()
        self.list.setViewMode(QListWidget.ViewMode.IconMode)
        self.list.setIconSize(QSize(96, 96))
        self.list.setResizeMode(QListWidget.ResizeMode.Adjust)
        self.list.setSpacing(8)
        self.list.setEditTriggers(QListWidget.EditTrigger.NoEditTriggers)  # F2 renames through the project
        self.list.currentItemChanged.connect(self._selected)
        self.details = QLabel("open or create a project (Ctrl+O) to onboard objects")
        self.details.setWordWrap(True)
        self.details.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)

        self.teach_btn = QPushButton("Teach on board (Ctrl+T)")
        self.annotate_btn = QPushButton("Annotate frame (Ctrl+N)")
        self.import_btn = QPushButton("Import record (Ctrl+I)")
        self.rename_btn = QPushButton("Rename (F2)")
        self.delete_btn = QPushButton("Delete")
        self.reannotate_btn = QPushButton("Re-annotate")
        self.teach_btn.clicked.connect(lambda: self.teach())
        self.annotate_btn.clicked.connect(lambda: self.annotate())
        self.import_btn.clicked.connect(lambda: self.import_record())
        self.rename_btn.clicked.connect(lambda: self.rename())
        self.delete_btn.clicked.connect(lambda: self.delete())
        self.reannotate_btn.clicked.connect(self.reannotate)
        if not annotator_available():
            self.annotate_btn.setEnabled(False)
            self.annotate_btn.setToolTip("the annotator widget is not installed in this build; use Teach or Import")
        buttons = QVBoxLayout()
        for b in (self.teach_btn, self.annotate_btn, self.import_btn, self.rename_btn, self.reannotate_btn,
                  self.delete_btn):
            buttons.addWidget(b)
        buttons.addStretch(1)
        buttons.addWidget(self.details)
        lay = QHBoxLayout(self)
        lay.addWidget(self.list, 1)
        bw = QWidget()
        bw.setLayout(buttons)
        bw.setMaximumWidth(320)
        lay.addWidget(bw)
        ctl.project_changed.connect(lambda p: self.refresh())
        self.refresh()

    # ------------------------------------------------------------------ list
    def names(self) -> list[str]:
        return [self.list.item(i).data(Qt.ItemDataRole.UserRole) for i in range(self.list.count())]

    def selected_name(self) -> str | None:
        it = self.list.currentItem()
        return None if it is None else it.data(Qt.ItemDataRole.UserRole)

    def refresh(self) -> None:
        keep = self.selected_name()
        self.list.clear()
        proj = self.ctl.project
        for b in (self.teach_btn, self.import_btn, self.rename_btn, self.delete_btn, self.reannotate_btn):
            b.setEnabled(proj is not None)
        if proj is None:
            return
        for e in proj.objects():
            it = QListWidgetItem(e.name)
            it.setData(Qt.ItemDataRole.UserRole, e.name)
            if e.thumbnail is not None:
                it.setIcon(QIcon(QPixmap(str(e.thumbnail))))
            size = " x ".join(f"{v * 1000:.0f}" for v in e.box_size_m)
            it.setToolTip(f"{e.name}\nbox {size} mm\ncreated {e.created}")
            self.list.addItem(it)
            if e.name == keep:
                self.list.setCurrentItem(it)
        self.details.setText(f"{self.list.count()} objects in {proj.folder}")

    def _selected(self, cur, prev) -> None:
        if cur is None or self.ctl.project is None:
            return
        e = next((o for o in self.ctl.project.objects() if o.name == cur.data(Qt.ItemDataRole.UserRole)), None)
        if e is not None:
            size = " x ".join(f"{v * 1000:.0f}" for v in e.box_size_m)
            self.details.setText(f"<b>{e.name}</b><br>box {size} mm<br>created {e.created}<br>{e.folder}")

    # ------------------------------------------------------------------ dialogs (injectable)
    def _ask_name_dialog(self, title: str, default: str = "") -> str | None:
        text, ok = QInputDialog.getText(self, title, "Object name:", text=default)
        return text.strip() if ok and text.strip() else None

    def _pick_folder_dialog(self, title: str) -> str | None:
        d = QFileDialog.getExistingDirectory(self, title)
        return d or None

    # ------------------------------------------------------------------ actions
    def _project(self):
        if self.ctl.project is None:
            raise SinrefError("open or create a project first (Ctrl+O)")
        return self.ctl.project

    def _guard(self, fn, *a) -> None:
        try:
            fn(*a)
        except SinrefError as e:
            self.ctl.error(str(e))

    def teach(self, name: str | None = None, *, replace: bool = False) -> None:
        self._guard(self._teach, name, replace)

    def _teach(self, name: str | None, replace: bool) -> None:
        from sinref_app.app.project import check_object_name

        proj = self._project()
        session = self.ctl.require_session()
        if name is None:
            default = ""
            default = self._next_staged_object(session, proj)  # a cell that stages its objects offers the next
            name = self.ask_name("Teach an object", default)
            if name is None:
                return
        check_object_name(name)
        if name in proj.object_names() and not replace:
            raise SinrefError(f"an object named {name!r} exists already; use Re-annotate")
        staging = _staging(session)
        operator = self.teach_operator
        if operator is None and self.simulated_operator and staging is not None:
            from sinref_app.annotation.sim_operator import SceneOperator

            operator = SceneOperator(staging, name)
        if operator is None:
            # a person annotates: the same view, then the annotator widget (never a silent stand-in)
            if not annotator_available():
                raise SinrefError("Teach on board needs the annotator widget, which this build lacks; use Import record")
            self.ctl.info(f"teach {name}: the annotator opens for you once the object is in view")
            self._annotate(name, replace)
            return
        stand_in = getattr(operator, "stand_in", "")
        by = f" by a STAND-IN ({stand_in}), no person annotated" if stand_in else ""
        if stand_in:
            self.ctl.warn(f"teach {name}: STAND-IN annotator: {stand_in}")

        def job(state):
            import tempfile

            from sinref_app.app.teach import teach_object  # on the worker (it imports the cell stack)

            out = Path(tempfile.mkdtemp(prefix="teach_", dir=proj.folder))
            return teach_object(session, name, operator=operator, out_dir=out, progress=state.progress,
                                staging=staging)

        def done(result) -> None:
            if not getattr(result, "ok", False):
                self.ctl.warn(f"teach {name}: {getattr(result, 'reason', 'no record')}")
                return
            proj.add_object(result.record, replace=replace)
            for note in getattr(result, "notes", []):
                self.ctl.warn(note)
            self.ctl.info(f"taught {name}{by} ({result.presses} simulated key presses)" if by else
                          f"taught {name} ({result.presses} key presses)")
            self.refresh()

        self.ctl.run_job(f"teach {name}", job, on_done=done)

    def annotate(self, name: str | None = None, *, replace: bool = False) -> None:
        """Annotate interactively: the object on the board in view (sim: staged by the cell and the
        camera moved over the board, each motion confirmed), one frame, the annotator widget."""
        self._guard(self._annotate, name, replace)

    def _annotate(self, name: str | None, replace: bool) -> None:
        from sinref_app.app.project import check_object_name

        if not annotator_available():
            raise SinrefError("the annotator widget is not installed in this build; use Teach on board")
        proj = self._project()
        session = self.ctl.require_session()
        if self.annotator_dialog is not None:
            raise SinrefError("an annotation is open already; save or discard it first")
        if name is None:
            name = self.ask_name("Annotate an object", self._next_staged_object(session, proj))
            if name is None:
                return
        check_object_name(name)
        if name in proj.object_names() and not replace:
            raise SinrefError(f"an object named {name!r} exists already; use Re-annotate")
        self.ctl.run_job(f"view {name}", prepare_annotation_view, session, name, out=proj.references_dir / name,
                         on_done=lambda out: self._open_annotator(name, out, replace))

    @staticmethod
    def _next_staged_object(session, proj) -> str:
        """The next object a staging cell offers that is not taught yet ("" at a real cell)."""
        staging = _staging(session)
        cell_objects = staging.object_names() if staging is not None else []
        return next((n for n in cell_objects if n not in proj.object_names()), "")

    def _open_annotator(self, name: str, prepared, replace: bool) -> None:
        from PySide6.QtWidgets import QDialog, QVBoxLayout

        from sinref_app.app.calibration_flow import DEFAULT_BOARD
        from sinref_app.calibration.boards import load_board
        from sinref_app.ui.annotator_widget import AnnotatorWidget

        frame, token, T_back, started = prepared
        proj = self._project()
        dlg = QDialog(self)
        dlg.setWindowTitle(f"Annotate {name}")
        dlg.resize(1200, 640)
        widget = AnnotatorWidget(out=proj.references_dir / name, preview=self.annotator_preview)
        QVBoxLayout(dlg).addWidget(widget)
        self.annotator_dialog, self.annotator = dlg, widget

        def finish(saved: bool) -> None:
            self.annotator_dialog = self.annotator = None
            dlg.close()
            dlg.deleteLater()
            if saved:
                proj.write_thumbnail(name)
                self.ctl.info(f"annotated {name} ({widget.session.presses if widget.session else 0} key presses)")
                self.refresh()
            else:
                self.ctl.info(f"annotation of {name} discarded")
            self.ctl.run_job(f"put back {name}", restore_after_annotation, self.ctl.session, token, T_back)

        widget.saved.connect(lambda _p: finish(True))
        widget.discarded.connect(lambda: finish(False))
        widget.error.connect(self.ctl.error)
        dlg.rejected.connect(lambda: finish(False) if self.annotator_dialog is dlg else None)
        if started is not None:  # started on the worker (board pose, proposal, autosave)
            session, resumed, err = started
            ok = widget.open_prepared(session, resumed, err)
        else:
            ok = widget.open_frame(frame.rgb, frame.depth_m, frame.intrinsics, load_board(DEFAULT_BOARD), name=name)
        dlg.show()
        widget.setFocus()
        if not ok:
            self.ctl.error(f"annotate {name}: {widget.status.text()}")

    def import_record(self, folder: str | None = None) -> None:
        self._guard(self._import, folder)

    def _import(self, folder: str | None) -> None:
        proj = self._project()
        folder = folder or self.pick_folder("Import a reference record folder")
        if not folder:
            return
        path = proj.import_object(folder)
        self.ctl.info(f"imported {path.name} from {folder}")
        self.refresh()

    def rename(self, new: str | None = None) -> None:
        self._guard(self._rename, new)

    def _rename(self, new: str | None) -> None:
        proj = self._project()
        old = self.selected_name()
        if old is None:
            raise SinrefError("select an object to rename")
        new = new or self.ask_name(f"Rename {old}", old)
        if not new or new == old:
            return
        proj.rename_object(old, new)
        self.ctl.info(f"renamed {old} -> {new}")
        self.refresh()

    def delete(self, confirm: bool = True) -> None:
        self._guard(self._delete, confirm)

    def _delete(self, confirm: bool) -> None:
        proj = self._project()
        name = self.selected_name()
        if name is None:
            raise SinrefError("select an object to delete")
        if confirm and not self.ctl.asker("Delete object", f"Move {name!r} to the project's trash?"):
            return
        dest = proj.delete_object(name)
        self.ctl.info(f"deleted {name} (kept in {dest})")
        self.refresh()

    def reannotate(self) -> None:
        """Annotate the selected object again (the widget when installed, else the teach flow);
        the earlier record is kept as a ``.bak`` folder."""
        name = self.selected_name()
        if name is None:
            self.ctl.error("select an object to re-annotate")
            return
        if annotator_available():
            self.annotate(name, replace=True)
        else:
            self.teach(name, replace=True)


def _staging(session):
    """Who stands objects on the board: the simulated cell's scene control, None at a real cell
    (the operator does)."""
    from sinref_app.drivers.registry import scene_for

    return scene_for(session.requested_urls)


def prepare_annotation_view(state, session, name: str, out: Path | None = None):
    """Worker: the app's teach view (:func:`sinref_app.app.teach.prepare_teach_view`) and, with
    ``out``, the annotation started on its frame (board pose, proposal, autosave: off the GUI
    thread). Returns ``(frame, staged, T_back, started)``; ``started`` is ``(session, resumed,
    error)`` (``error``: why it could not start, the object stays staged until the dialog closes)
    or None without ``out``."""
    from sinref_app.app.calibration_flow import DEFAULT_BOARD
    from sinref_app.app.teach import prepare_teach_view
    from sinref_app.calibration.boards import load_board

    frame, staged, T_back = prepare_teach_view(session, name, state.progress, staging=_staging(session))
    if out is None:
        return frame, staged, T_back, None
    from sinref_app.annotation.store import open_session

    state.progress(0.95, f"{name}: proposing the box")
    try:
        s, resumed = open_session(frame.rgb, frame.depth_m, frame.intrinsics, load_board(DEFAULT_BOARD), name=name,
                                  out=out)
    except SinrefError as e:
        return frame, staged, T_back, (None, False, str(e))
    return frame, staged, T_back, (s, resumed, None)


def restore_after_annotation(state, session, staged, T_back) -> None:
    """Worker: :func:`sinref_app.app.teach.finish_teach_view`."""
    from sinref_app.app.teach import finish_teach_view

    finish_teach_view(session, staged, T_back)
