"""The dense appearance check: reference pixels lifted into the object frame, paired with the query's."""

import numpy as np
import pytest

from sinref_app.estimation import appearance
from sinref_app.estimation.appearance import blurred_rgb01, check_appearance, reference_texture
from sinref_app.geometry import CameraIntrinsics, make_T, rotvec_to_R

K = CameraIntrinsics(500.0, 500.0, 160.0, 120.0, 320, 240)
HALF = 0.05  # the card is 10 x 10 cm, 0.5 m in front of the camera: 100 x 100 px
T_CARD = make_T(np.eye(3), [0.0, 0.0, 0.5])


def _card_image(textured=True, gain=1.0, offset=0.0):
    """(rgb uint8, depth m, mask) of a printed card facing the camera; the print is a function of
    the card coordinates (x, y) in metres, so any pose the card is not in shows another pattern."""
    v, u = np.mgrid[0:240, 0:320]
    X, Y = (u - K.cx) / K.fx * 0.5, (v - K.cy) / K.fy * 0.5
    mask = (np.abs(X) <= HALF) & (np.abs(Y) <= HALF)
    depth = np.where(mask, 0.5, 0.9)  # a wall behind the card
    rgb = np.full((240, 320, 3), 90.0)
    if textured:
        for c, (phase, period) in enumerate([(0.3, 0.021), (1.7, 0.017), (2.9, 0.026)]):
            pattern = np.sin(2 * np.pi * (X + 0.7 * Y) / period + phase) + 0.6 * np.cos(2 * np.pi * (X - 1.9 * Y) / 0.031 + c)
            rgb[..., c] = 128 + 50 * pattern
    rgb = np.where(mask[..., None], gain * rgb + offset, 40.0)
    return np.clip(rgb, 0, 255).astype(np.uint8), depth, mask


def _check(T, ref_img, query_img):
    rgb_r, depth_r, mask_r = ref_img
    rgb_q, depth_q, mask_q = query_img
    texture = reference_texture(rgb_r, depth_r, mask_r, K, T_CARD)
    return check_appearance(T, texture, blurred_rgb01(rgb_q), depth_q, mask_q, K, tau=0.01)


def test_reference_pixels_are_lifted_into_the_object_frame():
    rgb, depth, mask = _card_image()
    texture = reference_texture(rgb, depth, mask, K, T_CARD)
    # every other pixel of the eroded 100 x 100 px card (about 2,400), at most MAX_PIXELS of them
    side = 101 - 2 * appearance.ERODE_PX
    assert (side / appearance.STRIDE) ** 2 > appearance.MAX_PIXELS
    assert len(texture.points_obj) == appearance.MAX_PIXELS
    # spread over the whole card, not its first rows
    extent = np.ptp(texture.points_obj[:, :2], axis=0)
    assert np.all(extent > 2 * HALF * 0.9), extent
    np.testing.assert_allclose(texture.points_obj[:, 2], 0.0, atol=1e-9)  # the card plane, z = 0 in the object frame
    assert np.all(np.abs(texture.points_obj[:, :2]) <= HALF)
    assert texture.colors.min() >= 0.0 and texture.colors.max() <= 1.0


def test_the_true_pose_correlates_even_under_other_lighting():
    ref = _card_image()
    same = _check(T_CARD, ref, ref)
    assert same.checked and same.ncc > 0.98 and same.factor == 1.0
    assert same.share > 0.9
    # exposure and white balance change the colours, not the pattern
    dimmer = _check(T_CARD, ref, _card_image(gain=0.6, offset=30.0))
    assert dimmer.checked and dimmer.ncc > 0.95 and dimmer.factor == 1.0


@pytest.mark.parametrize("rotvec", [[0.0, 0.0, np.pi], [0.0, 0.0, np.pi / 2], [np.pi, 0.0, 0.0]])
def test_a_pose_that_shows_another_part_of_the_print_is_penalised(rotvec):
    """Same card, same place, turned in its plane or flipped over: geometry cannot tell, the print can."""
    ref = _card_image()
    T = T_CARD @ make_T(rotvec_to_R(rotvec), np.zeros(3))
    wrong = _check(T, ref, ref)
    assert wrong.checked
    assert wrong.ncc < 0.2
    assert wrong.factor < 0.75
    assert appearance.FLOOR <= wrong.factor


