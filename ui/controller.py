"""The window's glue (GUI thread): settings, project, the open cell session, the job runner, STOP.

:class:`AppController` owns no domain logic: it opens :class:`sinref_app.app.cell.CellSession`,
keeps :class:`sinref_app.app.project.Project` and :class:`sinref_app.app.settings.AppSettings`,
starts jobs (plain functions from ``sinref_app.app``) on :class:`~sinref_app.ui.worker.JobRunner`
and relays safety events into the log. The motion confirmation the safety layer asks for runs on
the GUI thread (:meth:`confirm_motion` is called from the worker and blocks it until answered).

Confirmation policy: a job the operator approved as a whole (``approve_motions=True``: "Grasp all",
after its dialog) confirms its motions itself, each logged; any other motion (wizards, "move to
view") asks the operator per motion. ``asker(title, text) -> bool`` is injectable (tests).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from PySide6.QtCore import QObject, Signal, Slot
from PySide6.QtWidgets import QMessageBox, QWidget

from sinref_app.app.settings import load_settings, save_settings
from sinref_app.errors import SinrefError
from sinref_app.ui.worker import JobRunner, TaskState

log = logging.getLogger(__name__)


#: what a job's motions are for, in the operator's words (by the job name's first word(s))
MOTION_PURPOSES = {
    "camera over board": "put the wrist camera over the calibration board",
    "hand-eye wizard": "hand-eye calibration: look at the board from the next pose",
    "view": "look at {rest} on the board, for its annotation",
    "teach": "look at {rest} on the board, to teach it",
    "put back": "take the arm back to where it was before annotating {rest}",
    "find": "move the camera to the find view",
    "plan preview": "move the camera to the find view (plan preview)",
    "grasp all": "pick the objects into the bin",
}


def motion_purpose(job: str | None) -> str:
    """What a motion of the job ``job`` is for, in operator terms ("" when no job runs)."""
    if not job:
        return ""
    for key, text in MOTION_PURPOSES.items():
        if job == key or job.startswith(key + " "):
            return text.format(rest=job[len(key):].strip() or "the object")
    return f"the job '{job}'"


class _AskRequest:
    def __init__(self, title: str, text: str) -> None:
        self.title, self.text = title, text
        self.answer = False
        self.done = threading.Event()


class AppController(QObject):
    """See module docstring. Signals carry plain Python values."""

    log_line = Signal(str, str)  # level ("info", "warn", "error", "safety"), text
    session_changed = Signal(object)  # CellSession or None
    project_changed = Signal(object)  # Project or None
    stopped = Signal(str)
    acknowledged = Signal()
    _ask = Signal(object)

    def __init__(self, settings_path: str | Path | None = None, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.settings_path = Path(settings_path) if settings_path is not None else None
        self.settings, msg = load_settings(self.settings_path)
        self._startup_message = msg
        self.session = None
        self.project = None
        self.runner = JobRunner(self)
        self.asker: Callable[[str, str], bool] = self._ask_dialog
        self.dialog_parent: QWidget | None = None
        self._approved_job: str | None = None
        self._pending: list[_AskRequest] = []
        self._dialogs: list[QMessageBox] = []  # open confirmation dialogs (STOP closes them: "no")
        self.stop_times: list[float] = []  # perf_counter of each STOP press (bench)
        self._ask.connect(self._answer)
        self.runner.started.connect(lambda n: self.info(f"job started: {n}"))
        self.runner.finished.connect(self._job_finished)
        self.runner.failed.connect(self._job_failed)

    # ------------------------------------------------------------------ log
    def info(self, text: str) -> None:
        self.log_line.emit("info", text)

    def warn(self, text: str) -> None:
        self.log_line.emit("warn", text)

    def error(self, text: str) -> None:
        self.log_line.emit("error", text)

    def startup_messages(self) -> list[str]:
        return [self._startup_message] if self._startup_message else []

    def _safety_event(self, text: str) -> None:  # any thread: signal emission is thread-safe
        self.log_line.emit("safety", text)

    # ------------------------------------------------------------------ settings / project
    def update_settings(self, **changes: Any) -> None:
        s = self.settings.with_(**changes)
        try:
            s.validate()
        except ValueError as e:
            raise SinrefError(f"settings refused: {e}") from e
        self.settings = s
        try:
            save_settings(s, self.settings_path)
        except (OSError, SinrefError) as e:
            self.warn(f"settings not saved: {e}")

    def open_project(self, folder: str | Path, *, create: bool = True) -> None:
        """Open the project in ``folder``; ``create=False`` refuses a folder without a project
        (:class:`~sinref_app.errors.MissingFileError`) instead of making a new one."""
        from sinref_app.app.project import Project

        self.project = Project.open(folder, create=create)
        self.update_settings(last_project=str(Path(folder).resolve()))
        self.info(f"project: {self.project.folder} ({len(self.project.object_names())} objects)")
        self.project_changed.emit(self.project)

    def default_project_folder(self) -> Path:
        """Where a first start keeps its project: ``projects/default`` beside the settings file."""
        from sinref_app.app.settings import default_settings_path

        return (self.settings_path or default_settings_path()).parent / "projects" / "default"

    def open_last_project(self, default: Path | None = None) -> None:
        """The last project, else ``default`` (else :meth:`default_project_folder`), so a first start
        with no configuration can onboard objects at once."""
        from sinref_app.app.project import is_project

        last = self.settings.last_project
        if last and not is_project(last):
            # moved, deleted or on a drive not mounted: say so instead of making an empty one there
            self.warn(f"the last project {last} is not there any more; opening the default project "
                      "(Ctrl+O opens another)")
            last = None
        folder = last or str(default or self.default_project_folder())
        try:
            self.open_project(folder)
        except SinrefError as e:
            self.warn(f"could not open the last project {folder}: {e}")

    # ------------------------------------------------------------------ session
    def connect_devices(self, on_done: Callable[[Any], None] | None = None,
                        on_error: Callable[[str], None] | None = None) -> None:
        """Open the cell on a worker (the sim cell takes seconds to build).

        The project's accepted calibrations are used: ``calibrations/hand_eye.json`` gives
        ``T_cam2flange`` and ``calibrations/tcp.json`` the TCP (a real cell needs both; on
        ``sim://`` the simulated mount and hand stand in until they exist)."""
        if self.session is not None:
            return
        s = self.settings
        handeye = tcp = None
        if self.project is not None:
            he, tc = self.project.calibration_path("hand_eye"), self.project.calibration_path("tcp")
            handeye = he if he.exists() else None
            tcp = tc if tc.exists() else None

        def job(state: TaskState):
            state.progress(0.1, "opening devices")
            # imported here, on the worker: the first import of the cell stack takes ~0.9 s, which
            # froze the window when Connect was pressed
            from sinref_app.app.cell import CellSession
            from sinref_app.drivers.registry import cell_has_provider

            # a cell whose provider knows its limits (the simulated cell) uses them; else the settings'
            lim = None if cell_has_provider(s.robot_url) else s.limits.safety_limits()
            return CellSession.open(s.camera_url, s.robot_url, s.gripper_url, limits=lim,
                                    confirm=self.confirm_motion, on_event=self._safety_event, handeye=handeye,
                                    tcp=tcp)

        def done(session) -> None:
            self.session = session
            self.info(f"connected: camera {s.camera_url}, robot {s.robot_url}, gripper {s.gripper_url}")
            for what, path in (("hand-eye", handeye), ("TCP", tcp)):
                if path is not None:
                    self.info(f"{what} calibration from {path}")
            for note in getattr(session, "stand_ins", []):
                self.warn(f"stand-in: {note}")
            self.session_changed.emit(session)
            if on_done is not None:
                on_done(session)

        self.run_job("connect", job, on_done=done, on_error=on_error)

    def disconnect_devices(self) -> None:
        if self.session is None:
            return
        if self.runner.busy:
            self.warn(f"cannot disconnect while {self.runner.name!r} runs; press STOP first")
            return
        try:
            self.session.close()
        except Exception as e:
            self.warn(f"disconnect: {e}")
        self.session = None
        self.info("disconnected")
        self.session_changed.emit(None)

    def require_session(self):
        if self.session is None:
            raise SinrefError("connect the devices first (Devices section, Ctrl+D)")
        return self.session

    # ------------------------------------------------------------------ jobs
    def run_job(self, name: str, fn: Callable, *args: Any, approve_motions: bool = False,
                on_done: Callable[[Any], None] | None = None, on_error: Callable[[str], None] | None = None,
                on_partial: Callable[[Any], None] | None = None, **kwargs: Any) -> TaskState | None:
        """Start a job unless one runs (then say so and return None)."""
        if self.runner.busy:
            self.warn(f"{name}: busy with {self.runner.name!r}; wait or press STOP")
            return None
        self._approved_job = name if approve_motions else None
        return self.runner.start(name, fn, *args, on_done=on_done, on_error=on_error, on_partial=on_partial,
                                 **kwargs)

    @property
    def is_stopped(self) -> bool:
        """STOP pressed or a safety fault latched: motion is refused until Acknowledge."""
        from sinref_app.ui.banner import stop_reason

        return stop_reason(self.session) is not None

    def _job_failed(self, name: str, message: str) -> None:
        if self.is_stopped:  # a refused move while stopped says what gets the cell going again
            from sinref_app.ui.banner import ACK_HINT

            first, _, rest = message.partition("\n")
            message = f"{first} - the cell is STOPPED: {ACK_HINT}" + (f"\n{rest}" if rest else "")
        self.error(f"{name} failed: {message}")

    def _job_finished(self, name: str) -> None:
        self._approved_job = None
        self.info(f"job finished: {name}")

    # ------------------------------------------------------------------ confirmation (worker thread)
    def confirm_motion(self, request) -> bool:
        """The SafeRobot's confirmation callback; called on the worker thread that moves."""
        text = summary = request.describe() if hasattr(request, "describe") else str(request)
        if hasattr(request, "details"):  # what for, target TCP (mm, deg), length, speed
            T_tcp = getattr(self.session, "T_tcp2flange", None) if self.session is not None else None
            text = request.details(T_tcp2flange=T_tcp, purpose=motion_purpose(self.runner.name))
        if self.session is not None and getattr(self.session, "stopped", None) is not None \
                and self.session.stopped.is_set():
            return False
        if self._approved_job is not None and self.runner.busy and self.runner.name == self._approved_job:
            self._safety_event(f"confirmed with the job '{self._approved_job}': {summary}")
            return True
        return self.ask_from_worker("Confirm robot motion", text + "\n\nMove the robot? (STOP: Esc)", summary)

    def ask_from_worker(self, title: str, text: str, log_text: str | None = None) -> bool:
        if threading.current_thread() is threading.main_thread():
            return bool(self.asker(title, text))
        req = _AskRequest(title, text)
        self._pending.append(req)
        self._ask.emit(req)
        cancel = self.runner.state.cancel if self.runner.state is not None else None
        while not req.done.wait(0.05):
            if cancel is not None and cancel.is_set():
                req.answer = False
                break
        if req in self._pending:
            self._pending.remove(req)
        self._safety_event(("confirmed by the operator: " if req.answer else "declined: ")
                           + (log_text or text.splitlines()[0]))
        return req.answer

    @Slot(object)
    def _answer(self, req: _AskRequest) -> None:
        if req.done.is_set():
            return
        try:
            req.answer = bool(self.asker(req.title, req.text))
        finally:
            req.done.set()

    def _ask_dialog(self, title: str, text: str) -> bool:
        """A modal Yes/No question with a STOP button (STOP halts the cell and answers No)."""
        from sinref_app.ui.stop_guard import add_stop_button

        box = QMessageBox(QMessageBox.Icon.Question, title, text,
                          QMessageBox.StandardButton.Yes | QMessageBox.StandardButton.No, self.dialog_parent)
        box.setDefaultButton(QMessageBox.StandardButton.No)
        add_stop_button(box, lambda: self.stop("STOP pressed in a dialog"))
        self._dialogs.append(box)
        try:
            box.exec()
            yes = box.clickedButton() is not None and box.clickedButton() is box.button(
                QMessageBox.StandardButton.Yes)
        finally:
            self._dialogs.remove(box)
            box.deleteLater()
        return yes

    # ------------------------------------------------------------------ STOP
    def stop(self, reason: str = "STOP pressed") -> None:
        """Halt robot and gripper through the safety layer, cancel the running job; never raises."""
        self.stop_times.append(time.perf_counter())
        self.runner.cancel()
        for req in list(self._pending):  # a waiting confirmation is answered "no"
            req.answer = False
            req.done.set()
        for box in list(self._dialogs):  # ... and its dialog closes
            box.reject()
        if self.session is not None:
            try:
                self.session.stop(reason)
            except Exception as e:  # never let STOP itself fail silently
                self.error(f"STOP could not reach the robot ({e}) — use the hardware E-stop")
        self.log_line.emit("safety", f"STOP: {reason}")
        self.stopped.emit(reason)

    def acknowledge(self) -> None:
        if self.session is None:
            return
        if self.runner.busy:
            self.warn(f"wait for {self.runner.name!r} to end before acknowledging")
            return
        self.session.acknowledge()
        self.log_line.emit("safety", "acknowledged: motion allowed again")
        self.acknowledged.emit()
