"""Overlay labels are readable (dark box behind coloured text) and stay inside the image (issue 37)."""

from __future__ import annotations

import numpy as np

from sinref_app.ui.overlays import ACCEPTED, LABEL_BG, _label, label_box


def test_a_label_at_the_right_edge_is_moved_inside_and_has_a_dark_box():
    img = np.zeros((120, 200, 3), np.uint8)
    img[:] = (40, 200, 80)  # the green table
    text = "003_cracker_box 0.93"
    _label(img, text, (190, 8), ACCEPTED)
    x0, y0, x1, y1 = label_box(img.shape, text, (190, 8), 0.4)
    assert 0 <= x0 and x1 <= 200 and 0 <= y0 and y1 <= 120
    changed = np.any(img != (40, 200, 80), axis=2)
    cols = np.flatnonzero(changed.any(axis=0))
    assert cols.max() < 200 and cols.max() - cols.min() + 1 == x1 - x0  # the whole label, not cut
    region = img[y0:y1, x0:x1].reshape(-1, 3)
    assert (region == LABEL_BG).all(axis=1).mean() > 0.5  # mostly the dark box ...
    assert (np.abs(region.astype(int) - ACCEPTED).sum(axis=1) < 60).any()  # ... with the green text on it
