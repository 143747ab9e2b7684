"""RGB SSM: a VMamba-style visual state-space backbone (SS2D cross-scan), four stages, fused.

SS2D (VMamba ``v05_noz``): in_proj -> depthwise 3x3 conv -> SiLU -> cross-scan into K=4
sequences (row-major, column-major and both reversed) -> a selective scan per direction (own
x_proj / dt_proj / A / D) -> cross-merge (undo the flips/transposes, sum) -> LayerNorm ->
out_proj. A VSS block is ``x + SS2D(LN x)``, ``x + MLP(LN x)``. Stages run at strides 4, 8, 16,
32 of the crop (patch embedding, then 2x2 patch merging). Multi-scale fusion: every stage map is
resized to the stride-4 grid, concatenated and mixed by 1x1 convolutions into C channels; the
per-point feature is bilinearly sampled at the point's pixel (F^I in R^{N x C}).

Images are (B, 3, S, S) float (ImageNet-normalised crops); point pixels are given in crop
coordinates normalised to [-1, 1] (``grid_sample`` convention, ``align_corners=False``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from sinref_app.model.ssm import selective_scan


class SS2D(nn.Module):
    """2-D selective scan over four directions. Input/output (B, H, W, C)."""

    K = 4

    def __init__(self, dim: int, d_state: int = 1, ssm_ratio: float = 2.0, chunk: int = 32) -> None:
        super().__init__()
        d_inner = int(ssm_ratio * dim)
        self.d_inner, self.d_state, self.chunk = d_inner, d_state, chunk
        self.dt_rank = math.ceil(dim / 16)
        self.in_proj = nn.Linear(dim, d_inner, bias=False)
        self.conv = nn.Conv2d(d_inner, d_inner, 3, padding=1, groups=d_inner, bias=False)
        K = self.K
        self.x_proj_weight = nn.Parameter(torch.randn(K, self.dt_rank + 2 * d_state, d_inner) / math.sqrt(d_inner))
        self.dt_proj_weight = nn.Parameter(torch.randn(K, d_inner, self.dt_rank) / math.sqrt(self.dt_rank))
        dt = torch.exp(torch.rand(K, d_inner) * (math.log(0.1) - math.log(1e-3)) + math.log(1e-3))
        self.dt_proj_bias = nn.Parameter(dt + torch.log(-torch.expm1(-dt)))
        self.A_logs = nn.Parameter(torch.log(torch.arange(1, d_state + 1, dtype=torch.float32)).repeat(K, d_inner, 1))
        self.Ds = nn.Parameter(torch.ones(K, d_inner))
        self.out_norm = nn.LayerNorm(d_inner)
        self.out_proj = nn.Linear(d_inner, dim, bias=False)

    @staticmethod
    def cross_scan(x: torch.Tensor) -> torch.Tensor:
        """(B, D, H, W) -> (B, 4, L, D): row-major, column-major, reversed row, reversed column."""
        B, D, H, W = x.shape
        row = x.flatten(2)  # (B, D, L)
        col = x.transpose(2, 3).flatten(2)
        xs = torch.stack([row, col, row.flip(-1), col.flip(-1)], dim=1)  # (B, 4, D, L)
        return xs.transpose(2, 3)

    @staticmethod
    def cross_merge(ys: torch.Tensor, H: int, W: int) -> torch.Tensor:
        """(B, 4, L, D) -> (B, H, W, D): invert each scan's ordering and sum the four."""
        B, K, L, D = ys.shape
        row = ys[:, 0] + ys[:, 2].flip(1)  # (B, L, D) in row-major order
        col = (ys[:, 1] + ys[:, 3].flip(1)).view(B, W, H, D).transpose(1, 2).reshape(B, L, D)
        return (row + col).view(B, H, W, D)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, H, W, _ = x.shape
        K, Dn, N = self.K, self.d_inner, self.d_state
        xi = self.in_proj(x).permute(0, 3, 1, 2)  # (B, D, H, W)
        xi = F.silu(self.conv(xi))
        xs = self.cross_scan(xi)  # (B, K, L, D)
        L = H * W
        dbc = torch.einsum("bkld,kcd->bklc", xs, self.x_proj_weight)
        dt, Bm, Cm = torch.split(dbc, [self.dt_rank, N, N], dim=-1)
        delta = F.softplus(torch.einsum("bklr,kdr->bkld", dt, self.dt_proj_weight) + self.dt_proj_bias[None, :, None])
        A = -torch.exp(self.A_logs)  # (K, D, N)
        y = selective_scan(
            xs.reshape(B * K, L, Dn), delta.reshape(B * K, L, Dn), A.repeat(B, 1, 1),
            Bm.reshape(B * K, L, N), Cm.reshape(B * K, L, N), None, chunk=self.chunk,
        )
        y = y.view(B, K, L, Dn) + xs * self.Ds[None, :, None]
        y = self.out_norm(self.cross_merge(y, H, W))
        return self.out_proj(y)


class VSSBlock(nn.Module):
    def __init__(self, dim: int, d_state: int, ssm_ratio: float, mlp_ratio: float, chunk: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.ss2d = SS2D(dim, d_state, ssm_ratio, chunk)
        self.norm2 = nn.LayerNorm(dim)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, H, W, C)
        x = x + self.ss2d(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class RGBSSM(nn.Module):
    """Four-stage VMamba-style backbone + multi-scale fusion head -> per-point features (B, N, C)."""

    def __init__(self, out_dim: int, dims: tuple[int, ...], depths: tuple[int, ...], patch: int = 4,
                 d_state: int = 1, ssm_ratio: float = 2.0, mlp_ratio: float = 2.0, chunk: int = 32) -> None:
        super().__init__()
        self.patch_embed = nn.Sequential(nn.Conv2d(3, dims[0], patch, stride=patch), nn.GroupNorm(1, dims[0]))
        self.stages = nn.ModuleList()
        self.downs = nn.ModuleList()
        for i, (d, n) in enumerate(zip(dims, depths)):
            self.stages.append(nn.Sequential(*[VSSBlock(d, d_state, ssm_ratio, mlp_ratio, chunk) for _ in range(n)]))
            if i + 1 < len(dims):
                self.downs.append(nn.Sequential(nn.Conv2d(d, dims[i + 1], 2, stride=2), nn.GroupNorm(1, dims[i + 1])))
        self.fuse = nn.Sequential(nn.Conv2d(sum(dims), 2 * out_dim, 1), nn.GELU(), nn.Conv2d(2 * out_dim, out_dim, 1))

    def feature_map(self, img: torch.Tensor) -> torch.Tensor:
        """(B, 3, S, S) -> fused (B, C, S/4, S/4) map."""
        x = self.patch_embed(img)
        size = x.shape[-2:]
        maps = []
        for i, stage in enumerate(self.stages):
            x = stage(x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
            maps.append(x if i == 0 else F.interpolate(x, size=size, mode="bilinear", align_corners=False))
            if i < len(self.downs):
                x = self.downs[i](x)
        return self.fuse(torch.cat(maps, dim=1))

    def forward(self, img: torch.Tensor, uv_norm: torch.Tensor) -> torch.Tensor:
        """img (B, 3, S, S), uv_norm (B, N, 2) in [-1, 1] -> (B, N, C)."""
        fmap = self.feature_map(img)
        f = F.grid_sample(fmap, uv_norm.unsqueeze(2), mode="bilinear", align_corners=False)  # (B, C, N, 1)
        return f.squeeze(-1).transpose(1, 2)
