"""Checkpoints: ``model.safetensors`` + ``config.json`` in one folder (optionally ``optimizer.safetensors``).

Loading is safe by construction: tensors are read with ``safetensors`` only (no pickle, so a
file from a user path can never run code) and the JSON is plain data. Every way a checkpoint
can be unusable — missing files, corrupt bytes, unknown config fields, missing/unexpected
tensors, shape mismatches — raises :class:`CheckpointError` (a :class:`ModelError`) naming what
does not fit.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from sinref_app.errors import ModelError
from sinref_app.io.atomic import atomic_write_bytes, atomic_write_json
from sinref_app.model.config import ModelConfig
from sinref_app.model.network import SinRefNet

FORMAT = "sinref-6d-checkpoint"
FORMAT_VERSION = 1
MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
OPTIM_FILE = "optimizer.safetensors"


class CheckpointError(ModelError):
    """A checkpoint is missing, corrupt or does not fit the model."""


def count_parameters(net: torch.nn.Module) -> int:
    return int(sum(p.numel() for p in net.parameters()))


def save_checkpoint(folder: str | os.PathLike, net: SinRefNet, train_state: dict | None = None,
                    optimizer: torch.optim.Optimizer | None = None) -> Path:
    """Write the checkpoint folder atomically (tensors first, config.json last)."""
    from safetensors.torch import save

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sd = {k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()}
    atomic_write_bytes(folder / MODEL_FILE, save(sd))
    optim_meta = None
    if optimizer is not None:
        tensors, optim_meta = _flatten_optimizer(optimizer)
        atomic_write_bytes(folder / OPTIM_FILE, save(tensors))
    meta = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "model": net.cfg.to_dict(),
        "parameters": count_parameters(net), "train": train_state or {}, "optimizer": optim_meta,
    }
    atomic_write_json(folder / CONFIG_FILE, meta)
    return folder


def _flatten_optimizer(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v) and v.dim() > 0:
                tensors[f"{pid}.{k}"] = v.detach().cpu().contiguous()
            else:
                scalars.setdefault(str(pid), {})[k] = float(v)
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def resolve_checkpoint_folder(path: str | os.PathLike, error: type[CheckpointError] = CheckpointError,
                              what: str = "checkpoint") -> Path:
    """The checkpoint folder ``path`` names (the folder, its model or its config file), holding both
    files; else ``error`` naming ``what`` (the SinRef and the verifier checkpoints share this)."""
    p = Path(path)
    if p.is_file() and p.name in (MODEL_FILE, CONFIG_FILE):
        p = p.parent
    if not p.is_dir():
        raise error(f"{what} folder not found: {p}")
    for f in (MODEL_FILE, CONFIG_FILE):
        if not (p / f).is_file():
            raise error(f"{what} {p} has no {f}")
    return p




def read_meta(path: str | os.PathLike) -> dict:
    """The checkpoint's config.json (validated format), without loading tensors."""
    folder = resolve_checkpoint_folder(path)
    try:
        meta = json.loads((folder / CONFIG_FILE).read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise CheckpointError(f"{folder / CONFIG_FILE} is not valid JSON: {e}") from e
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{folder / CONFIG_FILE} is not a SinRef-6D checkpoint config (format {meta.get('format') if isinstance(meta, dict) else None!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{folder} has checkpoint format version {meta.get('format_version')!r}; this build reads {FORMAT_VERSION}")
    return meta


def read_tensors(file: Path, error: type[CheckpointError] = CheckpointError) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file (never pickle: nothing in it can run code); ``error`` for bad bytes."""
    from safetensors.torch import load_file

    try:
        return load_file(str(file))
    except Exception as e:  # noqa: BLE001 - safetensors raises several types for bad bytes
        raise error(f"{file} is not a readable safetensors file ({type(e).__name__}: {e})") from e


def load_state_into(net: torch.nn.Module, tensors: dict[str, torch.Tensor], what: str) -> None:
    """Strictly load ``tensors`` into ``net``; :class:`CheckpointError` lists every mismatch."""
    own = net.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    shapes = [f"{k}: file {tuple(tensors[k].shape)} vs model {tuple(own[k].shape)}"
              for k in sorted(set(own) & set(tensors)) if tuple(own[k].shape) != tuple(tensors[k].shape)]
    problems = []
    if missing:
        problems.append(f"missing {len(missing)} tensors (e.g. {', '.join(missing[:4])})")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)} tensors (e.g. {', '.join(unexpected[:4])})")
    if shapes:
        problems.append(f"{len(shapes)} shape mismatches (e.g. {'; '.join(shapes[:3])})")
    nonfinite = [k for k, v in tensors.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if nonfinite:  # damaged bytes decode as NaN / inf weights: a network that outputs garbage
        problems.append(f"{len(nonfinite)} tensors hold NaN or inf (e.g. {', '.join(nonfinite[:4])}); the file is damaged")
    if problems:
        raise CheckpointError(f"{what} does not fit the model: " + "; ".join(problems))
    net.load_state_dict({k: v.to(own[k].dtype) for k, v in tensors.items()}, strict=True)


def load_checkpoint(path: str | os.PathLike, expect_config: str | None = None) -> tuple[SinRefNet, dict]:
    """Build the network from the checkpoint's config and load its weights (eval mode)."""
    folder = resolve_checkpoint_folder(path)
    meta = read_meta(folder)
    cfg = ModelConfig.from_dict(meta.get("model", {}))
    if expect_config is not None and cfg.name != expect_config:
        raise CheckpointError(f"checkpoint {folder} holds configuration {cfg.name!r}, expected {expect_config!r}")
    try:
        net = SinRefNet(cfg)
    except (ValueError, RuntimeError, AssertionError, TypeError, ZeroDivisionError, IndexError, MemoryError) as e:
        raise CheckpointError(f"checkpoint {folder}: its model configuration cannot build the network"
                              f" ({type(e).__name__}: {e})") from e
    load_state_into(net, read_tensors(folder / MODEL_FILE), f"checkpoint {folder / MODEL_FILE}")
    net.eval()
    return net, meta


def load_optimizer(path: str | os.PathLike, optimizer: torch.optim.Optimizer) -> None:
    """Restore optimizer state saved by :func:`save_checkpoint` (for ``--resume``)."""
    folder = resolve_checkpoint_folder(path)
    meta = read_meta(folder)
    om = meta.get("optimizer")
    if not om or not (folder / OPTIM_FILE).is_file():
        raise CheckpointError(f"checkpoint {folder} has no optimizer state to resume from")
    tensors = read_tensors(folder / OPTIM_FILE)
    state: dict[int, dict] = {}
    for key, v in tensors.items():
        pid, k = key.split(".", 1)
        state.setdefault(int(pid), {})[k] = v
    for pid, sc in om.get("scalars", {}).items():
        for k, v in sc.items():
            state.setdefault(int(pid), {})[k] = torch.tensor(v)
    try:
        optimizer.load_state_dict({"state": state, "param_groups": om["param_groups"]})
    except (ValueError, KeyError, RuntimeError) as e:
        raise CheckpointError(f"optimizer state in {folder} does not fit: {e}") from e
