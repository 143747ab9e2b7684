"""GeoTransformer pieces: geometric structure embedding, geometric self-attention, cross-attention.

Geometric structure embedding (Qin et al., GeoTransformer): for sparse points p_i,
``r_ij = W_D s(d_ij / sigma_d) + max_k W_A s(alpha^k_ij * 180 / (pi * sigma_a))`` where
``d_ij = |p_i - p_j|``, ``alpha^k_ij`` is the angle between ``x_k - p_i`` (x_k the k-th nearest
neighbour of p_i) and ``p_j - p_i``, and ``s`` is the sinusoidal embedding. It is invariant to
rigid motions, so it is computed once per cloud and reused in every iteration. Self-attention
adds it to the keys: ``score_ij = q_i . (k_j + W_P r_ij) / sqrt(d_h)``; cross-attention is plain
multi-head attention. Both are post-LN residual with a ReLU FFN, as in GeoTransformer.

Points are in radius units; the background token has no position: its embedding row/column is 0.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def sinusoidal(x: torch.Tensor, dim: int) -> torch.Tensor:
    """(...,) -> (..., dim) sinusoidal embedding (Transformer style)."""
    half = dim // 2
    freq = torch.exp(torch.arange(half, device=x.device, dtype=x.dtype) * (-math.log(10000.0) / half))
    ang = x.unsqueeze(-1) * freq
    return torch.cat([torch.sin(ang), torch.cos(ang)], dim=-1)


class GeometricStructureEmbedding(nn.Module):
    def __init__(self, dim: int, sigma_d: float = 0.2, sigma_a: float = 15.0, angle_k: int = 3) -> None:
        super().__init__()
        self.dim, self.sigma_d, self.angle_k = dim, sigma_d, angle_k
        self.factor_a = 180.0 / (sigma_a * math.pi)
        self.proj_d = nn.Linear(dim, dim)
        self.proj_a = nn.Linear(dim, dim)

    def forward(self, pts: torch.Tensor) -> torch.Tensor:
        """(B, M, 3) -> (B, M+1, M+1, C) with a zero row/column 0 for the background token."""
        B, M, _ = pts.shape
        d = torch.cdist(pts, pts, compute_mode="donot_use_mm_for_euclid_dist")  # (B, M, M); subtract first: the mm expansion cancels for near points
        emb = self.proj_d(sinusoidal(d / self.sigma_d, self.dim))
        k = min(self.angle_k, M - 1)
        if k > 0:
            knn = d.topk(k + 1, dim=-1, largest=False).indices[..., 1:]  # (B, M, k), self excluded
            nb = torch.gather(pts.unsqueeze(1).expand(B, M, M, 3), 2, knn.unsqueeze(-1).expand(B, M, k, 3))
            ref_vec = nb - pts.unsqueeze(2)  # (B, M, k, 3)
            anc_vec = pts.unsqueeze(1) - pts.unsqueeze(2)  # (B, M, M, 3): p_j - p_i
            rv = ref_vec.unsqueeze(2)  # (B, M, 1, k, 3)
            av = anc_vec.unsqueeze(3)  # (B, M, M, 1, 3)
            sin = torch.linalg.norm(torch.cross(rv.expand(B, M, M, k, 3), av.expand(B, M, M, k, 3), dim=-1), dim=-1)
            cos = (rv * av).sum(-1)
            ang = torch.atan2(sin, cos)  # (B, M, M, k)
            a_emb = self.proj_a(sinusoidal(ang * self.factor_a, self.dim)).amax(dim=3)
            emb = emb + a_emb
        return F.pad(emb, (0, 0, 1, 0, 1, 0))


class _FFN(nn.Module):
    def __init__(self, dim: int, ratio: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(dim, ratio * dim), nn.ReLU(), nn.Linear(ratio * dim, dim))
        self.norm = nn.LayerNorm(dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norm(x + self.net(x))


class RPESelfAttention(nn.Module):
    """Geometric self-attention (keys + projected structure embedding) + FFN; (B, M, C) -> (B, M, C)."""

    def __init__(self, dim: int, heads: int, ffn_ratio: int = 2) -> None:
        super().__init__()
        self.h = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj_p = nn.Linear(dim, dim)
        self.out = nn.Linear(dim, dim)
        self.norm = nn.LayerNorm(dim)
        self.ffn = _FFN(dim, ffn_ratio)

    def forward(self, x: torch.Tensor, geo: torch.Tensor) -> torch.Tensor:
        B, M, C = x.shape
        h, dh = self.h, C // self.h
        q, k, v = self.qkv(x).view(B, M, 3, h, dh).permute(2, 0, 3, 1, 4)  # (B, h, M, dh) each
        p = self.proj_p(geo).view(B, M, M, h, dh).permute(0, 3, 1, 2, 4)  # (B, h, M, M, dh)
        score = (q @ k.transpose(-1, -2) + torch.einsum("bhid,bhijd->bhij", q, p)) / math.sqrt(dh)
        y = (score.softmax(-1) @ v).transpose(1, 2).reshape(B, M, C)
        return self.ffn(self.norm(x + self.out(y)))


class CrossAttention(nn.Module):
    """Multi-head attention of x over y + FFN; x (B, M, C), y (B, M', C) -> (B, M, C)."""

    def __init__(self, dim: int, heads: int, ffn_ratio: int = 2) -> None:
        super().__init__()
        self.attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.norm = nn.LayerNorm(dim)
        self.ffn = _FFN(dim, ffn_ratio)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        a, _ = self.attn(x, y, y, need_weights=False)
        return self.ffn(self.norm(x + a))
