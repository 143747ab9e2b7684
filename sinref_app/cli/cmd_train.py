"""``sinref train``: train the learned SinRef-6D network on a BOP dataset.

Examples::

    sinref train --data data/train --config cpu-small --out runs/cpu-small
    sinref train --data data/train --config cpu-small --out runs/cpu-small --resume runs/cpu-small/checkpoint
    sinref train --data data/train --holdout-every 10 --bg-weight 0.1 --out runs/cpu-small  # scenes 9, 19, ... held out
    sinref train --diagnose --data data/train --holdout-every 10 --weights assets/weights/cpu-small --pairs 64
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
    p.add_argument("--diagnose", action="store_true",
                   help="do not train: print the correspondence diagnostics of --weights on pairs of --data"
                        " (the held-out scenes with --holdout-every)")
    p.add_argument("--weights", default=None, help="--diagnose: checkpoint folder [default: the shipped cpu-small]")
    p.add_argument("--pairs", type=int, default=64, help="--diagnose: number of pairs [default 64]")
    p.add_argument("--min-scene", type=int, default=0, help="--diagnose: only scenes with id >= this")
    p.add_argument("--json", default=None, help="--diagnose: also write the numbers to this JSON file")
    p.add_argument("--holdout-every", type=int, default=0,
                   help="hold out scenes N-1, 2N-1, ...: training skips them, --diagnose uses only them [default 0: none]")
    p.add_argument("--init", default=None, help="initialise the weights from this checkpoint (fresh optimiser and schedule)")
    p.add_argument("--coarse-point-scale", type=float, default=None,
                   help="weight of the Point-SSM features in the coarse stage [default 1: published; 0: image + geometry only]")
    p.add_argument("--bg-weight", type=float, default=None,
                   help="class weight of the background slot in the correspondence CE [default 1: published]")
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
    from sinref_app.cli.common import check_output_path

    if args.diagnose:
        check_output_path(args.json, what="--json")
        return _diagnose(args)
    check_output_path(args.out, folder=True, what="--out")
    from sinref_app.model.train import train

    s = train(args.data, args.config, args.out, resume=args.resume, split=args.split, seed=args.seed,
              max_steps=args.steps, max_minutes=args.minutes, batch_size=args.batch_size, lr=args.lr,
              checkpoint_every_s=args.checkpoint_every, pose_loss_weight=args.pose_loss_weight,
              bg_weight=args.bg_weight, holdout_every=args.holdout_every, init=args.init,
              coarse_point_scale=args.coarse_point_scale,
              threads=args.threads, max_instances=args.max_instances,
              progress=not args.no_progress)
    print(f"trained {s['step']} steps in {s['elapsed_s']:.0f} s; recent mean loss {s['recent_loss_mean']};"
          f" checkpoint in {args.out}/checkpoint")
    return 0


def _diagnose(args) -> int:
    import torch

    from sinref_app.io.atomic import atomic_write_json
    from sinref_app.model.data import BopPairSampler, held_out_scene
    from sinref_app.model.diagnose import diagnose, format_report
    from sinref_app.model.estimator import load_network

    if args.threads:
        torch.set_num_threads(args.threads)
    net, path = load_network(args.weights)
    every, lo = args.holdout_every, args.min_scene
    sampler = BopPairSampler(args.data, args.split, max_instances=args.max_instances, progress=not args.no_progress,
                             scene_filter=lambda sid: sid >= lo and (not every or held_out_scene(sid, every)))
    res = diagnose(net, sampler, n_pairs=args.pairs, seed=args.seed)
    print(f"weights {path}; data {args.data} ({sampler.split}, {len(sampler)} instances"
          f"{f', held-out scenes (id % {every} == {every - 1})' if every else ''}{f', scene id >= {lo}' if lo else ''})")
    print(format_report(res))
    if args.json:
        atomic_write_json(args.json, {"weights": path, "data": str(args.data), "holdout_every": every, "min_scene": lo,
                                      "pairs": args.pairs, "seed": args.seed, "stages": res})
    return 0
