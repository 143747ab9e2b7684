"""The 180-degree twins the geometric estimator tries in its second round."""

import itertools

import numpy as np
import pytest

from sinref_app.estimation.geometric import GeometricConfig, box_flips
from sinref_app.geometry import apply_T


def testbox_flips_map_the_annotated_box_onto_itself():
    center, half = np.array([0.01, -0.02, 0.03]), np.array([0.05, 0.03, 0.02])
    corners = np.array([center + half * s for s in itertools.product((-1, 1), repeat=3)])
    flips = box_flips(center)
    assert len(flips) == 3
    for F in flips:
        moved = apply_T(F, corners)
        # every corner lands on a corner: same footprint and extent, another face up or in front
        d = np.linalg.norm(moved[:, None] - corners[None], axis=2)
        assert np.all(d.min(axis=1) < 1e-12)
        np.testing.assert_allclose(apply_T(F, center[None])[0], center, atol=1e-12)
        assert not np.allclose(F[:3, :3], np.eye(3))


def test_flip_axes_must_be_known():
    with pytest.raises(ValueError, match="flip_axes"):
        GeometricConfig(flip_axes="diagonal")
