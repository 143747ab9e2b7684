"""Differentiable weighted SVD (weighted Procrustes / Kabsch) and the affinity -> pose solve, in torch.

Convention: ``weighted_svd(src, dst, w)`` returns ``(R, t)`` minimising
``sum_i w_i |R src_i + t - dst_i|^2`` over proper rotations (det +1); batched over a leading
dimension. The gradient goes through ``torch.linalg.svd`` (well defined while the singular values
of the weighted cross-covariance are distinct, i.e. for non-degenerate point sets).
"""

from __future__ import annotations

import torch


def weighted_svd(src: torch.Tensor, dst: torch.Tensor, w: torch.Tensor, eps: float = 1e-8) -> tuple[torch.Tensor, torch.Tensor]:
    """src, dst (B, N, 3), w (B, N) >= 0 -> R (B, 3, 3), t (B, 3) with dst ~ R src + t."""
    w = w / (w.sum(dim=1, keepdim=True) + eps)
    cs = (w.unsqueeze(-1) * src).sum(1, keepdim=True)  # (B, 1, 3)
    cd = (w.unsqueeze(-1) * dst).sum(1, keepdim=True)
    H = (src - cs).transpose(1, 2) @ ((dst - cd) * w.unsqueeze(-1))  # (B, 3, 3)
    U, _, Vh = torch.linalg.svd(H)
    V = Vh.transpose(1, 2)
    d = torch.sign(torch.det(V @ U.transpose(1, 2)))
    d = torch.where(d == 0, torch.ones_like(d), d)
    Dm = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], dim=-1))
    R = V @ Dm @ U.transpose(1, 2)
    t = cd.squeeze(1) - (R @ cs.transpose(1, 2)).squeeze(-1)
    return R, t


def dual_softmax(S: torch.Tensor) -> torch.Tensor:
    """Affinity (B, N1+1, N2+1) with background row/column 0 -> matching probabilities."""
    return torch.softmax(S, dim=2) * torch.softmax(S, dim=1)


def soft_correspondences(S: torch.Tensor, ref_pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Soft targets for every query point, as the published code (model-notes §1.5).

    Returns ``targets`` (B, N1, 3) = row-normalised probabilities times the reference points,
    ``weights`` (B, N1) = row sums of the foreground block (0 where the query point's best match
    is the background, and reference columns whose best match is the background are dropped),
    and ``fg`` (B, N1) bool.
    """
    A = dual_softmax(S)
    lab1 = S.argmax(dim=2)[:, 1:]  # (B, N1) best column per query row (0 = bg)
    lab2 = S.argmax(dim=1)[:, 1:]  # (B, N2) best row per reference column
    Af = A[:, 1:, 1:] * (lab1 > 0).unsqueeze(-1).to(A.dtype) * (lab2 > 0).unsqueeze(1).to(A.dtype)
    rs = Af.sum(-1)  # (B, N1)
    targets = (Af / (rs.unsqueeze(-1) + 1e-8)) @ ref_pts
    return targets, rs, lab1 > 0


def ungated_correspondences(S: torch.Tensor, ref_pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Targets and weights from the dual-softmax foreground block without the argmax background
    masks (every row keeps its foreground mass as weight); used by the training pose term and as
    the estimator's fallback when the masks leave too few correspondences."""
    A = dual_softmax(S)[:, 1:, 1:]
    w = A.sum(-1)
    return (A / (w.unsqueeze(-1) + 1e-12)) @ ref_pts, w


def soft_foreground(S: torch.Tensor) -> torch.Tensor:
    """(B,) mean probability that a query point is *not* background (row softmax)."""
    return 1.0 - torch.softmax(S, dim=2)[:, 1:, 0].mean(dim=1)


def solve_pose(S: torch.Tensor, query_pts: torch.Tensor, ref_pts: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose mapping reference (object frame) onto query points: query ~ R ref + t."""
    targets, w, _ = soft_correspondences(S, ref_pts)
    return weighted_svd(targets, query_pts, w + 1e-12)
