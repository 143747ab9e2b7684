"""Forward-only progress for one job: whatever fractions a flow reports, the bar never moves back.

The flows report ``progress(fraction, message)`` in their own terms, and some restart their scale:
grasp all says ``0 -> 0.5`` for each find-and-pick round of an object, so a retry reports
``0 -> 0.5 -> 0 -> 0.5 -> 1``. :class:`MonotoneProgress` turns any such sequence into a fraction
that never decreases: when the reported fraction goes back, a new *segment* starts where the bar
stands, and the segment's reported range (from the value it went back to, up to 1) is mapped onto
what is left of the bar. Within a segment the shown fraction rises with the reported one; a value
that is not finite is ignored; out-of-range values are clipped to [0, 1].

Stages: the message's leading words (up to ``:`` or ``(``) name the stage (``"find (0/2 done)"`` is
stage ``"find"``, ``"pick cracker (attempt 1)"`` is ``"pick cracker"``); a change of name is a new
stage, numbered from 1.

Estimate of what remains: ``elapsed * (1 - shown) / shown`` seconds once the bar shows at least
:data:`MIN_FRACTION_FOR_ESTIMATE` (before that there is nothing to extrapolate from); the clock is
injectable (tests). Qt-free: the window's job runner feeds it on the GUI thread.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field

#: below this shown fraction no estimate of the remaining time is given (too little to go on)
MIN_FRACTION_FOR_ESTIMATE = 0.05

_STAGE_END = re.compile(r"[:(]")


def stage_of(message: str) -> str:
    """The stage name of a progress message: its text before the first ``:`` or ``(``, trimmed."""
    head = _STAGE_END.split(message, maxsplit=1)[0].strip()
    return head or message.strip()


@dataclass(frozen=True)
class ProgressView:
    """What the job bar shows: ``fraction`` in [0, 1] (never below an earlier one of the same job),
    the ``stage`` name and its 1-based ``stage_index`` (0 before any message), the last non-empty
    ``message``, and ``remaining_s`` (seconds, None while unknown)."""

    fraction: float
    stage: str = ""
    stage_index: int = 0
    message: str = ""
    remaining_s: float | None = None

    def text(self, job: str) -> str:
        """One line for the job label, e.g. ``"grasp all - stage 2, pick cracker (attempt 1) - 50 %,
        about 20 s left"``."""
        parts = [job]
        if self.message:
            parts.append(f"stage {self.stage_index}, {self.message}")
        tail = f"{self.fraction * 100:.0f} %"
        if self.remaining_s is not None:
            tail += f", about {format_duration(self.remaining_s)} left"
        parts.append(tail)
        return " - ".join(parts)


def format_duration(seconds: float) -> str:
    """``"8 s"``, ``"2 min 05 s"`` (seconds rounded up: an estimate should not promise too little)."""
    s = max(0, int(math.ceil(seconds)))
    if s < 60:
        return f"{s} s"
    return f"{s // 60} min {s % 60:02d} s"


@dataclass
class MonotoneProgress:
    """See module docstring. ``update`` returns the :class:`ProgressView` to show."""

    clock: Callable[[], float] = time.monotonic
    stages: list[str] = field(default_factory=list)
    _t0: float = field(init=False)
    _shown: float = field(init=False, default=0.0)
    _floor: float = field(init=False, default=0.0)  # where the current segment starts on the bar
    _base: float = field(init=False, default=0.0)  # the reported fraction the segment started from
    _last: float = field(init=False, default=0.0)  # the last reported fraction (clipped)
    _message: str = field(init=False, default="")

    def __post_init__(self) -> None:
        self._t0 = self.clock()

    @property
    def fraction(self) -> float:
        return self._shown

    def update(self, fraction: float, message: str = "") -> ProgressView:
        r = float(fraction) if fraction is not None else math.nan
        if math.isfinite(r):
            r = min(1.0, max(0.0, r))
            if r < self._last:  # the flow restarted its scale (a retry, a new round)
                self._floor, self._base = self._shown, r
            self._last = r
            span = 1.0 - self._base
            seg = 1.0 if span <= 0.0 else (r - self._base) / span
            # max(): float rounding in the mapping must never show a hair less than before
            self._shown = max(self._shown, min(1.0, self._floor + (1.0 - self._floor) * seg))
        if message:
            self._message = message
            name = stage_of(message)
            if not self.stages or self.stages[-1] != name:
                self.stages.append(name)
        return self.view()

    def finish(self) -> ProgressView:
        """The job ended: the bar is full, nothing remains."""
        self._shown = self._last = 1.0
        return self.view()

    def view(self) -> ProgressView:
        return ProgressView(self._shown, self.stages[-1] if self.stages else "", len(self.stages), self._message,
                            self.remaining_s())

    def remaining_s(self) -> float | None:
        f = self._shown
        if f >= 1.0:
            return 0.0
        if f < MIN_FRACTION_FOR_ESTIMATE:
            return None
        return max(0.0, self.clock() - self._t0) * (1.0 - f) / f


__all__ = ["MIN_FRACTION_FOR_ESTIMATE", "MonotoneProgress", "ProgressView", "format_duration", "stage_of"]
