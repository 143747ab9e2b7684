"""Correspondence labels, the background class weight and the diagnostics on hand-built cases."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from sinref_app.model.config import get_config
from sinref_app.model.data import held_out_scene
from sinref_app.model.diagnose import correspondence_stats, pool
from sinref_app.model.loss import correspondence_labels, correspondence_loss, training_forward
from sinref_app.model.network import SinRefNet

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _rot_z(deg: float) -> torch.Tensor:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _case():
    """Reference points in the object frame; the query = three of them seen through a known pose
    (rotation 90 deg about z, translation (1, 2, 3)) plus one point far from the object."""
    r = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0], [0, 0.5, 0], [0, 0, 0.5]]])
    R, t = _rot_z(90.0)[None], torch.tensor([[1.0, 2.0, 3.0]])
    g = torch.tensor([[[0.1, 0, 0], [0.5, 0.0, 0.2], [0, 0.45, 0], [3.0, 3.0, 3.0]]])  # object frame
    q = g @ R.transpose(1, 2) + t.unsqueeze(1)  # camera frame: q = R g + t
    return q, r, R, t


def test_labels_against_a_hand_computed_case():
    q, r, R, t = _case()
    lab1, lab2 = correspondence_labels(q, r, R, t, 0.15)
    # query 0 (0.1, 0, 0): nearest reference 0 at 0.1 <= 0.15 -> label 1
    # query 1 (0.5, 0, 0.2): nearest reference 1 at 0.2 > 0.15 -> background
    # query 2 (0, 0.45, 0): reference 2 at 0.05 -> label 3; query 3 far away -> background
    assert lab1.tolist() == [[1, 0, 3, 0]]
    # reference 0 <- query 0 (0.1); reference 1 <- query 1 at 0.2 -> bg; reference 2 <- query 2; reference 3: none
    assert lab2.tolist() == [[1, 0, 3, 0]]
    lab1_wide, _ = correspondence_labels(q, r, R, t, 0.25)
    assert lab1_wide.tolist() == [[1, 2, 3, 0]]  # the threshold decides query 1


def _affinity_from_labels(lab1: torch.Tensor, n2: int, logit: float = 30.0) -> torch.Tensor:
    B, n1 = lab1.shape
    S = torch.zeros(B, n1 + 1, n2 + 1)
    S[0, torch.arange(1, n1 + 1), lab1[0]] = logit
    return S


def test_a_perfect_affinity_scores_one_and_all_background_scores_the_baseline():
    q, r, R, t = _case()
    lab1, _ = correspondence_labels(q, r, R, t, 0.15)
    perfect = pool([correspondence_stats(_affinity_from_labels(lab1, 4), q, r, R, t, 0.15)])
    assert perfect["acc"] == 1.0 and perfect["hit_acc"] == 1.0 and perfect["fg_acc"] == 1.0
    assert perfect["baseline"] == 0.5 and perfect["fg_frac"] == 0.5
    assert perfect["soft_err"] == pytest.approx(0.075, abs=1e-4)  # (0.1 + 0.05) / 2: the labels' own offsets
    all_bg = pool([correspondence_stats(_affinity_from_labels(torch.zeros_like(lab1), 4), q, r, R, t, 0.15)])
    assert all_bg["acc"] == all_bg["baseline"] == 0.5
    assert all_bg["fg_acc"] == 0.0 and all_bg["fg_called_bg"] == 1.0 and all_bg["bg_recall"] == 1.0


def test_a_near_miss_is_a_hit_but_not_the_exact_label():
    """Query 0's argmax on reference 1 (0.4 away): wrong; within a wider threshold: a hit, not exact."""
    q, r, R, t = _case()
    lab1, _ = correspondence_labels(q, r, R, t, 0.45)
    wrong = lab1.clone()
    wrong[0, 0] = 2  # reference 1 at distance 0.4 from query 0's true position
    m = pool([correspondence_stats(_affinity_from_labels(wrong, 4), q, r, R, t, 0.45)])
    assert m["acc"] < 1.0 and m["hit_acc"] == 1.0 and m["fg_hit"] == 1.0


def test_background_weight_one_is_the_published_loss_and_lower_favours_foreground():
    q, r, R, t = _case()
    lab1, lab2 = correspondence_labels(q, r, R, t, 0.15)
    S = torch.randn(1, 5, 5, generator=torch.Generator().manual_seed(0))
    published = 0.5 * (F.cross_entropy(S[:, 1:, :].transpose(1, 2), lab1) + F.cross_entropy(S[:, :, 1:], lab2))
    assert float(correspondence_loss(S, lab1, lab2)) == pytest.approx(float(published), rel=1e-6)
    assert float(correspondence_loss(S, lab1, lab2, 1.0)) == pytest.approx(float(published), rel=1e-6)
    # an affinity that calls every point background: cheap with the published weights, dearer when the
    # background class counts less (the foreground rows dominate the weighted mean)
    S_bg = torch.zeros(1, 5, 5)
    S_bg[:, :, 0] = S_bg[:, 0, :] = 5.0
    assert float(correspondence_loss(S_bg, lab1, lab2, 0.1)) > float(correspondence_loss(S_bg, lab1, lab2, 1.0))


