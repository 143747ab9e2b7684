"""Point SSM: KNN point tokens + stacked Mamba blocks over a deterministic point order.

Every dense point is a token (the paper's per-point scan). Its token embedding is a mini-PointNet
over the offsets of its ``K`` nearest neighbours (shared MLP + max-pool), so a token describes
local shape; the published code's group size 1 makes that neighbourhood all zeros and every
token equal (model-notes §1.3), which we do not copy. A position embedding (MLP of the
coordinates) is added, as in PointMamba.

Point ordering (deterministic, documented): tokens are sorted by the **Morton (z-order) code**
of their coordinates quantised on a ``2**bits`` grid spanning the cloud's axis-aligned bounding
box, in the frame the cloud is given in (the focalised frame, so the query's order approaches
the reference's as the pose estimate improves). Ties keep the input order (stable sort). The
Mamba layers scan in that order (alternate layers scan it backwards when ``alternate``), and the
output is returned in the input order.

Input points are (B, N, 3) in radius units; output features (B, N, C).
"""

from __future__ import annotations

import torch
from torch import nn

from sinref_app.model.ssm import MambaBlock


def morton_order(points: torch.Tensor, bits: int = 10) -> torch.Tensor:
    """(B, N, 3) -> (B, N) int64 permutation sorting each cloud by Morton code (stable)."""
    lo = points.amin(dim=1, keepdim=True)
    hi = points.amax(dim=1, keepdim=True)
    q = ((points - lo) / (hi - lo).clamp_min(1e-9) * (2**bits - 1)).round().long().clamp(0, 2**bits - 1)
    code = torch.zeros(points.shape[:2], dtype=torch.long, device=points.device)
    for b in range(bits):  # interleave bits: x_b -> 3b+2, y_b -> 3b+1, z_b -> 3b
        for axis in range(3):
            code |= ((q[..., axis] >> b) & 1) << (3 * b + (2 - axis))
    return torch.sort(code, dim=1, stable=True).indices


def knn_indices(points: torch.Tensor, k: int) -> torch.Tensor:
    """(B, N, 3) -> (B, N, k) indices of the k nearest neighbours (the point itself first)."""
    d = torch.cdist(points, points, compute_mode="donot_use_mm_for_euclid_dist")  # subtract first: no cancellation decides the kNN
    return d.topk(min(k, points.shape[1]), dim=-1, largest=False).indices


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, ...) -> (B, ..., C)."""
    B = x.shape[0]
    flat = idx.reshape(B, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.view(*idx.shape, x.shape[-1])


class PointTokenEmbed(nn.Module):
    """Mini-PointNet over KNN offsets + position MLP -> (B, N, C)."""

    def __init__(self, dim: int, k: int) -> None:
        super().__init__()
        self.k = k
        hidden = max(16, dim // 2)
        self.local = nn.Sequential(nn.Linear(3, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU())
        self.local_out = nn.Sequential(nn.Linear(hidden, dim), nn.GELU(), nn.Linear(dim, dim))
        self.pos = nn.Sequential(nn.Linear(3, dim), nn.GELU(), nn.Linear(dim, dim))

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        idx = knn_indices(pts, self.k)  # (B, N, K)
        nb = gather_points(pts, idx) - pts.unsqueeze(2)  # (B, N, K, 3) offsets
        f = self.local(nb).max(dim=2).values  # (B, N, hidden): symmetric over the neighbours
        return self.local_out(f) + self.pos(pts)


class PointSSM(nn.Module):
    """Point tokens -> Morton order -> ``depth`` Mamba blocks -> LayerNorm -> input order."""

    def __init__(self, dim: int, depth: int, k: int, d_state: int, expand: int, d_conv: int,
                 alternate: bool = True, bits: int = 10, chunk: int = 32) -> None:
        super().__init__()
        self.embed = PointTokenEmbed(dim, k)
        self.blocks = nn.ModuleList(
            MambaBlock(dim, d_state, expand, d_conv, reverse=bool(alternate and i % 2 == 1), chunk=chunk) for i in range(depth)
        )
        self.norm = nn.LayerNorm(dim)
        self.bits = bits

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        tok = self.embed(pts)  # (B, N, C)
        order = morton_order(pts, self.bits)  # (B, N)
        x = gather_points(tok, order)
        for blk in self.blocks:
            x = blk(x)
        x = self.norm(x)
        out = torch.empty_like(x)
        out.scatter_(1, order.unsqueeze(-1).expand_as(x), x)  # back to input order
        return out
