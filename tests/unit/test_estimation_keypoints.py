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


# --- numerics: the matcher's neighbours are those of exact arithmetic, whatever BLAS runs it ---

from fractions import Fraction  # noqa: E402

from sinref_app.estimation import keypoints as kp  # noqa: E402


def _exact_neighbours(A, B, k):
    """k nearest rows of B per row of A in exact rational arithmetic (ties: lower index)."""
    Bf = [[Fraction(float(x)) for x in row] for row in B]
    out = []
    for a in A:
        af = [Fraction(float(x)) for x in a]
        d = [sum((x - y) ** 2 for x, y in zip(af, b)) for b in Bf]
        out.append(sorted(range(len(B)), key=lambda j: (d[j], j))[:k])
    return np.array(out)


def _near_duplicate_case(seed=0, n=12):
    rng = np.random.default_rng(seed)
    desc = rng.random((n, 128)).astype(np.float32)
    pts = rng.random((n, 3))
    ref = Keypoints3D(np.concatenate([pts, pts + 1e-4]), np.concatenate([desc, desc + np.float32(1e-5)]))
    query = Keypoints3D(pts[: n // 2], desc[: n // 2] + 1e-3 * rng.random((n // 2, 128)).astype(np.float32))
    return ref, query


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nearest_neighbours_are_those_of_exact_arithmetic(seed):
    ref, query = _near_duplicate_case(seed)
    idx, d2 = kp.nearest_neighbours(query.descriptors, ref.descriptors, 3)
    assert np.array_equal(idx, _exact_neighbours(query.descriptors, ref.descriptors, 3))
    # the distances themselves: subtract-first float64 is within a few ulps of the exact value
    exact = [[float(sum((Fraction(float(x)) - Fraction(float(y))) ** 2 for x, y in zip(query.descriptors[i], ref.descriptors[j])))
              for j in idx[i]] for i in range(len(idx))]
    assert np.allclose(d2, exact, rtol=1e-12, atol=0)


def _perturbed(approx, seed):
    """An 'other BLAS': the shortlist's distances moved anywhere inside their stated error bound."""
    rng = np.random.default_rng(seed)

    def f(A, B):
        d2, bound = approx(A, B)
        return d2 + bound * rng.uniform(-1, 1, d2.shape), bound
    return f


def _float32_blas(A, B):
    """The old float32 expansion, with the error bound that float32 rounding allows."""
    A, B = np.asarray(A, np.float32), np.asarray(B, np.float32)
    na, nb = (A * A).sum(1), (B * B).sum(1)
    d2 = (na[:, None] + nb[None, :] - np.float32(2) * (A @ B.T)).astype(np.float64)
    eps, n = float(np.finfo(np.float32).eps), A.shape[1] + 2
    return d2, 2.0 * (2.0 * n * eps / (1 - n * eps) + 4 * eps) * (na[:, None] + nb[None, :]).astype(np.float64)


@pytest.mark.parametrize("impl", ["perturbed-0", "perturbed-1", "float32"])
def test_matches_do_not_depend_on_how_the_matrix_product_rounds(monkeypatch, impl):
    """Swap the fast float path for another implementation (rounding anywhere inside the bound,
    or float32 BLAS): the duplicate-descriptor case keeps exactly the matches of exact arithmetic."""
    cases = [_near_duplicate_case(s) for s in range(3)]
    expected = [(match_keypoints(r, q), match_keypoints(r, q, min_separation_m=0.01)) for r, q in cases]
    approx = _float32_blas if impl == "float32" else _perturbed(kp._approx_sq_dists, int(impl[-1]))
    monkeypatch.setattr(kp, "_approx_sq_dists", approx)
    for (r, q), (plain, separated) in zip(cases, expected):
        assert np.array_equal(match_keypoints(r, q), plain)
        assert np.array_equal(match_keypoints(r, q, min_separation_m=0.01), separated)
        # and those are the exact-arithmetic answers: plain is vetoed by every duplicate, separated finds all
        assert len(plain) == 0 and len(separated) == len(q.points)


def test_exact_ties_go_to_the_lower_index():
    B = np.zeros((5, 128), np.float32)
    B[3] = 1.0  # rows 0, 1, 2, 4 are identical
    idx, _ = kp.nearest_neighbours(np.zeros((2, 128), np.float32), B, 3)
    assert idx.tolist() == [[0, 1, 2], [0, 1, 2]]
