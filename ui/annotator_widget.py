"""The annotator widget (PySide6, thin): shows an :class:`~sinref_app.annotation.session.AnnotationSession`
and forwards keys and mouse drags to it.

- left: the RGB image with the mask tinted, the projected box, the object axes and the drag
  handles (:mod:`sinref_app.annotation.drag`: a side face, the top handle, the centre, the rotation
  handle beyond +x; one undoable step per drag, the outline follows the mouse, the mask and preview
  are redone on release); a warning when the object touches the image border;
- right: the 3-D preview (points near the box + the box, Open3D off-screen, see
  :mod:`sinref_app.ui.preview3d`) above the key-binding table;
- bottom: status / error line, Save, Discard, Undo, Redo, Reset; in "add view" mode Register and
  Accept view (the overlay of the first view at the registered pose is shown for the check).

A key press updates the model and the image view at once; the preview render is queued on the
event loop (coalescing fast key repeats), so the image view never waits for it. ``last_update_s``
and ``last_preview_s`` keep what the last refreshes took (the bench reports them; no test times
them). Errors are shown in the widget and emitted as ``error``; the work in progress stays in the
autosave.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import QEvent, Qt, QTimer, Signal
from PySide6.QtGui import QFont
from PySide6.QtWidgets import (QApplication, QGridLayout, QHBoxLayout, QLabel, QPushButton, QSizePolicy,
                               QVBoxLayout, QWidget)

from sinref_app.annotation.draw import draw_annotation
from sinref_app.annotation.nudges import Action, bindings_text, lookup
from sinref_app.errors import SinrefError
from sinref_app.ui.images import ImageView

_SPECIAL_KEYS = {
    Qt.Key.Key_Left: "Left", Qt.Key.Key_Right: "Right", Qt.Key.Key_Up: "Up", Qt.Key.Key_Down: "Down",
    Qt.Key.Key_PageUp: "PageUp", Qt.Key.Key_PageDown: "PageDown", Qt.Key.Key_Backspace: "Backspace",
}


def key_name(key: int) -> str | None:
    """The binding table's name of a Qt key ("Left", "W", ...), or None."""
    k = Qt.Key(key) if not isinstance(key, Qt.Key) else key
    if k in _SPECIAL_KEYS:
        return _SPECIAL_KEYS[k]
    v = int(k.value) if hasattr(k, "value") else int(k)
    if int(Qt.Key.Key_A.value) <= v <= int(Qt.Key.Key_Z.value):
        return chr(v)
    return None


def qt_key_for(name: str) -> Qt.Key:
    """The Qt key of a binding-table key name (inverse of :func:`key_name`)."""
    for k, n in _SPECIAL_KEYS.items():
        if n == name:
            return k
    return Qt.Key(ord(name.upper()))


