"""STOP that always works: Esc in any window of the app, a STOP button in every modal dialog, and
the main window active again after a dialog closes.

Why an application event filter and not (only) a ``QShortcut``: a shortcut with
``Qt.ApplicationShortcut`` context is blocked while a modal dialog shadows its window (Qt's
``tryModalHelper``), so Esc in a confirmation dialog answered "No" but did not stop a move that
was already running; and after a dialog closed, no window was active, so no key reached the app.

:class:`StopGuard`, installed on the :class:`QApplication`:

* Esc (no modifiers) in any widget of any window of the app calls ``stop()`` once per key press
  (the ``ShortcutOverride`` is taken, so the window's own Esc shortcut does not fire a second time,
  and the key press is consumed: Esc is STOP everywhere, not "close this dialog");
* a dialog (``QDialog``, modal or not, message boxes and Qt's file and input dialogs included)
  gets a red "STOP (Esc)" button when it is shown;
* when a dialog hides and no window of the app has the focus, the main window is activated again
  (so the next Esc reaches the app). Native OS dialogs are not Qt widgets: their Esc is the OS's.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import QEvent, QObject, Qt, QTimer
from PySide6.QtGui import QGuiApplication
from PySide6.QtWidgets import QApplication, QBoxLayout, QDialog, QGridLayout, QPushButton, QWidget

STOP_BUTTON_NAME = "dialog_stop"
STOP_STYLE = ("QPushButton#dialog_stop { background: #c62828; color: white; font-weight: bold;"
              " padding: 6px 14px; border-radius: 4px; }")


def add_stop_button(dialog: QWidget, stop: Callable[[], None]) -> QPushButton:
    """Put a "STOP (Esc)" button into ``dialog`` (once); clicking it calls ``stop()`` (the dialog
    stays open: STOP is not an answer)."""
    old = dialog.findChild(QPushButton, STOP_BUTTON_NAME)
    if old is not None:
        return old
    b = QPushButton("STOP (Esc)", dialog)
    b.setObjectName(STOP_BUTTON_NAME)
    b.setStyleSheet(STOP_STYLE)
    b.setAutoDefault(False)  # Enter must never mean STOP, nor STOP mean Enter
    b.setDefault(False)
    b.setFocusPolicy(Qt.FocusPolicy.NoFocus)
    b.clicked.connect(lambda _=False: stop())
    lay = dialog.layout()
    if isinstance(lay, QBoxLayout):
        lay.insertWidget(0, b)
    elif isinstance(lay, QGridLayout):
        lay.addWidget(b, lay.rowCount(), 0, 1, max(1, lay.columnCount()))
    else:  # no layout to join: top-left corner, over the content
        b.move(6, 6)
    b.show()  # a child added while its dialog is being shown is not shown with it
    return b


def _is_escape(ev) -> bool:
    mods = ev.modifiers() & ~Qt.KeyboardModifier.KeypadModifier
    return ev.key() == Qt.Key.Key_Escape and mods == Qt.KeyboardModifier.NoModifier


class StopGuard(QObject):
    """See module docstring. ``main`` is the window activated again after a dialog; ``presses``
    counts the Esc presses handled (tests)."""

    def __init__(self, stop: Callable[[], None], main: QWidget | None = None, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self._stop = stop
        self.main = main
        self.presses = 0
        self.enabled = True

    def install(self, app: QApplication | None = None) -> StopGuard:
        (app or QApplication.instance()).installEventFilter(self)
        return self

    def uninstall(self) -> None:
        app = QApplication.instance()
        if app is not None:
            app.removeEventFilter(self)

    def _ours(self, obj) -> bool:
        """A widget of the main window or of a window opened from it (a dialog), or of a parentless
        dialog (a message box without a parent); not another main window's."""
        if not isinstance(obj, QWidget):
            return False
        w = obj.window()
        if self.main is None or w is self.main:
            return True
        p = w.parentWidget()
        while p is not None:
            if p.window() is self.main:
                return True
            p = p.window().parentWidget()
        return isinstance(w, QDialog) and w.parentWidget() is None

    def eventFilter(self, obj, ev) -> bool:  # noqa: N802 (Qt name)
        if not self.enabled:
            return False
        t = ev.type()
        if t == QEvent.Type.ShortcutOverride and self._ours(obj) and _is_escape(ev):
            ev.accept()  # "this key is for a widget": no QShortcut fires; the KeyPress comes to us
            return True
        if t == QEvent.Type.KeyPress and self._ours(obj) and _is_escape(ev):
            if not ev.isAutoRepeat():
                self.presses += 1
                self._stop()
            return True  # consumed: no second STOP from a parent, no dialog "cancel"
        if t == QEvent.Type.Show and isinstance(obj, QDialog) and self._ours(obj):
            add_stop_button(obj, self._stop)
        elif t == QEvent.Type.Hide and isinstance(obj, QWidget) and obj.isWindow() and obj is not self.main:
            QTimer.singleShot(0, self._reactivate)
        return False

    def _reactivate(self) -> None:
        """After a dialog closed: if no window of the app has the focus, give it to the main window."""
        m = self.main
        if m is None or not m.isVisible():
            return
        fw = QGuiApplication.focusWindow()
        if fw is None or not fw.isVisible():
            m.raise_()
            m.activateWindow()
