"""``sinref bench annotate``: the annotator on the bench objects in the sim cell (see
:mod:`sinref_app.bench.annotate`); prints the numbers as JSON plus a per-run table."""

from __future__ import annotations

import argparse

from sinref_app.cli.common import add_estimator_option


def register_bench(bsub: argparse._SubParsersAction) -> None:
    p = bsub.add_parser("annotate", help="annotator: proposal error, simulated presses, time per press/proposal, pose recall")
    p.add_argument("--objects", default="ycb,lm", help="object tokens (default: the bench preset, ycb,lm)")
    p.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    p.add_argument("--queries", type=int, default=2, help="query views per object and seed for the pose recall")
    p.add_argument("--scale", type=float, default=1.0, help="image scale of the sim camera (1.0 = 640x480)")
    add_estimator_option(p)
    p.add_argument("--preview", action="store_true", help="also time the Open3D 3-D preview render per press")
    p.add_argument("--widget", action="store_true",
                   help="send the presses as key events to the annotator widget (offscreen Qt): press time = key to"
                        " updated image view, preview time = its 3-D preview")
    p.add_argument("--teach-flow", action="store_true",
                   help="measure through the app's own teach flow (the window's teach view on the sim cell, looking"
                        " again while the object is cut off): presses, views, border contact; no pose recall")
    p.add_argument("--json", default=None, help="write the summary and the runs to this JSON file")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from tqdm import tqdm

    from sinref_app.bench.annotate import run_benchmark, summarise
    from sinref_app.cli.common import check_output_path, print_json
    from sinref_app.errors import InputError

    check_output_path(args.json, what="--json")

    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError as e:
        raise InputError(f"--seeds must be comma-separated integers: {e}") from e
    if args.teach_flow:
        return _teach_flow(args, seeds)
    runs = run_benchmark([t for t in args.objects.split(",") if t], seeds, queries=args.queries, scale=args.scale,
                         estimator_name=args.estimator, preview=args.preview, widget=args.widget,
                         progress=lambda total: tqdm(total=total, desc="annotate", unit="object"))
    print(f"{'object':24s} seed presses  proposal err pos/size/yaw   final   proposal  press(med)  ADD/d annot | gt")
    for r in runs:
        if not r.ok:
            print(f"{r.name:24s} {r.seed:4d}  FAILED: {r.reason}")
            continue
        pe, fe = r.proposal_error, r.final_error
        pm = 1000 * sorted(r.press_s)[len(r.press_s) // 2] if r.press_s else 0.0
        fmt = lambda v: " ".join("inf" if x == float("inf") else f"{x:.3f}" for x in v)  # noqa: E731
        print(f"{r.name:24s} {r.seed:4d} {r.presses:7d}  {pe['pos_mm']:5.1f} {pe['size_mm']:5.1f} {pe['yaw_deg']:5.1f}"
              f"  {'ok ' if r.within else 'NO '} {1000 * r.proposal_s:7.1f} ms {pm:7.1f} ms   {fmt(r.add_annot)} | {fmt(r.add_gt)}")
    summary = summarise(runs)
    print_json(summary)
    if args.json:
        from sinref_app.io.atomic import atomic_write_json

        atomic_write_json(args.json, {"summary": summary, "runs": [asdict(r) for r in runs]})
    return 0


def _teach_flow(args: argparse.Namespace, seeds: list[int]) -> int:
    from dataclasses import asdict

    from tqdm import tqdm

    from sinref_app.bench.annotate import run_teach_flow, summarise_teach_flow
    from sinref_app.cli.common import print_json

    runs = run_teach_flow([t for t in args.objects.split(",") if t], seeds, scale=args.scale,
                          progress=lambda total: tqdm(total=total, desc="teach flow", unit="object"))
    print(f"{'object':24s} seed looks presses  proposal size (mm)   border px / corners out  within")
    for r in runs:
        if not r.ok:
            print(f"{r.name:24s} {r.seed:4d}  FAILED: {r.reason}")
            continue
        print(f"{r.name:24s} {r.seed:4d} {r.looks:5d} {r.presses:7d}  {str(r.size_mm):20s} {r.border_px:6d} / "
              f"{r.corners_out:d}            {'ok' if r.within else 'NO'}")
    summary = summarise_teach_flow(runs)
    print_json(summary)
    if args.json:
        from sinref_app.io.atomic import atomic_write_json

        atomic_write_json(args.json, {"summary": summary, "runs": [asdict(r) for r in runs]})
    return 0
