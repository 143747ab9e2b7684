"""``sinref train``: train the learned SinRef-6D network on a BOP dataset.

Examples::

    sinref train --data data/train --config cpu-small --out runs/cpu-small
    sinref train --data data/train --config cpu-small --out runs/cpu-small --resume runs/cpu-small/checkpoint
    torchrun --nproc_per_node=4 -m sinref_app train --data data/train --config paper --out runs/paper

Writes ``OUT/checkpoint/`` (model.safetensors + config.json, loadable with
``--estimator sinref --weights OUT/checkpoint``), ``loss_log.csv``, ``loss_curve.png`` and
``train_summary.json``. SIGTERM or Ctrl-C stops after the current step and saves a checkpoint.
"""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train the learned SinRef-6D network on a BOP dataset",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="BOP dataset root (scenes under train_pbr/, train/ or test/)")
    p.add_argument("--config", default="cpu-small", help="model configuration: cpu-small, paper (or tiny)")
    p.add_argument("--out", default="runs/sinref", help="output folder")
    p.add_argument("--resume", default=None, help="checkpoint folder to resume from (weights + optimizer + step)")
    p.add_argument("--split", default=None, help="split folder [default: train_pbr, train or test, first found]")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="total optimiser steps [default from the configuration]")
    p.add_argument("--minutes", type=float, default=None, help="stop after this many minutes (then checkpoint)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--checkpoint-every", type=float, default=None, help="seconds between checkpoints [default 180]")
    p.add_argument("--pose-loss-weight", type=float, default=None,
                   help="weight of the optional WSVD soft-ADD loss term [default 0: the published loss only]")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads per process")
    p.add_argument("--max-instances", type=int, default=None, help="load at most this many instances")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=run)


def run(args) -> int:
    from sinref_app.model.train import train

    s = train(args.data, args.config, args.out, resume=args.resume, split=args.split, seed=args.seed,
              max_steps=args.steps, max_minutes=args.minutes, batch_size=args.batch_size, lr=args.lr,
              checkpoint_every_s=args.checkpoint_every, pose_loss_weight=args.pose_loss_weight,
              threads=args.threads, max_instances=args.max_instances,
              progress=not args.no_progress)
    print(f"trained {s['step']} steps in {s['elapsed_s']:.0f} s; recent mean loss {s['recent_loss_mean']};"
          f" checkpoint in {args.out}/checkpoint")
    return 0
