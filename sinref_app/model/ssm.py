"""Selective scan (S6, Mamba) in pure PyTorch, plus the Mamba mixer block.

Recurrence (zero-order-hold discretisation, as in Mamba)::

    h_t = exp(delta_t * A) * h_{t-1} + delta_t * B_t * u_t        h: (D, N)
    y_t = <h_t, C_t> + D * u_t

Shapes: ``u, delta`` (Bt, L, D); ``A`` (D, N) or (Bt, D, N), negative real; ``B, C`` (Bt, L, N);
``Dskip`` (D,). :func:`selective_scan_ref` is the naive sequential loop (the reference the tests
compare against); :func:`selective_scan` is a chunked parallel scan: closed-form cumulative sums
inside chunks of at most 8 steps, then a Hillis-Steele log-step scan of the affine maps
``h -> a h + b`` across chunks (only products of decays in (0, 1], so it is stable).
When ``mamba_ssm`` is installed and the tensors are on a CUDA device its fused kernel is used.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

try:  # optional fast kernel (CUDA only)
    from mamba_ssm.ops.selective_scan_interface import selective_scan_fn as _mamba_scan_fn  # type: ignore
except Exception:  # noqa: BLE001 - any import failure means "not available"
    _mamba_scan_fn = None


def _expand_A(A: torch.Tensor, Bt: int) -> torch.Tensor:
    return A.unsqueeze(0).expand(Bt, -1, -1) if A.dim() == 2 else A


def selective_scan_ref(u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor, C: torch.Tensor,
                       Dskip: torch.Tensor | None = None) -> torch.Tensor:
    """Naive sequential selective scan; returns y (Bt, L, D)."""
    Bt, L, D = u.shape
    A = _expand_A(A, Bt)  # (Bt, D, N)
    h = u.new_zeros(Bt, D, A.shape[-1])
    ys = []
    for t in range(L):
        dA = torch.exp(delta[:, t, :, None] * A)  # (Bt, D, N)
        h = dA * h + (delta[:, t] * u[:, t])[:, :, None] * B[:, t, None, :]
        ys.append((h * C[:, t, None, :]).sum(-1))
    y = torch.stack(ys, dim=1)
    return y if Dskip is None else y + u * Dskip


def _affine_scan(a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Inclusive Hillis-Steele scan of the maps ``h -> a h + b`` along dim 1 (stable: products only)."""
    k, L = 1, a.shape[1]
    while k < L:
        pad = [0, 0] * (a.dim() - 2) + [k, 0]
        a_prev = F.pad(a[:, :-k], pad, value=1.0)
        b_prev = F.pad(b[:, :-k], pad, value=0.0)
        b = a * b_prev + b
        a = a * a_prev
        k *= 2
    return a, b


#: per-step log-decay floor of the chunked scan: exp(-10) = 4.5e-5 already erases the state, and
#: the floor bounds exp(-cumsum) by exp(10 * chunk) so float32 cannot overflow (chunk <= 8).
LOG_DECAY_FLOOR = -10.0


