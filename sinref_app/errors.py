"""One exception tree for SinRef Studio.

Every expected failure is a :class:`SinrefError`; the command line turns it into a one-line
message on stderr and exit code 2. Bad *arguments* from programmers stay ``ValueError`` /
``TypeError``. Foreign errors are wrapped with ``raise ... from e`` so the cause is kept.

Tree::

    SinrefError
    ├── InputError            bad or unreadable user input (files, images, JSON)
    │   ├── MissingFileError
    │   ├── CorruptFileError
    │   ├── InvalidDepthError   depth all zero / NaN / wrong shape
    │   │   └── DepthUnitError  depth in the wrong unit (the object comes out the wrong size)
    │   ├── InvalidMaskError    mask empty, too few points, wrong shape
    │   ├── IntrinsicsError     intrinsics that do not fit the image
    │   ├── OutputNotWritableError  an output folder/file cannot be written
    │   ├── InvalidOptionError  a command-line option outside its allowed range
    │   └── AnnotationError     the annotator cannot go on (board, object, autosave)
    │       ├── BoardNotVisibleError
    │       ├── ObjectNotFoundError  nothing standing on or near the board
    │       └── AutosaveMismatchError  an autosave of another frame exists
    ├── DatasetError          malformed BOP dataset / refs.json / results CSV
    ├── EstimationError       estimator could not run (unknown estimator, ...)
    ├── CalibrationError      calibration inputs or results refused
    ├── ModelError            learned model / checkpoint problems
    ├── SimulationError       simulated cell failures
    └── DriverError           device IO
        ├── DeviceConnectionError
        ├── DeviceTimeoutError
        ├── ProtocolError
        ├── DeviceFaultError
        │   ├── UnreachableError  the arm cannot reach the target (refused before motion)
        │   ├── CollisionError    the arm was stopped short by contact
        │   └── ObjectDroppedError  the gripper lost the part it held
        ├── MissingExtraError  optional package not installed (names the extra)
        └── SafetyViolation    motion refused or stopped by the safety layer
            ├── OperatorStop       STOP was pressed (refused until Acknowledge)
            └── WorkspaceViolation  the target leaves the workspace or enters a keep-out zone
"""

from __future__ import annotations


class SinrefError(Exception):
    """Base of every expected SinRef Studio failure; ``str(e)`` is a message for the operator."""


class InputError(SinrefError):
    """User input that cannot be used."""


class MissingFileError(InputError):
    """A required file or folder does not exist."""


class CorruptFileError(InputError):
    """A file exists but cannot be read or parsed."""


class InvalidDepthError(InputError):
    """A depth image is all zero, NaN, negative or of the wrong shape."""


class DepthUnitError(InvalidDepthError):
    """Depth that looks metric but is in the wrong unit: the masked object comes out several times
    too small or too large for its reference (the message says which depth scale would fit)."""


class InvalidMaskError(InputError):
    """A mask is empty, has too few valid depth pixels, or has the wrong shape."""


class IntrinsicsError(InputError):
    """Camera intrinsics are invalid or do not fit the image size."""


class OutputNotWritableError(InputError):
    """An output folder or file cannot be created or written (permissions, read-only disk)."""


class InvalidOptionError(InputError):
    """A command-line option outside its allowed range (the message states the range)."""


class AnnotationError(InputError):
    """The annotator cannot propose or save a box for this frame."""


class BoardNotVisibleError(AnnotationError):
    """No (or too little of the) calibration board is visible in the annotated frame."""


class ObjectNotFoundError(AnnotationError):
    """No object stands on or near the board in the annotated frame's depth."""


class AutosaveMismatchError(AnnotationError):
    """An unfinished annotation of another frame is autosaved in the output folder (it is kept)."""


class DatasetError(SinrefError):
    """A BOP dataset, refs.json or results file is malformed."""


class EstimationError(SinrefError):
    """A pose estimator could not run (unknown name, bad configuration)."""


class CalibrationError(SinrefError):
    """Calibration inputs are insufficient or the result fails its checks."""


class ModelError(SinrefError):
    """A learned model or checkpoint cannot be built or loaded."""


class SimulationError(SinrefError):
    """The simulated cell failed (bad object file, unreachable pose, ...)."""


class DriverError(SinrefError):
    """Any device IO failure."""


class DeviceConnectionError(DriverError):
    """The device cannot be reached; check cable, address and power."""


class DeviceTimeoutError(DriverError):
    """The device did not answer or finish in time."""


class ProtocolError(DriverError):
    """The device answered with a malformed, truncated or unexpected message."""


class DeviceFaultError(DriverError):
    """The device reports a fault or alarm."""


class UnreachableError(DeviceFaultError):
    """The arm cannot reach a target (no inverse-kinematics solution, outside its range); the
    controller refused the move before anything moved."""


class CollisionError(DeviceFaultError):
    """The arm was stopped short of its target by contact (the controller's collision / shock
    detection alarm, or a stop off target with no other cause)."""


class ObjectDroppedError(DeviceFaultError):
    """The gripper reports that the part it held slipped out ("object dropped")."""


class MissingExtraError(DriverError):
    """An optional package is missing; the message names the extra to install."""


class SafetyViolation(DriverError):
    """A motion was refused or stopped by the safety layer; the message gives the reason."""


class OperatorStop(SafetyViolation):
    """The operator pressed STOP: every motion is refused until Acknowledge."""


class WorkspaceViolation(SafetyViolation):
    """A motion refused because its target leaves the workspace box or enters a keep-out zone."""

