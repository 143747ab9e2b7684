"""SIFT keypoints with simulated affine views (ASIFT) and the ratio-test matcher."""

import numpy as np
import pytest

from sinref_app.estimation.keypoints import ASIFT_VIEWS, Keypoints3D, _affine_view, match_keypoints


@pytest.mark.parametrize("tilt, angle", ASIFT_VIEWS)
def test_affine_view_maps_its_pixels_back_to_the_original_image(tilt, angle):
    gray = np.zeros((120, 200), np.uint8)
    gray[30, 150] = 255  # one bright pixel: find it in the view and map it back
    img, msk, A_inv = _affine_view(gray, np.full_like(gray, 255), tilt, angle)
    assert img.shape == msk.shape
    y, x = np.unravel_index(np.argmax(img), img.shape)
    back = A_inv @ [x, y, 1.0]
    assert np.allclose(back, [150, 30], atol=1.5), back
    # the view is squeezed: its area is about the original's / tilt (the mask covers the image)
    assert np.count_nonzero(msk) == pytest.approx(gray.size / tilt, rel=0.1)


def test_ratio_test_ignores_duplicate_descriptors_of_the_same_point():
    rng = np.random.default_rng(0)
    desc = rng.random((20, 128)).astype(np.float32)
    pts = rng.random((20, 3))
    # every reference point twice (as from two simulated views), descriptors almost equal
    ref = Keypoints3D(np.concatenate([pts, pts + 1e-4]), np.concatenate([desc, desc + 1e-5]))
    query = Keypoints3D(pts[:10], desc[:10] + 1e-3 * rng.random((10, 128)).astype(np.float32))
    plain = match_keypoints(ref, query)
    separated = match_keypoints(ref, query, min_separation_m=0.01)
    assert len(plain) == 0  # the duplicate is the second-best neighbour: the plain ratio test rejects all
    assert len(separated) == 10
    assert np.all(separated[:, 0] % 20 == separated[:, 1])  # each query point found its own reference point
