"""Where a BOP query's mask comes from: ``gt`` (BOP ``mask_visib``), ``auto`` (proposals +
identification, no ground truth) or ``cnos:FILE`` (a CNOS-style detection JSON).

A mask source is called per target and returns ``(mask, reason)``: the bool (H, W) mask, or
None and the reason the object has no mask in that frame ("not in view ...").
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from sinref_app.errors import DatasetError
from sinref_app.io.reference import ReferenceRecord

MASK_SOURCES = ("gt", "auto", "cnos:FILE")


@dataclass
class AutoMasks:
    """Masks from :func:`sinref_app.perception.find.find_objects` (identification only), run once
    per frame against every onboarded object; ``frame_times`` seconds per frame (proposals +
    identification), ``last`` the last frame's :class:`FindResult`."""

    references: Mapping[int, ReferenceRecord]
    frame_times: list[float] = field(default_factory=list)
    _frame: tuple | None = None
    last: object = None

    def __call__(self, scene, im_id: int, obj_id: int, rgb, depth, K, gt_mask) -> tuple[np.ndarray | None, str]:
        from sinref_app.perception.find import find_objects

        key = (scene.scene_id, im_id)
        if self._frame is None or self._frame[0] != key:
            named = {str(o): r for o, r in self.references.items()}
            t0 = time.perf_counter()
            res = find_objects(named, rgb, depth, K, None)
            self.frame_times.append(time.perf_counter() - t0)
            self.last = res
            self._frame = (key, res.by_name())
        found = self._frame[1].get(str(obj_id))
        if found is None or found.mask is None:
            return None, found.reason if found is not None else "not in view"
        return found.mask, ""


@dataclass
class CnosMasks:
    """Masks from a CNOS-style detection file (the highest-scoring detection of the object)."""

    path: str

    def __post_init__(self) -> None:
        from sinref_app.perception.external import read_cnos_detections

        self.detections = read_cnos_detections(self.path)

    def __call__(self, scene, im_id: int, obj_id: int, rgb, depth, K, gt_mask) -> tuple[np.ndarray | None, str]:
        from sinref_app.perception.external import best_detection_mask

        m = best_detection_mask(self.detections, scene.scene_id, im_id, obj_id, np.asarray(depth).shape)
        return (m, "") if m is not None else (None, "not in view (no detection in the CNOS file)")


def gt_masks(scene, im_id, obj_id, rgb, depth, K, gt_mask) -> tuple[np.ndarray, str]:
    """BOP ``mask_visib`` (the benchmark protocol's masks)."""
    return gt_mask, ""


def make_mask_source(spec: str, references: Mapping[int, ReferenceRecord]):
    """The mask source named by ``spec`` (one of :data:`MASK_SOURCES`); unknown names are a DatasetError."""
    if spec == "gt":
        return gt_masks
    if spec == "auto":
        return AutoMasks(references)
    if spec.startswith("cnos:") and len(spec) > 5:
        return CnosMasks(spec[5:])
    raise DatasetError(f"unknown mask source {spec!r}; use one of {', '.join(MASK_SOURCES)}")
