"""The SinRef-6D matcher: F = Point SSM(P) + in_proj(RGB SSM(I)), two GeoTransformer stages.

Data flow (one reference r, one query q; points in radius units):

* reference (object frame, once): ``F_r = PointSSM(P_r^o) + in_proj(F^I_r)``; GeoTransformer
  structure embedding of its FPS sparse tokens.
* query image (once): ``F^I_q`` at the query points; structure embedding of the query's sparse
  tokens (rigid-invariant, so computed on the camera-frame points).
* each iteration i with the current pose: ``F_q = PointSSM(P_q^i) + in_proj(F^I_q)`` on the
  focalised query; stage ``coarse`` for i = 0 and ``refine`` for i >= 1 (unshared weights, as the
  published code: stage 3 reuses the refine weights). Each block: geometric self-attention and
  cross-attention on the sparse tokens (background token included), then dense points attend to
  their cloud's sparse tokens; the affinity ``S = <F_q, F_r> / tau`` (cosine, tau = 0.1) with a
  learnable background token at row/column 0.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from sinref_app.model.config import ModelConfig
from sinref_app.model.geo import CrossAttention, GeometricStructureEmbedding, RPESelfAttention
from sinref_app.model.point_ssm import PointSSM, gather_points
from sinref_app.model.rgb_ssm import RGBSSM


class MatchBlock(nn.Module):
    def __init__(self, dim: int, heads: int, ffn_ratio: int) -> None:
        super().__init__()
        self.self_attn = RPESelfAttention(dim, heads, ffn_ratio)
        self.cross_attn = CrossAttention(dim, heads, ffn_ratio)
        self.to_dense = CrossAttention(dim, heads, ffn_ratio)

    def forward(self, d1, s_idx1, geo1, d2, s_idx2, geo2):
        s1 = gather_points(d1, s_idx1)
        s2 = gather_points(d2, s_idx2)
        s1 = self.self_attn(s1, geo1)
        s2 = self.self_attn(s2, geo2)
        s1 = self.cross_attn(s1, s2)
        s2 = self.cross_attn(s2, s1)
        return self.to_dense(d1, s1), self.to_dense(d2, s2)


class SinRefNet(nn.Module):
    """See module docstring. All clouds (B, N, 3) in radius units; crops (B, 3, S, S)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        C = cfg.dim
        self.rgb = RGBSSM(C, cfg.rgb_dims, cfg.rgb_depths, cfg.patch, cfg.rgb_d_state, cfg.rgb_ssm_ratio,
                          cfg.rgb_mlp_ratio, cfg.scan_chunk)
        self.point = PointSSM(C, cfg.point_depth, cfg.point_knn, cfg.point_d_state, cfg.point_expand,
                              cfg.point_d_conv, cfg.point_alternate, cfg.morton_bits, cfg.scan_chunk)
        self.geo = GeometricStructureEmbedding(C, cfg.sigma_d, cfg.sigma_a, cfg.angle_k)
        self.in_proj = nn.Linear(C, C)
        self.out_proj = nn.Linear(C, C)
        self.bg_token = nn.Parameter(torch.randn(1, 1, C) * 0.02)
        self.coarse = nn.ModuleList(MatchBlock(C, cfg.heads, cfg.ffn_ratio) for _ in range(cfg.blocks_per_stage))
        self.refine = nn.ModuleList(MatchBlock(C, cfg.heads, cfg.ffn_ratio) for _ in range(cfg.blocks_per_stage))

    # -- encoders ---------------------------------------------------------------------------
    def encode_image(self, img: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
        """Projected RGB-SSM features at the points, (B, N, C)."""
        return self.in_proj(self.rgb(img, uv))

    def encode_geometry(self, pts: torch.Tensor, sparse_idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(structure embedding (B, M+1, M+1, C), sparse indices into the bg-prefixed dense set (B, M+1))."""
        geo = self.geo(gather_points(pts, sparse_idx))
        idx = torch.cat([torch.zeros_like(sparse_idx[:, :1]), sparse_idx + 1], dim=1)
        return geo, idx

    def point_scale(self, iteration: int) -> float:
        """Weight of the Point-SSM term for ``iteration`` (``cfg.coarse_point_scale`` at 0, else 1)."""
        return float(self.cfg.coarse_point_scale) if iteration == 0 else 1.0

    def dense_features(self, pts_focal: torch.Tensor, img_feat: torch.Tensor, point_scale: float = 1.0) -> torch.Tensor:
        """``bg ++ (s PointSSM(P) + in_proj(F^I))``: (B, N+1, C); ``s`` = ``point_scale`` (published 1)."""
        # 0: image features only (the Point-SSM is not run at all)
        f = img_feat if point_scale == 0.0 else point_scale * self.point(pts_focal) + img_feat
        return torch.cat([self.bg_token.expand(f.shape[0], -1, -1), f], dim=1)

    # -- matching ---------------------------------------------------------------------------
    def similarity(self, d1: torch.Tensor, d2: torch.Tensor) -> torch.Tensor:
        f1 = F.normalize(self.out_proj(d1), dim=-1)
        f2 = F.normalize(self.out_proj(d2), dim=-1)
        return f1 @ f2.transpose(1, 2) / self.cfg.temperature  # (B, N1+1, N2+1)

    def match(self, iteration: int, d_q, idx_q, geo_q, d_r, idx_r, geo_r, all_blocks: bool = False) -> list[torch.Tensor]:
        """Run the stage for ``iteration`` (0 = coarse); affinities after every block (or the last)."""
        blocks = self.coarse if iteration == 0 else self.refine
        sims = []
        for i, blk in enumerate(blocks):
            d_q, d_r = blk(d_q, idx_q, geo_q, d_r, idx_r, geo_r)
            if all_blocks or i == len(blocks) - 1:
                sims.append(self.similarity(d_q, d_r))
        return sims

    def forward(self, batch: dict, rot_std_deg: tuple[float, ...] = (15.0, 10.0, 5.0, 1.25, 1.0), trans_std: float = 0.2,
                gen: torch.Generator | None = None, pose_loss_weight: float = 0.0, bg_weight: float = 1.0):
        """Training forward: (loss, metrics) of :func:`sinref_app.model.loss.training_forward`."""
        from sinref_app.model.loss import training_forward

        return training_forward(self, batch, rot_std_deg, trans_std, gen, pose_loss_weight, bg_weight)
