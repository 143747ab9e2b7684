"""The learned pose verifier: a small CNN over what a candidate pose predicts against what the
query camera sees (:mod:`sinref_app.model.verifier_features`), plus an MLP over the pose's score
terms, giving P(pose within 0.1 d) (a logit) and a regressed ADD(-S) error / d.

Checkpoint: a folder with ``model.safetensors`` (tensors only: no pickle, nothing in it can run
code) and ``config.json`` (plain JSON whose every key is known: :class:`VerifierConfig`, validated
on load; unknown keys, a wrong format name or version, missing or misshapen tensors, NaN weights
all raise :class:`VerifierCheckpointError`).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from torch import nn

from sinref_app.model.checkpoint import (
    CONFIG_FILE, MODEL_FILE, CheckpointError, load_state_into, read_tensors, resolve_checkpoint_folder,
)
from sinref_app.model.verifier_features import CHANNELS, CROP_PX, N_SCALARS

FORMAT = "sinref-pose-verifier"
FORMAT_VERSION = 1
ERR_CAP = 1.0  # the regression target is min(ADD(-S) / d, ERR_CAP)


class VerifierCheckpointError(CheckpointError):
    """A verifier checkpoint is missing, not safetensors, or its config does not validate."""


@dataclass(frozen=True)
class VerifierConfig:
    """Architecture and ranking rule (all plain numbers; see :func:`rank_candidates`)."""

    crop_px: int = CROP_PX
    channels: int = CHANNELS
    n_scalars: int = N_SCALARS
    widths: tuple[int, ...] = (16, 32, 64, 64)
    hidden: int = 64
    # add per-crop normalised colours (each image's RGB over its own mask: zero mean, unit std, so
    # another exposure or white balance is no mismatch) and their per-pixel product (a local
    # correlation map of the print) as input channels
    normalise_colour: bool = False
    # ranking: verifier logit + rank_weight * log(hand-set rank / best rank); candidate 0 (the
    # geometric answer) is replaced only when another beats it by ``margin`` (chosen on validation data)
    rank_weight: float = 0.0
    margin: float = 0.0
    training: dict = field(default_factory=dict)  # what made the weights (data folders, seeds, scores): plain data

    def validate(self) -> None:
        ints = {"crop_px": self.crop_px, "channels": self.channels, "n_scalars": self.n_scalars, "hidden": self.hidden}
        for k, v in ints.items():
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise VerifierCheckpointError(f"verifier config {k} must be a positive integer, got {v!r}")
        if self.crop_px != CROP_PX or self.channels != CHANNELS or self.n_scalars != N_SCALARS:
            raise VerifierCheckpointError(
                f"verifier config expects crop {self.crop_px}, {self.channels} channels, {self.n_scalars} scalars; "
                f"this build computes {CROP_PX}, {CHANNELS}, {N_SCALARS}")
        if not self.widths or any(isinstance(w, bool) or not isinstance(w, int) or w < 1 for w in self.widths):
            raise VerifierCheckpointError(f"verifier config widths must be positive integers, got {self.widths!r}")
        for k in ("rank_weight", "margin"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise VerifierCheckpointError(f"verifier config {k} must be a finite number, got {v!r}")
        if not isinstance(self.normalise_colour, bool):
            raise VerifierCheckpointError(f"verifier config normalise_colour must be true or false, got {self.normalise_colour!r}")
        if not isinstance(self.training, dict):
            raise VerifierCheckpointError("verifier config training must be an object")

    @classmethod
    def from_json(cls, raw) -> VerifierConfig:
        if not isinstance(raw, dict):
            raise VerifierCheckpointError("verifier config.json must be a JSON object")
        if raw.get("format") != FORMAT:
            raise VerifierCheckpointError(f"config.json is not a pose-verifier config (format {raw.get('format')!r})")
        if raw.get("format_version") != FORMAT_VERSION:
            raise VerifierCheckpointError(f"verifier format version {raw.get('format_version')!r}; this build reads {FORMAT_VERSION}")
        known = {f.name for f in fields(cls)}
        body = {k: v for k, v in raw.items() if k not in ("format", "format_version")}
        unknown = sorted(set(body) - known)
        if unknown:
            raise VerifierCheckpointError(f"verifier config.json has unknown keys: {', '.join(unknown)}")
        if "widths" in body:
            if not isinstance(body["widths"], list):
                raise VerifierCheckpointError(f"verifier config widths must be a list, got {body['widths']!r}")
            body["widths"] = tuple(body["widths"])
        cfg = cls(**body)
        cfg.validate()
        return cfg

    def to_json(self) -> dict:
        d = asdict(self)
        d["widths"] = list(self.widths)
        return {"format": FORMAT, "format_version": FORMAT_VERSION, **d}


class VerifierNet(nn.Module):
    """(images (B, C, S, S), scalars (B, N)) -> (logit (B,), err (B,)): strided 3x3 convs, global
    average + max pooling, an MLP over the pooled features and the scalars."""

    def __init__(self, cfg: VerifierConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or VerifierConfig()
        layers: list[nn.Module] = []
        c = self.cfg.channels + (7 if self.cfg.normalise_colour else 0)
        for i, w in enumerate(self.cfg.widths):
            layers += [nn.Conv2d(c, w, 3, stride=2 if i < len(self.cfg.widths) - 1 else 1, padding=1),
                       nn.BatchNorm2d(w), nn.ReLU(inplace=True)]
            c = w
        self.conv = nn.Sequential(*layers)
        h = self.cfg.hidden
        self.head = nn.Sequential(nn.Linear(2 * c + self.cfg.n_scalars, h), nn.ReLU(inplace=True),
                                  nn.Linear(h, h), nn.ReLU(inplace=True), nn.Linear(h, 2))

    def forward(self, images: torch.Tensor, scalars: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.cfg.normalise_colour:
            images = torch.cat([images, *_normalised_colours(images)], dim=1)
        f = self.conv(images)
        g = torch.cat([f.mean(dim=(2, 3)), f.amax(dim=(2, 3)), scalars], dim=1)
        out = self.head(g)
        return out[:, 0], out[:, 1]


def _normalised_colours(images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(query RGB, reference RGB) each normalised over its own mask (channels 6 and 7), and their
    per-pixel product summed over RGB / 3 where both masks hold (0 elsewhere)."""

    def norm(rgb, m):
        w = m.sum(dim=(2, 3), keepdim=True).clamp(min=1.0)
        mu = (rgb * m).sum(dim=(2, 3), keepdim=True) / w
        sd = ((((rgb - mu) * m) ** 2).sum(dim=(2, 3), keepdim=True) / w).sqrt().clamp(min=0.02)
        return ((rgb - mu) / sd).clamp(-3, 3) * m

    qm, rm = images[:, 6:7], images[:, 7:8]
    q, r = norm(images[:, 0:3], qm), norm(images[:, 3:6], rm)
    return q, r, (q * r).mean(dim=1, keepdim=True)


