"""Mask agreement: intersection over union of two boolean masks of the same image."""

from __future__ import annotations

import numpy as np


def mask_iou(a, b) -> float:
    """IoU of two masks (any truthy values); 0.0 when either is None or both are empty."""
    if a is None or b is None:
        return 0.0
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    u = (a | b).sum()
    return float((a & b).sum() / u) if u else 0.0


__all__ = ["mask_iou"]