def selective_scan(u: torch.Tensor, delta: torch.Tensor, A: torch.Tensor, B: torch.Tensor, C: torch.Tensor,
                   Dskip: torch.Tensor | None = None, chunk: int = 8) -> torch.Tensor:
    """Chunked parallel selective scan (same result as :func:`selective_scan_ref`).

    Inside a chunk of ``c`` steps, with ``s_t`` the cumulative log-decay since the chunk start,
    ``h_t = e^{s_t} (h_0 + sum_{j<=t} e^{-s_j} b_j)`` (two cumulative sums, no loop); the chunk
    end states are then combined by a log-step scan over chunks. ``chunk`` is capped at 8 so that
    ``e^{-s_j}`` stays inside float32 range (see :data:`LOG_DECAY_FLOOR`).
    """
    if _mamba_scan_fn is not None and u.is_cuda and A.dim() == 2:
        y = _mamba_scan_fn(u.transpose(1, 2).contiguous(), delta.transpose(1, 2).contiguous(), A.contiguous(),
                           B.transpose(1, 2).contiguous(), C.transpose(1, 2).contiguous(), Dskip)
        return y.transpose(1, 2)
    Bt, L, D = u.shape
    A = _expand_A(A, Bt)
    N = A.shape[-1]
    c = max(1, min(chunk, 8, L))
    nc = math.ceil(L / c)
    pad = nc * c - L
    la = (delta.unsqueeze(-1) * A.unsqueeze(1)).clamp_min(LOG_DECAY_FLOOR)  # (Bt, L, D, N) log decays
    b = (delta * u).unsqueeze(-1) * B.unsqueeze(2)  # (Bt, L, D, N) inputs
    if pad:  # identity maps (log a = 0, b = 0) after the end do not change anything
        la = F.pad(la, (0, 0, 0, 0, 0, pad))
        b = F.pad(b, (0, 0, 0, 0, 0, pad))
    s = la.view(Bt, nc, c, D, N).cumsum(dim=2)
    h_in = (b.view(Bt, nc, c, D, N) * torch.exp(-s)).cumsum(dim=2)
    es = torch.exp(s)
    h_loc = es * h_in  # states if each chunk started from zero
    # chunk-level carries: H_c = a_c H_{c-1} + b_c, a_c = decay over chunk c
    a_end, h_end = _affine_scan(es[:, :, -1], h_loc[:, :, -1])  # (Bt, nc, D, N)
    H_prev = F.pad(h_end[:, :-1], (0, 0, 0, 0, 1, 0))  # state before each chunk
    h_all = (h_loc + es * H_prev.unsqueeze(2)).view(Bt, nc * c, D, N)[:, :L]
    y = (h_all * C.unsqueeze(2)).sum(-1)
    return y if Dskip is None else y + u * Dskip


class MambaMixer(nn.Module):
    """Mamba (v1) mixer: in_proj -> causal depthwise conv -> SiLU -> S6 -> gate -> out_proj.

    Input/output (B, L, d_model). Initialisation follows Mamba (A = -[1..N], dt in [1e-3, 1e-1]).
    """

    def __init__(self, d_model: int, d_state: int = 16, expand: int = 2, d_conv: int = 4, chunk: int = 8) -> None:
        super().__init__()
        d_inner = expand * d_model
        self.d_inner, self.d_state, self.chunk = d_inner, d_state, chunk
        self.dt_rank = math.ceil(d_model / 16)
        self.in_proj = nn.Linear(d_model, 2 * d_inner, bias=False)
        self.conv1d = nn.Conv1d(d_inner, d_inner, d_conv, groups=d_inner, padding=d_conv - 1)
        self.x_proj = nn.Linear(d_inner, self.dt_rank + 2 * d_state, bias=False)
        self.dt_proj = nn.Linear(self.dt_rank, d_inner, bias=True)
        dt = torch.exp(torch.rand(d_inner) * (math.log(0.1) - math.log(1e-3)) + math.log(1e-3))
        with torch.no_grad():
            self.dt_proj.bias.copy_(dt + torch.log(-torch.expm1(-dt)))  # inverse softplus
        self.A_log = nn.Parameter(torch.log(torch.arange(1, d_state + 1, dtype=torch.float32)).repeat(d_inner, 1))
        self.D = nn.Parameter(torch.ones(d_inner))
        self.out_proj = nn.Linear(d_inner, d_model, bias=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        L = x.shape[1]
        xz = self.in_proj(x)
        xi, z = xz.chunk(2, dim=-1)  # (B, L, d_inner) each
        xi = F.silu(self.conv1d(xi.transpose(1, 2))[..., :L].transpose(1, 2))
        dbc = self.x_proj(xi)
        dt, Bm, Cm = torch.split(dbc, [self.dt_rank, self.d_state, self.d_state], dim=-1)
        delta = F.softplus(self.dt_proj(dt))
        A = -torch.exp(self.A_log)
        y = selective_scan(xi, delta, A, Bm, Cm, self.D, chunk=self.chunk)
        return self.out_proj(y * F.silu(z))


class MambaBlock(nn.Module):
    """Pre-norm residual block ``x + Mixer(LN(x))``; ``reverse`` scans the sequence backwards."""

    def __init__(self, d_model: int, d_state: int, expand: int, d_conv: int, reverse: bool = False, chunk: int = 8) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.mixer = MambaMixer(d_model, d_state, expand, d_conv, chunk)
        self.reverse = reverse

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.norm(x)
        if self.reverse:
            return x + self.mixer(h.flip(1)).flip(1)
        return x + self.mixer(h)
