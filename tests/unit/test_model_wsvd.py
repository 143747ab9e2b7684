"""Differentiable weighted SVD: float64 gradcheck, exact recovery, affinity -> correspondences."""

from __future__ import annotations

import numpy as np
import torch

from sinref_app.geometry.registration import weighted_procrustes
from sinref_app.geometry.transforms import random_rotation
from sinref_app.model.wsvd import dual_softmax, soft_correspondences, solve_pose, weighted_svd


def _problem(n=12, seed=0, noise=0.0):
    rng = np.random.default_rng(seed)
    R = random_rotation(rng)
    t = rng.normal(size=3)
    src = rng.normal(size=(n, 3)) * np.array([1.0, 0.6, 0.3])
    dst = src @ R.T + t + rng.normal(size=(n, 3)) * noise
    w = rng.uniform(0.2, 1.0, n)
    return R, t, src, dst, w


def test_weighted_svd_recovers_pose_batched():
    Rs, ts, S, D, W = [], [], [], [], []
    for s in range(3):
        R, t, src, dst, w = _problem(seed=s)
        Rs.append(R); ts.append(t); S.append(src); D.append(dst); W.append(w)
    R_est, t_est = weighted_svd(torch.tensor(np.stack(S)), torch.tensor(np.stack(D)), torch.tensor(np.stack(W)))
    np.testing.assert_allclose(R_est.numpy(), np.stack(Rs), atol=1e-9)
    np.testing.assert_allclose(t_est.numpy(), np.stack(ts), atol=1e-9)
    assert np.allclose(np.linalg.det(R_est.numpy()), 1.0)


def test_weighted_svd_matches_numpy_core_with_noise():
    R, t, src, dst, w = _problem(seed=5, noise=0.05)
    R_est, t_est = weighted_svd(torch.tensor(src)[None], torch.tensor(dst)[None], torch.tensor(w)[None])
    T = weighted_procrustes(src, dst, w)
    np.testing.assert_allclose(R_est[0].numpy(), T[:3, :3], atol=1e-9)
    np.testing.assert_allclose(t_est[0].numpy(), T[:3, 3], atol=1e-9)


def test_weighted_svd_gradcheck_float64():
    _, _, src, dst, w = _problem(n=8, seed=2, noise=0.1)
    args = (torch.tensor(src, requires_grad=True), torch.tensor(dst, requires_grad=True), torch.tensor(w, requires_grad=True))

    def f(s, d, ww):
        R, t = weighted_svd(s[None], d[None], ww[None])
        return torch.cat([R.reshape(-1), t.reshape(-1)])

    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-5)


def test_reflection_is_fixed():
    rng = np.random.default_rng(3)
    src = rng.normal(size=(10, 3))
    dst = src * np.array([1, 1, -1])  # a mirror: the best proper rotation has det +1
    R, _ = weighted_svd(torch.tensor(src)[None], torch.tensor(dst)[None], torch.ones(1, 10, dtype=torch.float64))
    assert abs(float(torch.det(R[0])) - 1.0) < 1e-9


def test_soft_correspondences_from_a_peaked_affinity_give_the_pose():
    R, t, src, dst, _ = _problem(n=20, seed=4)
    n = len(src)
    S = torch.full((1, n + 1, n + 1), -30.0, dtype=torch.float64)
    S[0, 1:, 1:] += torch.eye(n, dtype=torch.float64) * 60  # query i <-> reference i
    S[0, 1, 0] = 100.0  # query point 0 prefers the background
    targets, w, fg = soft_correspondences(S, torch.tensor(src)[None])
    assert targets.shape == (1, n, 3) and w.shape == (1, n)
    assert not bool(fg[0, 0]) and float(w[0, 0]) == 0.0 and bool(fg[0, 1:].all())
    np.testing.assert_allclose(targets[0, 1:].numpy(), src[1:], atol=1e-6)
    R_est, t_est = solve_pose(S, torch.tensor(dst)[None], torch.tensor(src)[None])
    np.testing.assert_allclose(R_est[0].numpy(), R, atol=1e-6)
    A = dual_softmax(S)
    assert float(A.max()) <= 1.0 and float(A.min()) >= 0.0