def test_a_small_misalignment_keeps_most_of_the_correlation():
    ref = _card_image()
    off = _check(T_CARD @ make_T(np.eye(3), [0.002, 0.0, 0.0]), ref, ref)  # 2 mm = 2 px
    assert off.checked and off.ncc > appearance.FULL_NCC


def test_uniform_surfaces_and_unseen_poses_are_not_checked():
    plain = _card_image(textured=False)
    assert not _check(T_CARD @ make_T(rotvec_to_R([0.0, 0.0, np.pi]), np.zeros(3)), plain, plain).checked
    ref = _card_image()
    behind = _check(T_CARD @ make_T(np.eye(3), [0.0, 0.0, 0.2]), ref, ref)  # 20 cm behind the measured surface
    assert not behind.checked and behind.pixels == 0 and behind.factor == 1.0
    outside = _check(make_T(np.eye(3), [0.0, 0.0, -0.5]), ref, ref)  # behind the camera
    assert not outside.checked and outside.factor == 1.0


def test_blurring_only_around_the_mask_gives_the_same_pixels_inside_it():
    rgb, _, mask = _card_image()
    full, cropped = blurred_rgb01(rgb), blurred_rgb01(rgb, mask)
    np.testing.assert_allclose(cropped[mask], full[mask], atol=1e-6)
    assert np.all(cropped[0, 0] == 0.0)  # far from the card: not computed


def test_shading_that_differs_between_the_views_per_face_does_not_hide_the_print():
    """Two faces of a box: lit bright / dark in the reference and dark / bright in the query. A
    plain correlation of all pairs is dominated by that shading and comes out negative; normalised
    per facet (surface orientation) the print still correlates."""
    from sinref_app.estimation.appearance import _facet_ncc

    rng = np.random.default_rng(3)
    print_ = rng.uniform(0.0, 0.2, size=(400, 3))
    facet = np.repeat([0, 1], 200)
    ref = print_ + np.where(facet == 0, 0.7, 0.1)[:, None]
    query = 0.8 * print_ + np.where(facet == 0, 0.05, 0.6)[:, None]
    plain = np.mean([np.corrcoef(ref[:, c], query[:, c])[0, 1] for c in range(3)])
    assert plain < -0.5
    ncc, texture = _facet_ncc(ref, query, facet)
    assert ncc > 0.99
    assert texture > appearance.MIN_TEXTURE
    # a uniformly coloured object has no texture within its faces: nothing to check
    _, flat = _facet_ncc(np.where(facet == 0, 0.7, 0.1)[:, None] * np.ones((1, 3)), query, facet)
    assert flat < appearance.MIN_TEXTURE


def test_reference_pixels_are_sorted_into_facets_by_their_normal():
    rgb, depth, mask = _card_image()
    texture = reference_texture(rgb, depth, mask, K, T_CARD)
    # the card faces the camera: normal -z in the camera frame = -z in the object frame
    assert np.all(appearance.FACET_DIRECTIONS[texture.facet] @ np.array([0.0, 0.0, -1.0]) > 0.99)


def test_agreement_counts_the_correlation_as_colour_agreement_only_when_checked():
    from sinref_app.estimation.appearance import AppearanceCheck

    assert AppearanceCheck(appearance.AGREEMENT_NCC, 500, 0.5, True).agreement == 1.0
    assert AppearanceCheck(0.5 * appearance.AGREEMENT_NCC, 500, 0.5, True).agreement == pytest.approx(0.5)
    assert AppearanceCheck(-0.3, 500, 0.5, True).agreement == 0.0
    assert AppearanceCheck(0.9, 20, 0.01, False).agreement == 0.0  # too few pixels: no credit either
    ref = _card_image()
    dimmer = _check(T_CARD, ref, _card_image(gain=0.6, offset=30.0))
    assert dimmer.agreement == 1.0