def verifier_loss(logit: torch.Tensor, err_pred: torch.Tensor, err_d: torch.Tensor, query: torch.Tensor,
                  list_weight: float = 1.0) -> torch.Tensor:
    """BCE on "within 0.1 d" + smooth-L1 on the capped error + a listwise term: per query that
    has a right candidate, cross-entropy of the softmax over its candidates against the right ones."""
    import torch.nn.functional as F

    y = (err_d < 0.1).float()
    loss = F.binary_cross_entropy_with_logits(logit, y) + F.smooth_l1_loss(err_pred, err_d.clamp(max=ERR_CAP), beta=0.1)
    if list_weight > 0:
        uq, inv = torch.unique(query, return_inverse=True)
        # log-softmax per query group
        mx = torch.zeros(len(uq), dtype=logit.dtype).scatter_reduce(0, inv, logit.detach(), reduce="amax", include_self=False)
        ex = torch.exp(logit - mx[inv])
        den = torch.zeros(len(uq), dtype=logit.dtype).index_add(0, inv, ex)
        num = torch.zeros(len(uq), dtype=logit.dtype).index_add(0, inv, ex * y)
        has = num > 0
        if bool(has.any()):
            loss = loss + list_weight * -(torch.log(num[has]) - torch.log(den[has])).mean()
    return loss


def save_verifier(folder: str | os.PathLike, net: VerifierNet) -> Path:
    """Write ``model.safetensors`` then ``config.json`` (atomically) into ``folder``."""
    from safetensors.torch import save as save_bytes

    from sinref_app.io.atomic import atomic_write_bytes, atomic_write_json

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    atomic_write_bytes(folder / MODEL_FILE, save_bytes(tensors))
    atomic_write_json(folder / CONFIG_FILE, net.cfg.to_json())
    return folder


def load_verifier(path: str | os.PathLike) -> VerifierNet:
    """Build the network from ``config.json`` and load ``model.safetensors`` (eval mode).

    Safe for a user path: safetensors only (a pickle or zip file is refused), config keys all known."""
    folder = resolve_checkpoint_folder(path, VerifierCheckpointError, "verifier checkpoint")
    try:
        raw = json.loads((folder / CONFIG_FILE).read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise VerifierCheckpointError(f"{folder / CONFIG_FILE} is not valid JSON: {e}") from e
    cfg = VerifierConfig.from_json(raw)
    tensors = read_tensors(folder / MODEL_FILE, VerifierCheckpointError)
    net = VerifierNet(cfg)
    try:
        load_state_into(net, tensors, f"verifier checkpoint {folder}")
    except CheckpointError as e:
        raise VerifierCheckpointError(str(e)) from e
    return net.eval()


@torch.no_grad()
def predict(net: VerifierNet, images: np.ndarray, scalars: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(logits (K,), regressed err/d (K,)) for float32 features of K candidates."""
    net.eval()
    logit, err = net(torch.from_numpy(np.ascontiguousarray(images, np.float32)),
                     torch.from_numpy(np.ascontiguousarray(scalars, np.float32)))
    return logit.numpy().astype(np.float64), err.numpy().astype(np.float64)


def rank_candidates(logits: np.ndarray, ranks: np.ndarray, rank_weight: float, margin: float) -> int:
    """Index of the chosen candidate: the best ``logit + rank_weight * log(rank / best rank)``;
    candidate 0 (the hand-set choice) stays unless another beats it by more than ``margin``."""
    r = np.maximum(np.asarray(ranks, np.float64), 1e-6)
    s = np.asarray(logits, np.float64) + rank_weight * np.log(r / r.max())
    k = int(np.argmax(s))
    return k if s[k] > s[0] + margin else 0
