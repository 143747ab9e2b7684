"""Typed calibration failures, all under :class:`sinref_app.errors.CalibrationError`.

The CLI turns every one of them into a one-line message and exit code 2.
"""

from __future__ import annotations

from sinref_app.errors import CalibrationError, InputError


class BoardDefinitionError(InputError):
    """A board definition file is missing fields, has impossible values or is unknown."""


class NoBoardError(CalibrationError):
    """No ChArUco board (no marker / no corner) was found in an image."""


class TooFewCornersError(CalibrationError):
    """Too few ChArUco corners were detected to estimate a pose."""


class BadGeometryError(CalibrationError):
    """The detected corners are (nearly) collinear or cover too little of the board."""


class TooFewPosesError(CalibrationError):
    """Not enough robot poses / views for the requested calibration."""


class MismatchedInputsError(CalibrationError):
    """Inputs that must pair one to one (robot poses and board poses, images and poses) do not."""


class DegenerateMotionError(CalibrationError):
    """The robot motion is too poor (too little rotation diversity) to determine the result."""


class ResultRejectedError(CalibrationError):
    """A calibration was computed but its residuals exceed the acceptance limits."""


class CalibrationFileError(InputError):
    """A stored calibration file is unreadable, of an unknown version or fails validation."""
