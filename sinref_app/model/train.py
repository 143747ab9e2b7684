"""Training loop: Adam + linear warm-up + cosine decay, checkpoint/resume, loss log and plot, DDP.

Run through ``sinref train --data DIR --config NAME`` (or ``torchrun --nproc_per_node=G -m
sinref_app train ...`` for data-parallel training: when ``WORLD_SIZE > 1`` each process joins
the process group (NCCL on GPUs, gloo on CPU), wraps the network in DDP and draws its own pairs;
rank 0 writes checkpoints and logs).

Outputs in ``--out``: ``checkpoint/`` (see :mod:`sinref_app.model.checkpoint`, rewritten every
``checkpoint_every_s`` seconds and at the end or on SIGTERM/Ctrl-C), ``loss_log.csv`` (one row
per logged step), ``loss_curve.png``, ``train_summary.json``.

Determinism: pair sampling uses ``numpy.random.default_rng([seed, rank, step])``, so a resumed run
draws the same pairs it would have drawn without the interruption.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import signal
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from sinref_app.errors import DatasetError, ModelError
from sinref_app.io.atomic import atomic_write_json
from sinref_app.model.checkpoint import load_checkpoint, load_optimizer, load_state_into, read_meta, save_checkpoint
from sinref_app.model.config import TRAIN_CONFIGS, TrainConfig, get_config
from sinref_app.model.data import BopPairSampler, collate, held_out_scene, make_pair
from sinref_app.model.network import SinRefNet

LOG_FIELDS = ("step", "loss", "ce", "acc_0", "acc_1", "hit_0", "hit_1", "rot_err_deg_0", "fg_frac", "pose_loss_0", "pose_loss_1",
              "lr", "elapsed_s")


def lr_factor(step: int, warmup: int, total: int, floor: float = 0.01) -> float:
    """Linear warm-up from 1e-3 (published WarmupCosineLR factor) to 1, then cosine to ``floor``."""
    if step < warmup:
        return 1e-3 + (1 - 1e-3) * step / max(1, warmup)
    p = min(1.0, (step - warmup) / max(1, total - warmup))
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * p))


def sample_batch(sampler: BopPairSampler, cfg, tcfg: TrainConfig, rng: np.random.Generator, batch_size: int,
                 augment: bool = True) -> dict:
    """``batch_size`` collated pairs drawn from ``sampler`` (augmented as ``tcfg`` says unless
    ``augment`` is False); unusable instances are redrawn, at most ``20 x batch_size`` tries."""
    samples = []
    tries = 0
    while len(samples) < batch_size:
        tries += 1
        if tries > 20 * batch_size:
            raise DatasetError("could not build training pairs: too many unusable instances")
        qi, ri = sampler.sample_indices(rng)
        try:
            samples.append(make_pair(sampler.views[qi], sampler.views[ri], cfg.n_points, cfg.crop, cfg.n_sparse, rng,
                                     augment=augment, depth_noise_m=tcfg.depth_noise_m, shift_m=tcfg.shift_m,
                                     mask_morph_p=tcfg.mask_morph_p, color_jitter_p=tcfg.color_jitter_p))
        except DatasetError:
            continue
    return collate(samples)


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    if k <= 1 or ok.sum() < k:
        return x
    c = np.convolve(np.where(ok, x, 0.0), np.ones(k), mode="same")
    n = np.convolve(ok.astype(float), np.ones(k), mode="same")
    return np.where(n > 0, c / np.maximum(n, 1), np.nan)


def plot_loss(log_csv: Path, png: Path) -> None:
    """Loss curve (matplotlib Agg): correspondence CE and the optional pose term; label accuracy
    of the refine stage beside the accuracy of calling every point background (1 - fg fraction)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(log_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return

    def col(name: str) -> np.ndarray:
        return np.array([float(r.get(name) or "nan") for r in rows])

    steps = col("step")
    ce = col("ce") if "ce" in rows[0] else col("loss")
    k = max(1, len(rows) // 40)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(steps, ce, lw=0.5, alpha=0.35, color="C0")
    ax[0].plot(steps, _smooth(ce, k), lw=1.6, color="C0", label=f"correspondence CE (sum of terms), mean of {k}")
    pl = col("pose_loss_0") + col("pose_loss_1")
    if np.isfinite(pl).any():
        ax[0].plot(steps, _smooth(pl, k) * 10, lw=1.2, color="C3", label="WSVD soft-ADD (it. 0 + 1) x 10, radius units")
    ax[0].set_xlabel("step"); ax[0].legend(fontsize=8); ax[0].grid(alpha=0.3)
    ax[1].plot(steps, _smooth(col("acc_1"), k), color="C2", label="refine-stage argmax label accuracy")
    if "hit_1" in rows[0] and np.isfinite(col("hit_1")).any():
        ax[1].plot(steps, _smooth(col("hit_1"), k), color="C1", label="refine-stage argmax within the threshold (hit)")
        ax[1].plot(steps, _smooth(col("hit_0"), k), color="C4", lw=0.9, label="coarse-stage hit")
    ax[1].plot(steps, _smooth(1 - col("fg_frac"), k), color="grey", ls="--", label="all-background baseline (1 - fg fraction)")
    ax[1].set_xlabel("step"); ax[1].set_ylim(0, 1); ax[1].legend(fontsize=8); ax[1].grid(alpha=0.3)
    fig.suptitle(f"SinRef-6D training ({log_csv.parent.name})")
    fig.tight_layout()
    tmp = png.with_name(f".{png.stem}.tmp.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, png)


def _use_ddp() -> bool:
    """torchrun sets WORLD_SIZE; SINREF_DDP=1 forces the DDP path even for one process (tests)."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1 or os.environ.get("SINREF_DDP") == "1"


def _setup_ddp() -> tuple[int, int, torch.device, bool]:
    """(rank, world size, device, whether this call created the process group)."""
    cuda = torch.cuda.is_available() and os.environ.get("SINREF_TRAIN_CPU") != "1"
    if not _use_ddp():
        return 0, 1, torch.device("cuda" if cuda else "cpu"), False
    import torch.distributed as dist

    created = False
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if cuda else "gloo")
        created = True
    rank, world = dist.get_rank(), dist.get_world_size()
    if cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local), created
    return rank, world, torch.device("cpu"), created


def train(data: str | os.PathLike, config: str, out: str | os.PathLike, *, resume: str | os.PathLike | None = None,
          split: str | None = None, seed: int = 0, max_steps: int | None = None, max_minutes: float | None = None,
          batch_size: int | None = None, lr: float | None = None, checkpoint_every_s: float | None = None,
          pose_loss_weight: float | None = None, bg_weight: float | None = None, holdout_every: int = 0,
          init: str | os.PathLike | None = None, coarse_point_scale: float | None = None, threads: int | None = 2, max_instances: int | None = None, progress: bool = True,
          sampler: BopPairSampler | None = None, should_stop: Callable[[], bool] | None = None) -> dict:
    """Train ``config`` on the BOP dataset ``data``; returns the run summary (also in train_summary.json)."""
    if threads:
        torch.set_num_threads(threads)
    cfg = get_config(config)
    if coarse_point_scale is not None:  # saved in the checkpoint's model config
        cfg = dataclasses.replace(cfg, coarse_point_scale=float(coarse_point_scale))
    tcfg = TRAIN_CONFIGS.get(config, TrainConfig())
    over = {k: v for k, v in (("batch_size", batch_size), ("lr", lr), ("max_steps", max_steps),
                              ("checkpoint_every_s", checkpoint_every_s), ("pose_loss_weight", pose_loss_weight),
                              ("bg_weight", bg_weight)) if v is not None}
    tcfg = dataclasses.replace(tcfg, **over)
    rank, world, device, created_group = _setup_ddp()
    ddp = _use_ddp()
    out = Path(out)
    ckpt_dir = out / "checkpoint"
    torch.manual_seed(seed)
    net = SinRefNet(cfg).to(device)
    opt = torch.optim.Adam(net.parameters(), lr=tcfg.lr, betas=tcfg.betas, eps=tcfg.eps, weight_decay=tcfg.weight_decay)
    start_step, elapsed0 = 0, 0.0
    if resume is not None and init is not None:
        raise ModelError("give --resume (continue a run) or --init (fine-tune from weights), not both")
    if resume is not None:
        meta = read_meta(resume)
        if meta["model"].get("name") != cfg.name:
            raise ModelError(f"cannot resume: checkpoint {resume} is configuration {meta['model'].get('name')!r}, not {cfg.name!r}")
        loaded, _ = load_checkpoint(resume)
        load_state_into(net, loaded.state_dict(), f"checkpoint {resume}")
        load_optimizer(resume, opt)
        start_step = int(meta.get("train", {}).get("step", 0))
        elapsed0 = float(meta.get("train", {}).get("elapsed_s", 0.0))
    elif init is not None:  # weights only (fine-tuning): fresh optimiser, step 0, this run's schedule
        meta = read_meta(init)
        if meta["model"].get("name") != cfg.name:
            raise ModelError(f"cannot initialise from {init}: configuration {meta['model'].get('name')!r}, not {cfg.name!r}")
        loaded, _ = load_checkpoint(init)
        load_state_into(net, loaded.state_dict(), f"checkpoint {init}")
    model: torch.nn.Module = net
    if ddp:
        model = torch.nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None)
    keep = (lambda sid: not held_out_scene(sid, holdout_every)) if holdout_every else None
    sampler = sampler or BopPairSampler(data, split, max_instances=max_instances, progress=progress and rank == 0,
                                        scene_filter=keep)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    log_csv = out / "loss_log.csv"
    if rank == 0 and (resume is None or not log_csv.exists()):
        with open(log_csv, "w", newline="") as f:
            csv.writer(f).writerow(LOG_FIELDS)
    elif rank == 0:  # resuming: bring an older log to the current columns
        with open(log_csv, newline="") as f:
            old_rows = list(csv.DictReader(f))
        if old_rows and tuple(old_rows[0].keys()) != LOG_FIELDS:
            with open(log_csv, "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(LOG_FIELDS)
                for r in old_rows:
                    w.writerow([r.get(k, "") or "nan" for k in LOG_FIELDS])
    stop = {"flag": False}

    def _on_term(signum, frame):  # finish the step, checkpoint, exit cleanly
        stop["flag"] = True

    old = signal.signal(signal.SIGTERM, _on_term) if rank == 0 else None
    t_start = time.perf_counter()
    last_ckpt = t_start
    step = start_step
    recent: list[float] = []
    skipped = 0

    def _state() -> dict:
        return {"step": step, "seed": seed, "data": str(data), "split": sampler.split, "instances": len(sampler),
                "holdout_every": holdout_every, "init": str(init) if init is not None else None,
                "elapsed_s": elapsed0 + time.perf_counter() - t_start, "train_config": tcfg.to_dict(), "world_size": world,
                "recent_loss_mean": float(np.mean(recent[-50:])) if recent else None, "skipped_steps": skipped}

    try:
        from tqdm import tqdm
        bar = tqdm(total=tcfg.max_steps, initial=start_step, desc=f"train {cfg.name}", disable=not progress or rank != 0)
    except ImportError:  # pragma: no cover
        bar = None
    net.train()
    try:
        while step < tcfg.max_steps:
            if stop["flag"] or (should_stop and should_stop()):
                break
            if max_minutes is not None and time.perf_counter() - t_start > 60 * max_minutes:
                break
            rng = np.random.default_rng([seed, rank, step])
            batch = {k: v.to(device) for k, v in sample_batch(sampler, cfg, tcfg, rng, tcfg.batch_size).items()}
            for g in opt.param_groups:
                g["lr"] = tcfg.lr * lr_factor(step, tcfg.warmup_steps, tcfg.max_steps)
            gen = torch.Generator().manual_seed(int(rng.integers(2**31)))
            # through model(...) so that DDP's backward hooks average the gradients across ranks
            loss, metrics = model(batch, tcfg.rot_noise_deg, tcfg.trans_noise, gen, tcfg.pose_loss_weight, tcfg.bg_weight)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            gnorm = torch.nn.utils.clip_grad_norm_(net.parameters(), tcfg.grad_clip or float("inf"))
            if torch.isfinite(gnorm):
                opt.step()
            else:  # a degenerate SVD can give a non-finite gradient: skip the update, keep training
                metrics["skipped"] = 1.0
                skipped += 1
            step += 1
            recent.append(metrics["loss"])
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{np.mean(recent[-20:]):.3f}", acc=f"{metrics['acc_0']:.2f}")
            if rank == 0 and (step % tcfg.log_every == 0 or step == 1):
                row = dict(metrics, step=step, lr=opt.param_groups[0]["lr"], elapsed_s=elapsed0 + time.perf_counter() - t_start)
                with open(log_csv, "a", newline="") as f:
                    csv.writer(f).writerow([f"{row.get(k, float('nan')):.6g}" if k != "step" else row[k] for k in LOG_FIELDS])
            if rank == 0 and time.perf_counter() - last_ckpt > tcfg.checkpoint_every_s:
                save_checkpoint(ckpt_dir, net, _state(), opt)
                plot_loss(log_csv, out / "loss_curve.png")
                last_ckpt = time.perf_counter()
    finally:
        if bar is not None:
            bar.close()
        if rank == 0:
            if old is not None:
                signal.signal(signal.SIGTERM, old)
            if step > start_step:
                save_checkpoint(ckpt_dir, net, _state(), opt)
                plot_loss(log_csv, out / "loss_curve.png")
                atomic_write_json(out / "train_summary.json", _state() | {"model": cfg.to_dict()})
        if created_group:
            import torch.distributed as dist

            dist.destroy_process_group()
    return _state()