class AnnotatorWidget(QWidget):
    """See the module docstring. ``out``: where Save writes the object (first view), or, with
    ``object_dir`` (add-view mode), the object the new view is added to."""

    saved = Signal(str)
    discarded = Signal()
    error = Signal(str)
    changed = Signal()

    def __init__(self, session=None, *, out: str | Path | None = None, object_dir: str | Path | None = None,
                 preview=True, parent=None) -> None:
        super().__init__(parent)
        self.setWindowTitle("SinRef Studio - annotate")
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
        self.session = None
        self.out = None if out is None else Path(out)
        self.object_dir = None if object_dir is None else Path(object_dir)
        self.registration = None  # AddViewResult in add-view mode
        self.border_warning: str | None = None  # set when the object touches the image border
        self.last_update_s = 0.0
        self.last_preview_s = 0.0
        self.preview_box = None  # the box the preview last showed
        self._renderer = None
        self._preview_wanted = bool(preview)
        if preview is not True and preview not in (False, None):
            self._renderer = preview  # a shared PreviewRenderer

        self.image_view = ImageView("no frame")
        self.preview_view = ImageView("3-D preview")
        self.preview_view.setMinimumSize(320, 240)
        # mouse: drag a face, the top, the centre or the rotation handle in the image view
        self.image_view.installEventFilter(self)
        self.image_view.setMouseTracking(False)
        self._drag = None  # (handle, uv0, box0, last box) while the left button is held on the box
        self.keys_label = QLabel(bindings_text() + "\n\n     Mouse  drag a face / the top / the centre;"
                                 "\n            the handle beyond +x turns it")
        f = QFont("monospace")
        f.setStyleHint(QFont.StyleHint.Monospace)
        f.setPointSize(8)
        self.keys_label.setFont(f)
        self.keys_label.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        self.box_label = QLabel("")
        self.box_label.setFont(f)
        self.status = QLabel("")
        self.status.setWordWrap(True)
        self.status.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Preferred)

        self.save_btn = QPushButton("Save (Ctrl+S)")
        self.discard_btn = QPushButton("Discard")
        self.undo_btn = QPushButton("Undo (Ctrl+Z)")
        self.redo_btn = QPushButton("Redo (Ctrl+Y)")
        self.reset_btn = QPushButton("Reset to proposal")
        self.register_btn = QPushButton("Register view")
        self.accept_btn = QPushButton("Accept view")
        for b in (self.save_btn, self.discard_btn, self.undo_btn, self.redo_btn, self.reset_btn, self.register_btn,
                  self.accept_btn):
            b.setFocusPolicy(Qt.FocusPolicy.NoFocus)  # keys always reach the annotator
        self.save_btn.clicked.connect(self.save)
        self.discard_btn.clicked.connect(self.discard)
        self.undo_btn.clicked.connect(lambda: self._command("undo"))
        self.redo_btn.clicked.connect(lambda: self._command("redo"))
        self.reset_btn.clicked.connect(self.reset)
        self.register_btn.clicked.connect(self.register_view)
        self.accept_btn.clicked.connect(self.accept_view)

        grid = QGridLayout()
        grid.addWidget(self.image_view, 0, 0, 2, 1)
        grid.addWidget(self.preview_view, 0, 1)
        right = QVBoxLayout()
        right.addWidget(self.box_label)
        right.addWidget(self.keys_label)
        right.addStretch(1)
        grid.addLayout(right, 1, 1)
        grid.setColumnStretch(0, 3)
        grid.setColumnStretch(1, 2)
        buttons = QHBoxLayout()
        for b in (self.undo_btn, self.redo_btn, self.reset_btn, self.register_btn, self.accept_btn, self.discard_btn,
                  self.save_btn):
            buttons.addWidget(b)
        lay = QVBoxLayout(self)
        lay.addLayout(grid, 1)
        lay.addWidget(self.status)
        lay.addLayout(buttons)

        self._preview_timer = QTimer(self)
        self._preview_timer.setSingleShot(True)
        self._preview_timer.setInterval(0)
        self._preview_timer.timeout.connect(self._render_preview)
        self._set_mode()
        if session is not None:
            self.set_session(session)

    # -- state ----------------------------------------------------------------------------------

    def _set_mode(self) -> None:
        view_mode = self.object_dir is not None
        self.register_btn.setVisible(view_mode)
        self.accept_btn.setVisible(view_mode)
        self.save_btn.setVisible(not view_mode)
        self.accept_btn.setEnabled(False)

    def set_session(self, session) -> None:
        self.session = session
        self.registration = None
        self.refresh()

    def open_frame(self, rgb, depth_m, intrinsics, board, *, name: str, out: str | Path | None = None) -> bool:
        """Start (or reopen from its autosave) the annotation of a frame; a bad frame (no board,
        nothing on it, no depth, an unwritable output, another frame's autosave) is reported in the
        widget's status line and ``error``, and False returned (the autosave stays)."""
        from sinref_app.annotation.session import AnnotationSession
        from sinref_app.annotation.store import open_session

        if out is not None:
            self.out = Path(out)
        try:
            if self.out is not None and self.object_dir is None:
                session, resumed = open_session(rgb, depth_m, intrinsics, board, name=name, out=self.out)
            else:
                session, resumed = AnnotationSession.start(rgb, depth_m, intrinsics, board, name=name), False
        except SinrefError as e:
            self.show_status(f"cannot annotate this frame: {e}", error=True)
            return False
        self.set_session(session)
        self.show_status(f"reopened the unfinished annotation ({session.presses} key presses)" if resumed else
                         "proposed box: check it in both views, nudge with the keys, then Save")
        self.warn_if_cut_off()
        return True

    def open_prepared(self, session, resumed: bool = False, error: str | None = None) -> bool:
        """Show an annotation started elsewhere (the window starts it on a worker: the board pose and
        the proposal take ~0.4 s, too long for the GUI thread); ``error``: why it could not start
        (shown like :meth:`open_frame`'s, False returned)."""
        if error is not None or session is None:
            self.show_status(f"cannot annotate this frame: {error or 'no annotation'}", error=True)
            return False
        self.set_session(session)
        self.show_status(f"reopened the unfinished annotation ({session.presses} key presses)" if resumed else
                         "proposed box: check it in both views, nudge with the keys, then Save")
        self.warn_if_cut_off()
        return True

    def warn_if_cut_off(self) -> str | None:
        """Warn (status line, ``border_warning``) when the object touches the image border: part of
        it is out of view, so the proposed box is likely too small; returns the warning or None."""
        from sinref_app.annotation.framing import check_session

        self.border_warning = None
        if self.session is None:
            return None
        c = check_session(self.session)
        if not c.ok:
            self.border_warning = (f"WARNING: {c.reason}: part of the object may be out of view and the box too "
                                   "small; check its size, or take the frame from farther away")
            self.status.setText(self.border_warning)
            self.status.setStyleSheet("QLabel { color: #b06000; font-weight: bold; }")
        return self.border_warning

    def show_status(self, text: str, error: bool = False) -> None:
        self.status.setText(text)
        self.status.setStyleSheet("QLabel { color: #d93025; font-weight: bold; }" if error else "QLabel { color: #188038; }")
        if error:
            self.error.emit(text)

    # -- mouse ------------------------------------------------------------------------------------

    def eventFilter(self, obj, ev) -> bool:  # noqa: N802 (Qt)
        if obj is not self.image_view or self.session is None or self.registration is not None:
            return super().eventFilter(obj, ev)
        t = ev.type()
        if t == QEvent.Type.MouseButtonPress and ev.button() == Qt.MouseButton.LeftButton:
            return self._drag_start(ev.position())
        if t == QEvent.Type.MouseMove and self._drag is not None:
            self._drag_to(ev.position(), final=False)
            return True
        if t == QEvent.Type.MouseButtonRelease and self._drag is not None and ev.button() == Qt.MouseButton.LeftButton:
            self._drag_to(ev.position(), final=True)
            return True
        return super().eventFilter(obj, ev)

    def _drag_start(self, pos) -> bool:
        from sinref_app.annotation.drag import pick_handle

        uv = self.image_view.to_image(pos.x(), pos.y())
        if uv is None:
            return False
        s = self.session
        h = pick_handle(s.box, s.observation.T_board2cam, s.intrinsics, uv)
        if h is None:
            return False
        self._drag = (h, uv, s.box, s.box)
        self.setFocus()  # the keys keep working after a drag
        return True

    def _drag_to(self, pos, final: bool) -> None:
        """Follow the mouse (outline only, fast) and, on release, commit the box as one step."""
        from sinref_app.annotation.drag import drag_box

        h, uv0, box0, last = self._drag
        uv = self.image_view.to_image(pos.x(), pos.y())
        s = self.session
        new = last if uv is None else drag_box(box0, s.observation.T_board2cam, s.intrinsics, h, uv0, uv)
        if not final:
            self._drag = (h, uv0, box0, new)
            from sinref_app.annotation.drag import draw_handles

            img = draw_annotation(s.rgb, s.intrinsics, s.observation.T_board2cam, new, None)
            self.image_view.set_image(draw_handles(img, new, s.observation.T_board2cam, s.intrinsics))
            return
        self._drag = None
        if new != box0:
            t = time.perf_counter()
            try:
                s.set_box(new, Action("drag"))
            except SinrefError as e:
                self.show_status(f"autosave failed: {e}", error=True)
            self.refresh(t0=t)
        else:
            self.refresh()

    # -- keys -------------------------------------------------------------------------------------

    def keyPressEvent(self, event) -> None:  # noqa: N802 (Qt)
        name = key_name(event.key())
        mods = event.modifiers()
        ctrl = bool(mods & Qt.KeyboardModifier.ControlModifier)
        shift = bool(mods & Qt.KeyboardModifier.ShiftModifier)
        cmd = lookup(name, ctrl=ctrl, shift=shift) if name else None
        if cmd is None or self.session is None:
            super().keyPressEvent(event)
            return
        self._command(cmd)
        event.accept()

    def _command(self, cmd) -> None:
        if self.session is None:
            return
        t = time.perf_counter()
        try:
            if isinstance(cmd, Action):
                self.session.apply(cmd)
            elif cmd == "undo":
                self.session.undo()
            elif cmd == "redo":
                self.session.redo()
            elif cmd == "save":
                self.save()
                return
        except SinrefError as e:  # e.g. the autosave cannot be written: say so, keep going
            self.show_status(f"autosave failed: {e}", error=True)
        self.registration = None
        self.accept_btn.setEnabled(False)
        self.refresh(t0=t)

    def reset(self) -> None:
        if self.session is not None:
            self.session.reset()
            self.refresh()

    # -- views ------------------------------------------------------------------------------------

    def refresh(self, t0: float | None = None) -> None:
        """Redraw the image view now and queue the preview."""
        t = time.perf_counter() if t0 is None else t0
        s = self.session
        if s is None:
            return
        if self.registration is not None:
            img = self.registration.overlay
        else:
            from sinref_app.annotation.drag import draw_handles

            img = draw_annotation(s.rgb, s.intrinsics, s.observation.T_board2cam, s.box, s.mask())
            img = draw_handles(img, s.box, s.observation.T_board2cam, s.intrinsics)
        self.image_view.set_image(img)
        b = s.box
        self.box_label.setText(
            f"box {b.size[0] * 1000:.0f} x {b.size[1] * 1000:.0f} x {b.size[2] * 1000:.0f} mm, yaw {np.degrees(b.yaw_rad):.1f} deg\n"
            f"centre ({b.centre[0] * 1000:.0f}, {b.centre[1] * 1000:.0f}, {b.centre[2] * 1000:.0f}) mm on the board;"
            f" {s.presses} presses")
        self.undo_btn.setEnabled(s.can_undo())
        self.redo_btn.setEnabled(s.can_redo())
        self.last_update_s = time.perf_counter() - t
        if self._preview_wanted:
            self._preview_timer.start()
        self.changed.emit()

    def _render_preview(self) -> None:
        if self.session is None:
            return
        t = time.perf_counter()
        try:
            if self._renderer is None:
                from sinref_app.ui.preview3d import PreviewRenderer

                self._renderer = PreviewRenderer()
            img = self._renderer.render(self.session)
        except Exception as e:  # noqa: BLE001 - a renderer failure must not lose the annotation
            self._preview_wanted = False
            self.preview_view.setText(f"3-D preview unavailable: {e}")
            return
        self.preview_view.set_image(img)
        self.preview_box = self.session.box
        self.last_preview_s = time.perf_counter() - t

    def render_preview_now(self) -> None:
        """Render the queued preview immediately (tests, screenshots)."""
        self._preview_timer.stop()
        self._render_preview()

    # -- save / discard / add view -------------------------------------------------------------------

    def save(self) -> bool:
        from sinref_app.annotation.store import save_annotation

        if self.session is None or self.out is None:
            self.show_status("nothing to save (no frame or no output folder)", error=True)
            return False
        if self.object_dir is not None:
            return self.accept_view()
        try:
            path = save_annotation(self.session, self.out, extra={"operator": "annotator widget"})
        except SinrefError as e:
            self.show_status(f"not saved: {e} (the work in progress is kept)", error=True)
            return False
        self.show_status(f"saved {path} ({self.session.presses} key presses)")
        self.saved.emit(str(path))
        return True

    def discard(self) -> None:
        from sinref_app.annotation.store import discard_autosave

        if self.out is not None:
            moved = discard_autosave(self.out)
            self.show_status(f"discarded (the work in progress is kept in {moved})" if moved else "discarded")
        self.discarded.emit()

    def register_view(self) -> bool:
        from sinref_app.annotation.onboard import register_view

        if self.session is None or self.object_dir is None:
            return False
        try:
            self.registration = register_view(self.object_dir, self.session)
        except SinrefError as e:
            self.show_status(f"registration failed: {e}", error=True)
            return False
        self.accept_btn.setEnabled(True)
        self.refresh()
        self.show_status(f"registered (score {self.registration.estimate.score:.2f}): check the overlay, then Accept view")
        return True

    def accept_view(self) -> bool:
        from sinref_app.annotation.onboard import accept_view

        if self.registration is None and not self.register_view():
            return False
        try:
            path = accept_view(self.registration, self.object_dir)
        except SinrefError as e:
            self.show_status(f"view not stored: {e}", error=True)
            return False
        self.show_status(f"view stored as {path}")
        self.saved.emit(str(path))
        return True


