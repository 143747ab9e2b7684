"""The pose-estimator interface shared by the geometric and the learned backends.

``estimator.estimate(reference, query_rgb, query_depth_m, intrinsics, query_mask)`` returns a
:class:`PoseEstimate`: either ``T_obj2cam`` (4x4, metres; maps object-frame points into the
query camera frame) with a fit score in [0, 1], or a "no estimate" result with the reason. Bad
*input* (wrong sizes, empty mask, all-zero depth) raises :class:`sinref_app.errors.InputError`;
a well-formed input the estimator cannot solve (too few points, no consistent alignment)
returns ``PoseEstimate.none(reason)``: never a silent wrong pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from sinref_app.geometry.camera import CameraIntrinsics
from sinref_app.io.reference import ReferenceRecord


@dataclass(frozen=True)
class PoseEstimate:
    """Result of one estimate. ``timings`` in seconds per stage; ``details`` free-form diagnostics."""

    T_obj2cam: np.ndarray | None
    score: float
    timings: dict[str, float] = field(default_factory=dict)
    reason: str = ""
    details: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.T_obj2cam is not None

    @classmethod
    def none(cls, reason: str, timings: dict[str, float] | None = None) -> "PoseEstimate":
        """The "no estimate" result, with a reason for the operator."""
        return cls(None, 0.0, dict(timings or {}), reason)

    def to_json(self) -> dict:
        return {
            "ok": self.ok,
            "T_obj2cam": None if self.T_obj2cam is None else np.asarray(self.T_obj2cam).tolist(),
            "score": float(self.score),
            "timings_s": {k: float(v) for k, v in self.timings.items()},
            "reason": self.reason,
            "units": "metres; T_obj2cam maps object-frame points into the query camera frame",
        }


@runtime_checkable
class PoseEstimator(Protocol):
    """Anything that estimates T_obj2cam of a referenced object in a query RGB-D frame."""

    name: str

    def estimate(
        self,
        reference: ReferenceRecord,
        query_rgb: np.ndarray,
        query_depth_m: np.ndarray,
        intrinsics: CameraIntrinsics,
        query_mask: np.ndarray,
    ) -> PoseEstimate: ...


def validate_query(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: CameraIntrinsics, mask: np.ndarray) -> None:
    """Typed errors for unusable query input, shared by every estimator: image sizes that do not
    fit the intrinsics, depth with no valid pixel, an empty mask."""
    from sinref_app.errors import InvalidMaskError
    from sinref_app.geometry.camera import check_depth_valid

    intrinsics.check_image(rgb, "query rgb")
    intrinsics.check_image(depth_m, "query depth")
    intrinsics.check_image(mask, "query mask")
    check_depth_valid(np.nan_to_num(np.asarray(depth_m, dtype=np.float64)), "query depth")
    if not np.any(np.asarray(mask) > 0):
        raise InvalidMaskError("query mask is empty (no object pixel)")
