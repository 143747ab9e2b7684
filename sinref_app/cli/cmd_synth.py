"""``sinref synth``: generate a synthetic BOP dataset in the simulated cell (pybullet).

Examples::

    sinref synth --preset bench --out data/bench              # the standard benchmark set (seed 2026)
    sinref synth --objects ycb lm pybullet --out data/train --scenes 200 --seed 1 --split train
    sinref synth --objects my_part.ply --out data/mine --scenes 20 --seed 3 --split test
    sinref synth --objects ../shared/data/objects/ycb --out data/ycb --scenes 5   # a folder of object subfolders

A mesh folder may be flat (``*.obj``/``*.ply``), hold one subfolder per object (``<name>/textured.obj``,
``<name>/*.obj|*.ply``) or be a BOP models folder (``models/obj_*.ply``, millimetres); the command says
what it found and in which units it reads each mesh (``--mesh-units`` to set them).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser("synth", help="generate synthetic BOP data in the simulated cell",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=None,
                   help="ycb, lm, pybullet, all, ycb:<name>, lm:<id>, or mesh files/folders (.obj/.ply)"
                        " [default: ycb lm pybullet; bench: ycb lm]")
    p.add_argument("--mesh-units", choices=("auto", "m", "mm"), default="auto",
                   help="units of user meshes [auto: mm when the bounding box is over 5 units; BOP models are mm]")
    p.add_argument("--out", required=True, type=Path, help="dataset root folder")
    p.add_argument("--scenes", type=int, default=10, help="number of scenes (ignored by --preset bench)")
    p.add_argument("--frames", type=int, default=8, help="frames per scene")
    p.add_argument("--seed", type=int, default=None, help="random seed [default 0; bench: 2026]")
    p.add_argument("--split", choices=("train", "test"), default=None, help="[default train; bench: test]")
    p.add_argument("--preset", choices=("bench",), default=None, help="the standard benchmark set")
    p.add_argument("--workers", type=int, default=None, help="worker processes [default: min(2, CPUs)]")
    p.add_argument("--image-scale", type=float, default=1.0, help="render at this fraction of 640x480")
    p.add_argument("--no-board", action="store_true", help="no ChArUco board on the table")
    p.add_argument("--force", action="store_true", help="replace a non-empty --out (old folder kept as .bak)")
    p.add_argument("--nonplanar", type=float, default=0.3, help="fraction of non-planar target placements")
    p.add_argument("--clutter", type=float, default=0.5, help="0 = well separated ... 1 = touching (more occlusion)")
    p.set_defaults(func=run)


def run(args) -> int:
    from sinref_app.cli.common import check_output_path
    from sinref_app.sim.generate import SynthConfig, check_out_dir, default_workers, generate_replacing
    from sinref_app.sim.objects import resolve_objects

    check_output_path(args.out, folder=True, what="--out")
    check_out_dir(args.out, force=args.force)  # before the meshes are read
    bench = args.preset == "bench"
    tokens = args.objects or (["ycb", "lm"] if bench else ["ycb", "lm", "pybullet"])
    cfg = SynthConfig(
        out=args.out, objects=tuple(resolve_objects(tokens, units=args.mesh_units, log=print)), scenes=args.scenes,
        seed=args.seed if args.seed is not None else (2026 if bench else 0),
        split=args.split or ("test" if bench else "train"), preset=args.preset, frames=args.frames,
        image_scale=args.image_scale, workers=args.workers or default_workers(), board=not args.no_board,
        nonplanar_fraction=args.nonplanar, clutter=args.clutter,
    )
    res, bak = generate_replacing(cfg, force=args.force)  # built beside --out, swapped in when complete
    if bak is not None:
        print(f"kept the previous dataset as {bak}")
    n_obj = len({d["obj_id"] for d in res.instances})
    print(f"wrote {res.frames} frames in {res.scenes} scenes ({len(res.instances)} annotated instances,"
          f" {n_obj} objects) to {res.root}")
    print(f"generation speed: {res.frames_per_s:.2f} frames/s with {res.workers} worker(s)"
          f" ({res.seconds:.1f} s; models written in {res.load_seconds:.1f} s);"
          f" {res.steady_frames_per_s:.2f} frames/s once warm; {res.cpu_frames_per_s(2):.2f} frames/s on 2 dedicated"
          f" cores (from CPU time)")
    return 0
