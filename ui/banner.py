"""The cell-state banner: one persistent line saying what the cell is doing, never a log message.

States, most urgent first (:func:`cell_state` decides, Qt-free):

* ``stopped``: STOP was pressed or the safety layer latched a fault; motion stays refused until
  the operator inspects the cell and presses Acknowledge;
* ``running``: a job runs (STOP halts it);
* ``connecting``: the devices are being opened;
* ``connected``: ready;
* ``disconnected``: no devices open.

The banner is refreshed from the controller's signals (session, STOP, Acknowledge, job start and
end, safety events) and a slow timer (a watchdog may latch a fault on a worker thread); the status
bar stays for transient messages, so no event can overwrite the banner.
"""

from __future__ import annotations

from dataclasses import dataclass

from PySide6.QtCore import QTimer
from PySide6.QtWidgets import QLabel, QSizePolicy

ACK_HINT = "inspect the cell, then press Acknowledge (Ctrl+Shift+A)"

STATE_STYLES = {
    "stopped": "background: #c62828; color: white;",
    "running": "background: #1565c0; color: white;",
    "connecting": "background: #5f6368; color: white;",
    "connected": "background: #2e7d32; color: white;",
    "disconnected": "background: #3c4043; color: #e8eaed;",
}


@dataclass(frozen=True)
class CellState:
    """``state`` (a key of :data:`STATE_STYLES`) and the banner's ``text``."""

    state: str
    text: str


def stop_reason(session) -> str | None:
    """Why the cell is stopped (None when it is not): the operator's STOP or a latched safety fault."""
    if session is None:
        return None
    stopped = getattr(session, "stopped", None)
    if stopped is not None and stopped.is_set():
        return getattr(session, "stop_reason", "") or "STOP pressed"
    fault = getattr(getattr(session, "robot", None), "fault", None)
    return str(fault) if fault else None


def cell_state(session, job: str | None) -> CellState:
    """The banner for a session (None: not connected) and the running job's name (None: idle)."""
    reason = stop_reason(session)
    if reason is not None:
        return CellState("stopped", f"STOPPED ({reason}) - {ACK_HINT}")
    if job is not None and session is None and job.startswith("connect"):
        return CellState("connecting", "CONNECTING - opening the devices ...")
    if job is not None:
        return CellState("running", f"RUNNING: {job} - STOP (Esc) halts the robot at any time")
    if session is None:
        return CellState("disconnected", "DISCONNECTED - Devices: Connect (Ctrl+D)")
    urls = getattr(session, "requested_urls", None) or getattr(session, "urls", None) or {}
    robot = str(urls.get("robot", ""))
    if len(robot) > 48:  # a URL cannot wrap: keep the banner one line
        robot = robot[:47] + "\u2026"
    return CellState("connected", "CONNECTED" + (f" to {robot}" if robot else "") + " - ready")


class CellStateBanner(QLabel):
    """See module docstring; ``state`` is the last :class:`CellState` shown."""

    def __init__(self, ctl, parent=None) -> None:
        super().__init__(parent)
        self.ctl = ctl
        self.setObjectName("cell_state")
        self.setWordWrap(True)
        # never wider than the space it gets: a long text must not widen the window
        self.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.setMinimumWidth(200)
        self.state: CellState | None = None
        for sig in (ctl.session_changed, ctl.stopped, ctl.runner.started, ctl.runner.finished):
            sig.connect(lambda *_: self.refresh())
        ctl.acknowledged.connect(self.refresh)
        ctl.log_line.connect(lambda level, _t: self.refresh() if level == "safety" else None)
        self._timer = QTimer(self)
        self._timer.timeout.connect(self.refresh)
        self._timer.start(500)
        self.refresh()

    def refresh(self) -> None:
        st = cell_state(self.ctl.session, self.ctl.runner.name)
        if st == self.state:
            return
        self.state = st
        self.setText(st.text)
        self.setToolTip(st.text)
        self.setStyleSheet(f"QLabel#cell_state {{ {STATE_STYLES[st.state]} font-size: 12pt; font-weight: bold;"
                           " padding: 4px 10px; border-radius: 4px; }")