def test_held_out_scenes():
    assert [s for s in range(25) if held_out_scene(s, 10)] == [9, 19]
    assert not any(held_out_scene(s, 0) for s in range(25))


def test_training_steps_with_a_background_weight_lower_the_loss():
    """A training step with the weighted loss lowers it (synthetic pair: the reference is the query
    seen from the object frame, the tiny network)."""
    torch.manual_seed(0)
    cfg = dataclasses.replace(get_config("tiny"), train_iterations=2)
    net = SinRefNet(cfg)
    rng = np.random.default_rng(0)
    B, N, M = 2, cfg.n_points, cfg.n_sparse
    r = torch.from_numpy(rng.uniform(-0.6, 0.6, (B, N, 3))).float()
    R = torch.stack([_rot_z(30.0), _rot_z(-50.0)])
    t = torch.tensor([[0.1, -0.2, 3.0], [0.0, 0.1, 2.5]])
    q = r[:, torch.randperm(N)] @ R.transpose(1, 2) + t.unsqueeze(1)
    q[:, : N // 3] += 2.0  # a third of the query points have no counterpart: background labels
    batch = {"q_pts": q, "r_pts": r, "R_gt": R, "t_gt": t,
             "q_img": torch.from_numpy(rng.normal(size=(B, 3, cfg.crop, cfg.crop))).float(),
             "r_img": torch.from_numpy(rng.normal(size=(B, 3, cfg.crop, cfg.crop))).float(),
             "q_uv": torch.from_numpy(rng.uniform(-1, 1, (B, N, 2))).float(),
             "r_uv": torch.from_numpy(rng.uniform(-1, 1, (B, N, 2))).float(),
             "q_sidx": torch.stack([torch.randperm(N)[:M] for _ in range(B)]),
             "r_sidx": torch.stack([torch.randperm(N)[:M] for _ in range(B)])}
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(10):
        loss, m = training_forward(net, batch, gen=torch.Generator().manual_seed(0), bg_weight=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.isfinite(losses).all() and 0.2 < m["fg_frac"] < 0.9
    assert 0.0 <= m["acc_1"] <= m["hit_1"] <= 1.0  # an exact label is also a hit
    assert losses[-1] < 0.85 * losses[0], losses


def test_coarse_point_scale_zero_makes_the_coarse_affinity_rotation_invariant():
    """With the Point-SSM term off in the coarse stage, the coarse affinity depends only on the images
    and the rigid-invariant structure embedding: rotating the query cloud leaves it unchanged (with the
    published weight 1 it changes)."""
    torch.manual_seed(0)
    rng = np.random.default_rng(1)
    base = get_config("tiny")
    N, M = base.n_points, base.n_sparse
    q = torch.from_numpy(rng.uniform(-0.5, 0.5, (1, N, 3))).float() + torch.tensor([0.0, 0.0, 3.0])
    r = torch.from_numpy(rng.uniform(-0.5, 0.5, (1, N, 3))).float()
    img = torch.from_numpy(rng.normal(size=(1, 3, base.crop, base.crop))).float()
    uv = torch.from_numpy(rng.uniform(-1, 1, (1, N, 2))).float()
    sidx = torch.arange(M)[None]
    Rq = _rot_z(70.0) @ torch.tensor([[1.0, 0, 0], [0, 0.6, -0.8], [0, 0.8, 0.6]])

    def coarse(net, pts):
        ps = net.point_scale(0)
        f = net.encode_image(img, uv)
        geo_q, idx_q = net.encode_geometry(pts, sidx)
        geo_r, idx_r = net.encode_geometry(r, sidx)
        d_q = net.dense_features(pts - pts.mean(1, keepdim=True), f, ps)
        return net.match(0, d_q, idx_q, geo_q, net.dense_features(r, f, ps), idx_r, geo_r)[-1]

    with torch.no_grad():
        for scale, invariant in ((0.0, True), (1.0, False)):
            net = SinRefNet(dataclasses.replace(base, coarse_point_scale=scale)).eval()
            assert net.point_scale(0) == scale and net.point_scale(1) == 1.0
            diff = float((coarse(net, q) - coarse(net, q @ Rq.T)).abs().max())
            assert (diff < 1e-3) == invariant, (scale, diff)