def save_screenshots(w: AnnotatorWidget, path: str | Path) -> list[Path]:
    """Grab the running widget into ``path`` (PNG) plus ``*_image.png`` (image view) and
    ``*_preview.png`` (3-D preview); returns the files."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    w.render_preview_now()
    QApplication.processEvents()
    files = [path, path.with_name(path.stem + "_image.png"), path.with_name(path.stem + "_preview.png")]
    w.grab().save(str(files[0]))
    w.image_view.grab().save(str(files[1]))
    w.preview_view.grab().save(str(files[2]))
    return files


def run_standalone(*, session=None, out=None, name=None, board=None, frame=None, add_view=False,
                   screenshot: str | Path | None = None) -> int:
    """Open the annotator in its own window (``sinref annotate``); returns 0 when saved, 1 otherwise.
    With ``screenshot`` it grabs the window (:func:`save_screenshots`) and closes without saving."""
    from sinref_app.annotation.session import AnnotationSession

    app = QApplication.instance() or QApplication([])
    if session is None:
        rgb, depth, K = frame
        session = AnnotationSession.start(rgb, depth, K, board, name=name or Path(out).name)
    w = AnnotatorWidget(session, out=None if add_view else out, object_dir=out if add_view else None)
    result = {"saved": False}

    def on_saved(_):
        result["saved"] = True
        w.close()

    w.saved.connect(on_saved)
    w.discarded.connect(w.close)
    w.resize(1200, 620)
    w.show()
    if screenshot is not None:
        for f in save_screenshots(w, screenshot):
            print(f"wrote {f}")
        w.close()
        return 0
    app.exec()
    return 0 if result["saved"] else 1
