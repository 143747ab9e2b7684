"""Selective scan (chunked parallel vs naive sequential), Morton ordering, SS2D cross-scan."""

from __future__ import annotations

import pytest
import torch

from sinref_app.model.point_ssm import PointSSM, knn_indices, morton_order
from sinref_app.model.rgb_ssm import SS2D
from sinref_app.model.ssm import MambaBlock, selective_scan, selective_scan_ref


def _inputs(Bt, L, D, N, dtype, batched_A=False, seed=0):
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(Bt, L, D, generator=g, dtype=dtype)
    delta = torch.rand(Bt, L, D, generator=g, dtype=dtype) * 1.5
    A = -torch.rand(*((Bt,) if batched_A else ()), D, N, generator=g, dtype=dtype) * 4 - 0.05
    B = torch.randn(Bt, L, N, generator=g, dtype=dtype)
    C = torch.randn(Bt, L, N, generator=g, dtype=dtype)
    Ds = torch.randn(D, generator=g, dtype=dtype)
    return u, delta, A, B, C, Ds


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("L", [1, 5, 8, 9, 64, 131])
@pytest.mark.parametrize("chunk", [1, 4, 8])
def test_chunked_scan_matches_sequential_reference(dtype, L, chunk):
    args = _inputs(2, L, 6, 3, dtype)
    y_ref = selective_scan_ref(*args)
    y = selective_scan(*args, chunk=chunk)
    tol = 1e-4 if dtype == torch.float32 else 1e-10
    torch.testing.assert_close(y, y_ref, atol=tol, rtol=tol)


def test_scan_with_per_batch_A_and_gradients_match():
    u, delta, A, B, C, Ds = _inputs(3, 37, 4, 2, torch.float64, batched_A=True)
    for t in (u, delta, A, B, C):
        t.requires_grad_(True)
    y1 = selective_scan_ref(u, delta, A, B, C, Ds)
    g1 = torch.autograd.grad(y1.square().sum(), (u, delta, A, B, C))
    y2 = selective_scan(u, delta, A, B, C, Ds, chunk=8)
    g2 = torch.autograd.grad(y2.square().sum(), (u, delta, A, B, C))
    torch.testing.assert_close(y2, y1)
    for a, b in zip(g1, g2):
        torch.testing.assert_close(a, b, atol=1e-9, rtol=1e-7)


def test_scan_is_causal():
    u, delta, A, B, C, Ds = _inputs(1, 20, 4, 2, torch.float64)
    y = selective_scan(u, delta, A, B, C, Ds)
    u2 = u.clone()
    u2[:, 12:] += 5.0  # change the future only
    y2 = selective_scan(u2, delta, A, B, C, Ds)
    torch.testing.assert_close(y[:, :12], y2[:, :12])
    assert not torch.allclose(y[:, 12:], y2[:, 12:])


def test_mamba_block_shapes_and_reverse_direction():
    torch.manual_seed(0)
    fwd = MambaBlock(16, 4, 2, 4).double()
    x = torch.randn(2, 30, 16, dtype=torch.float64)
    assert fwd(x).shape == (2, 30, 16)
    rev = MambaBlock(16, 4, 2, 4, reverse=True).double()
    rev.load_state_dict(fwd.state_dict())
    # scanning backwards = scanning the flipped sequence forwards
    torch.testing.assert_close(rev(x), fwd(x.flip(1)).flip(1))


def test_morton_order_is_a_deterministic_permutation_that_groups_space():
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(2, 500, 3, generator=g)
    o1 = morton_order(pts)
    o2 = morton_order(pts.clone())
    assert torch.equal(o1, o2)
    for b in range(2):
        assert torch.equal(torch.sort(o1[b]).values, torch.arange(500))
    # consecutive tokens in Morton order are much closer than in random order
    s = torch.gather(pts, 1, o1.unsqueeze(-1).expand(-1, -1, 3))
    step_morton = (s[:, 1:] - s[:, :-1]).norm(dim=-1).mean()
    step_random = (pts[:, 1:] - pts[:, :-1]).norm(dim=-1).mean()
    assert step_morton < 0.5 * step_random


def test_knn_has_k_distinct_neighbours_self_first():
    pts = torch.rand(1, 50, 3, generator=torch.Generator().manual_seed(2))
    idx = knn_indices(pts, 8)
    assert idx.shape == (1, 50, 8)
    assert torch.equal(idx[0, :, 0], torch.arange(50))
    assert all(len(set(r.tolist())) == 8 for r in idx[0])


def test_point_ssm_tokens_see_their_neighbourhood():
    """Group size > 1: two points with the same coordinates but different surroundings differ
    (the published group-size-1 tokens would not), and the output keeps the input order."""
    torch.manual_seed(0)
    net = PointSSM(16, 1, 8, 4, 2, 4).eval()
    g = torch.Generator().manual_seed(3)
    pts = torch.rand(1, 64, 3, generator=g)
    perm = torch.randperm(64, generator=g)
    with torch.no_grad():
        f = net(pts)
        f_perm = net(pts[:, perm])
        assert f.shape == (1, 64, 16)
        torch.testing.assert_close(f_perm, f[:, perm], atol=1e-5, rtol=1e-5)  # order-equivariant
        f_tok = net.embed(pts)
        pts2 = pts.clone()
        pts2[0, 1:] = pts2[0, 1:] * 0.5 + 0.25  # move every point but 0
        f_tok2 = net.embed(pts2)
    # point 0 is kept but its neighbourhood changed: its token must change beyond the position term
    assert (f_tok[0, 0] - f_tok2[0, 0]).abs().max() > 1e-3


def test_cross_scan_and_merge_invert_each_other():
    x = torch.randn(2, 5, 3, 4)  # (B, D, H, W)
    xs = SS2D.cross_scan(x)  # (B, 4, L, D)
    assert xs.shape == (2, 4, 12, 5)
    merged = SS2D.cross_merge(xs, 3, 4)  # each direction holds the same values -> 4x
    torch.testing.assert_close(merged, 4 * x.permute(0, 2, 3, 1))
    # direction 1 is column-major: its second element is pixel (row 1, col 0)
    torch.testing.assert_close(xs[:, 1, 1], x[:, :, 1, 0])


def test_ss2d_shape():
    torch.manual_seed(0)
    m = SS2D(8, d_state=1)
    assert m(torch.randn(2, 6, 5, 8)).shape == (2, 6, 5, 8)
