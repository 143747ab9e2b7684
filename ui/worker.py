"""Long work off the GUI thread: a plain-Python job function taking a :class:`TaskState`.

Pattern (Orange's ``TaskState`` / ``ConcurrentMixin``, see ``shared/STYLE.md``): the job is a plain
function ``fn(state, *args)`` that reports with ``state.progress(fraction, message)`` and checks
``state.cancel`` (a :class:`threading.Event`) between steps; it can be tested without a widget.
:class:`JobRunner` runs one job at a time on a :class:`QThreadPool` and delivers progress, the result
and errors as Qt signals, which Qt queues onto the GUI thread (a :class:`QObject` created there).

Thread affinity: ``JobRunner`` and its signals live on the GUI thread; ``fn`` runs on a pool thread
and must never touch a widget.

Progress moves forward only: each job's reports pass through a
:class:`~sinref_app.app.job_progress.MonotoneProgress` (a flow that restarts its scale, as grasp all
does for each round, would otherwise move the bar back); ``progress`` carries the shown fraction and
``view`` the stage and the estimate of what remains.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal

from sinref_app.app.job_progress import MonotoneProgress, ProgressView
from sinref_app.errors import SinrefError


@dataclass
class TaskState:
    """Handed to a job: progress reporting and the cancel flag."""

    cancel: threading.Event = field(default_factory=threading.Event)
    _emit: Callable[[float, str], None] | None = None
    partial: Callable[[Any], None] | None = None

    def progress(self, fraction: float, message: str = "") -> None:
        if self._emit is not None:
            self._emit(float(max(0.0, min(1.0, fraction))), str(message))

    def set_partial_result(self, value: Any) -> None:
        if self.partial is not None:
            self.partial(value)

    @property
    def cancelled(self) -> bool:
        return self.cancel.is_set()


class _Signals(QObject):
    progress = Signal(float, str)
    partial = Signal(object)
    done = Signal(object)
    failed = Signal(str, bool)  # message, expected (a SinrefError) or a bug
    finished = Signal()


class _Runnable(QRunnable):
    def __init__(self, fn: Callable, state: TaskState, signals: _Signals, args: tuple, kwargs: dict) -> None:
        super().__init__()
        self.setAutoDelete(True)
        self.fn, self.state, self.signals, self.args, self.kwargs = fn, state, signals, args, kwargs

    def run(self) -> None:
        s = self.signals
        try:
            result = self.fn(self.state, *self.args, **self.kwargs)
        except SinrefError as e:
            s.failed.emit(str(e), True)
        except Exception as e:  # a bug: keep the app alive, show the trace in the log
            s.failed.emit(f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=6)}", False)
        else:
            s.done.emit(result)
        finally:
            s.finished.emit()


class JobRunner(QObject):
    """Runs one named job at a time; ``busy`` while it runs.

    Signals: ``started(name)``, ``progress(fraction, message)`` (the forward-only fraction, see the
    module docstring; ``view`` holds the full :class:`ProgressView`), ``finished(name)``,
    ``failed(name, message)``. ``clock`` times the estimate of what remains (injectable). Per-job callbacks ``on_done(result)`` / ``on_error(message)`` /
    ``on_partial(value)`` run on the GUI thread; ``on_done``/``on_error`` run after the runner is
    free again (``busy`` False), so they may start the next job.
    """

    started = Signal(str)
    progress = Signal(float, str)
    finished = Signal(str)
    failed = Signal(str, str)

    def __init__(self, parent: QObject | None = None, pool: QThreadPool | None = None) -> None:
        super().__init__(parent)
        self.pool = pool or QThreadPool.globalInstance()
        self.name: str | None = None
        self.state: TaskState | None = None
        self._signals: _Signals | None = None
        self.clock: Callable[[], float] | None = None
        self.tracker: MonotoneProgress | None = None
        self.view: ProgressView = ProgressView(0.0)

    @property
    def busy(self) -> bool:
        return self.name is not None

    def start(self, name: str, fn: Callable, *args: Any, on_done: Callable[[Any], None] | None = None,
              on_error: Callable[[str], None] | None = None, on_partial: Callable[[Any], None] | None = None,
              **kwargs: Any) -> TaskState:
        """Start ``fn(state, *args, **kwargs)`` on the pool; refuses while another job runs."""
        if self.busy:
            raise RuntimeError(f"job {self.name!r} is still running")
        sig = _Signals()  # created on the GUI thread: its slots run there
        state = TaskState()
        state._emit = sig.progress.emit
        state.partial = sig.partial.emit
        tracker = MonotoneProgress(self.clock) if self.clock is not None else MonotoneProgress()

        def forward(fraction: float, message: str) -> None:  # GUI thread (sig lives there)
            if self.tracker is not tracker:
                return  # a late report of a job that ended
            self.view = tracker.update(fraction, message)
            self.progress.emit(self.view.fraction, message)

        sig.progress.connect(forward)
        if on_partial is not None:
            sig.partial.connect(on_partial)
        outcome: dict = {}
        sig.done.connect(lambda result: outcome.update(result=result))
        sig.failed.connect(lambda msg, expected: outcome.update(error=msg))

        def finished() -> None:
            # the runner is free again BEFORE the callbacks run, so a callback may start the next job
            self.name, self.state, self._signals = None, None, None
            if outcome.get("error") is None:
                self.view = tracker.finish()
            self.tracker = None
            self.finished.emit(name)
            if "error" in outcome:
                self.failed.emit(name, outcome["error"])
                if on_error is not None:
                    on_error(outcome["error"])
            elif on_done is not None:
                on_done(outcome.get("result"))

        sig.finished.connect(finished)
        self.name, self.state, self._signals = name, state, sig
        self.tracker, self.view = tracker, tracker.view()
        self.started.emit(name)
        self.pool.start(_Runnable(fn, state, sig, args, kwargs))
        return state

    def cancel(self) -> None:
        if self.state is not None:
            self.state.cancel.set()
