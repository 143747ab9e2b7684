"""``sinref grasp-all``: pick every onboarded object into the bin — measured trials on the simulated
cell (``--sim``), or one scene at a real cell, through the same flows (:mod:`sinref_app.app`).

Simulated trials (``--sim --trials N --seed S --placement planar|non-planar --planner paper|pose|both``):
the graspable objects (:data:`sinref_app.drivers.sim.trials.GRASPABLE`) are onboarded once each
through the annotator on the board (the teach flow, its simulated operator); then each trial lays
out 2-3 of them plus 0-2 distractors from the seed and runs :func:`sinref_app.app.grasp_all.run_grasp_all`
with their references. A trial counts only if every target ends in the bin. Failures are classified
with the simulator's ground truth (scoring only; the flow never sees it). ``--planner both`` runs
every scene with each planner (the same scene, laid out again). Ctrl-C keeps the finished trials.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from sinref_app.cli.common import add_estimator_option
from sinref_app.errors import InputError, SafetyViolation


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("grasp-all", help="pick every onboarded object into the bin: simulated trials (--sim) or a real cell")
    p.add_argument("--sim", action="store_true", help="measured trials on the simulated cell")
    p.add_argument("--trials", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="seed of the trial scenes")
    p.add_argument("--placement", choices=("planar", "non-planar"), default="planar")
    p.add_argument("--planner", choices=("paper", "pose", "both"), default="paper")
    add_estimator_option(p)
    p.add_argument("--scale", type=float, default=1.0, help="sim camera image scale (1.0 = 640x480)")
    p.add_argument("--json", default=None, help="write the full report here")
    p.add_argument("--out", default="grasp_all_out", help="folder for the references taught in the sim trials")
    p.add_argument("--camera", default=None, help="real cell: camera URL")
    p.add_argument("--robot", default=None, help="real cell: robot URL")
    p.add_argument("--gripper", default=None, help="real cell: gripper URL")
    p.add_argument("--handeye", default=None, help="hand-eye calibration file (T_cam2flange)")
    p.add_argument("--tcp", default=None, help="TCP calibration file (T_flange2tool)")
    p.add_argument("--references", default=None, help="real cell: folder of reference records (one sub-folder each)")
    p.add_argument("--bin", default=None, help="real cell: TCP position x,y,z (m, base frame) above the bin")
    p.add_argument("--workspace", default=None, help="real cell: workspace box lo_x,lo_y,lo_z,hi_x,hi_y,hi_z (m)")
    p.add_argument("--find-view", default=None,
                   help="real cell: JSON file with the find view's flange pose (4x4, m, base frame)")
    p.add_argument("--extra-views", default=None,
                   help="real cell: JSON file with a list of flange poses (4x4, m) for a second look when the find "
                        "view leaves an object unpicked")
    p.add_argument("--look-again", choices=("on", "off"), default="on",
                   help="look again the way an object was taught before grasping a doubtful pose (default on)")
    p.add_argument("--fuse-views", choices=("on", "off"), default="on",
                   help="fuse the views of a pick cycle for the planner and look at what no view explained (default on)")
    p.add_argument("--confirm", action="store_true", help="allow every motion without asking (sim trials need it)")
    p.set_defaults(func=run)


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        raise InputError(f"{what} must be {n} comma-separated numbers, got {text!r}") from None
    if len(v) != n:
        raise InputError(f"{what} needs {n} numbers, got {len(v)}")
    return v


def _poses(path: str, what: str, *, one: bool = False):
    """4x4 rigid poses (m) from a JSON file: one matrix, or a list of them."""
    import json

    from sinref_app.geometry.transforms import check_T

    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        raise InputError(f"{what}: cannot read {path}: {e}") from None
    mats = [data] if one else data
    try:
        out = [check_T(np.asarray(m, float), atol=1e-4) for m in mats]
    except Exception as e:  # wrong shape, not rigid, not numbers
        raise InputError(f"{what}: {path} must hold {'a 4x4 rigid pose' if one else 'a list of 4x4 rigid poses'} ({e})") from None
    return out[0] if one else out


def run(args: argparse.Namespace) -> int:
    from sinref_app.app.estimators import check_estimator_name
    from sinref_app.cli.common import check_output_path

    # refused before anything moves: a report that cannot be written would be lost after the run
    check_output_path(args.json, suffixes=(".json",), what="--json")
    check_estimator_name(args.estimator)
    if args.sim:
        check_output_path(args.out, folder=True, what="--out")
        return run_sim_trials(args)
    return run_real(args)


# ---------------------------------------------------------------------------------------------- real cell

def _ask(req) -> bool:
    print(f"about to: {req.describe()}", file=sys.stderr)
    try:
        return input("move? [y/N] ").strip().lower() in ("y", "yes")
    except EOFError:
        return False


def run_real(args: argparse.Namespace) -> int:
    from sinref_app.app.cell import CellSession
    from sinref_app.app.grasp_all import run_grasp_all
    from sinref_app.cli.common import print_json
    from sinref_app.io.reference import load_reference

    if not (args.camera and args.robot and args.gripper):
        raise InputError("a real cell needs --camera, --robot and --gripper URLs (or --sim for the simulated trials)")
    if not args.references:
        raise InputError("--references FOLDER (the onboarded objects' records) is required at a real cell")
    bin_drop = _floats(args.bin, 3, "--bin") if args.bin else None  # checked before anything opens
    find_view = _poses(args.find_view, "--find-view", one=True) if args.find_view else None
    extra_views = _poses(args.extra_views, "--extra-views") if args.extra_views else None
    limits = None
    if args.workspace:
        from sinref_app.drivers.safety import Box, SafetyLimits

        w = _floats(args.workspace, 6, "--workspace")
        limits = SafetyLimits(workspace=Box(tuple(w[:3]), tuple(w[3:]), "cell"))
    folder = Path(args.references)
    if not folder.is_dir():
        raise InputError(f"references folder not found: {folder}")
    refs = {d.name: load_reference(d) for d in sorted(folder.iterdir()) if (d / "record.json").is_file()}
    if not refs:
        raise InputError(f"no reference records (*/record.json) in {folder}")
    session = CellSession.open(args.camera, args.robot, args.gripper, limits=limits,
                               confirm=None if args.confirm else _ask, assume_yes=args.confirm,
                               handeye=args.handeye, tcp=args.tcp,
                               bin_drop=bin_drop, find_view=find_view, extra_views=extra_views)
    try:
        report = run_grasp_all(session, refs, planner="paper" if args.planner == "both" else args.planner,
                               estimator=args.estimator, look_policy=look_policy_from(args),
                               fuse_views=args.fuse_views == "on",
                               progress=lambda f, m: print(f"[{f:4.0%}] {m}", file=sys.stderr))
    except KeyboardInterrupt:
        session.stop("Ctrl-C")
        raise
    finally:
        session.close()
    out = report.to_json()
    if args.json:
        from sinref_app.io.atomic import atomic_write_json

        atomic_write_json(args.json, out)
    print_json(out)
    return 0 if report.placed == len(refs) else 1


# ---------------------------------------------------------------------------------------------- sim trials

def onboard_pool(session, scene, pool: list[str], out_dir: Path, progress=None) -> tuple[dict, dict, list[dict]]:
    """Teach every pool object once (alone in the cell, on the board, through the same teach flow
    as the window, with the simulated operator); returns (references, T_ref2model for scoring,
    per-object teach log). ``scene``: the cell's scene control."""
    from sinref_app.annotation.sim_operator import SceneOperator
    from sinref_app.app.teach import teach_object
    from sinref_app.geometry.transforms import invert_T

    refs, ref2model, log = {}, {}, []
    for name in pool:
        scene.place_alone(name)
        t = time.perf_counter()
        res = teach_object(session, name, out_dir=out_dir, staging=scene, operator=SceneOperator(scene, name))
        entry = {"name": name, "ok": res.ok, "reason": res.reason, "presses": res.presses,
                 "seconds": round(time.perf_counter() - t, 2), "stand_ins": res.stand_ins}
        if res.ok:
            refs[name] = res.record
            # the reference's object frame in the model frame, from the teach frame's truth (scoring only)
            T_cam2world = scene.last_T_cam2world()
            ref2model[name] = invert_T(scene.staged_pose(name)) @ T_cam2world @ np.asarray(res.record.T_obj2cam, float)
        log.append(entry)
        if progress is not None:
            progress(entry)
    scene.clear_objects()
    return refs, ref2model, log


def look_policy_from(args: argparse.Namespace):
    """``--look-again on|off`` as the flow's :class:`~sinref_app.app.look_again.LookAgainPolicy`
    (None: never look again)."""
    from sinref_app.app.look_again import LookAgainPolicy

    return LookAgainPolicy() if getattr(args, "look_again", "on") == "on" else None


def run_trial(session, scene, trial, refs: dict, ref2model: dict, planner: str, estimator, vertices: dict,
              look_policy, fuse_views: bool = True) -> dict:
    """One trial scene with one planner; returns its scored record (ground truth from the cell's
    control channel; the flow never sees it). ``look_policy``: the flow's look-again policy (None:
    never look again, ``--look-again off``)."""
    from sinref_app.app.grasp_all import run_grasp_all
    from sinref_app.drivers.sim.trials import box_pose_error, classify
    from sinref_app.metrics.masks import mask_iou

    trefs = {n: refs[n] for n in trial.targets if n in refs}
    last: dict[str, dict] = {}
    seen: dict[str, list[dict]] = {}  # every find's scoring of each object, in order

    def verts(name: str):
        if name not in vertices:
            vertices[name] = scene.model_vertices(name)
        return vertices[name]

    def on_find(fr) -> None:  # scoring only: compare each find with the truth of that frame
        from sinref_app.drivers.sim.trials import surface_error

        for o in fr.objects:
            truth = scene.truth_visible_mask(o.name)
            d = {"iou": mask_iou(o.mask, truth) if o.found else None, "pose_err": None, "adds": None}
            if o.T_obj2base is not None:
                T_gt = scene.object_pose(o.name)
                d["pose_err"] = box_pose_error(o.T_obj2base, T_gt, ref2model[o.name], refs[o.name].box_center_m)
                V = verts(o.name)
                d["adds"] = surface_error(o.T_obj2base, T_gt, ref2model[o.name], V)
                d["rot_adds"] = surface_error(o.T_obj2base, T_gt, ref2model[o.name], V, centred=True)
            d["gap_deg"] = o.gap_deg
            d["view"] = fr.view
            last[o.name] = d
            seen.setdefault(o.name, []).append(d)

    if session.robot.fault is not None:  # whatever the last trial left latched is cleared first
        session.recover_fault()
    t = time.perf_counter()
    report = run_grasp_all(session, trefs, planner=planner, estimator=estimator, on_find=on_find,
                           look_policy=look_policy, fuse_views=fuse_views)
    seconds = time.perf_counter() - t
    present = set(scene.object_names())
    others_in_bin = any(scene.in_bin(o.name) for o in trial.objects if o.role != "target" and o.name in present)
    objs = []
    for o in report.objects:
        inb = scene.in_bin(o.name)
        info = last.get(o.name, {})
        cls = classify(o.outcome, in_bin=inb, found_iou=info.get("iou"), pose_err=info.get("pose_err"),
                       wrong_object_in_bin=others_in_bin, rotation_surface_err=info.get("rot_adds"))
        pe = info.get("pose_err")
        objs.append({"name": o.name, "kind": next(x.kind for x in trial.objects if x.name == o.name),
                     "outcome": o.outcome, "reason": o.reason, "attempts": o.attempts, "in_bin": inb,
                     "failure": cls, "score": round(float(o.score), 3),
                     "mask_iou": None if info.get("iou") is None else round(info["iou"], 3),
                     "centre_err_mm": None if pe is None else round(pe[0] * 1000, 1),
                     "axis_err_deg": None if pe is None else round(pe[1], 1),
                     "adds_mm": None if info.get("adds") is None else round(info["adds"] * 1000, 1),
                     "rot_adds_mm": None if info.get("rot_adds") is None else round(info["rot_adds"] * 1000, 1),
                     "view": o.view, "history": o.history, "looks": o.looks, "grip_mm": o.grip_mm,
                     "expected_mm": o.expected_mm, "grip_check": o.grip_check, "finds": [_brief(x) for x in seen.get(o.name, [])]})
    return {"trial": trial.index, "planner": planner, "placement": trial.placement, "success": all(o["in_bin"] for o in objs),
            "objects": objs, "distractors": [o.name for o in trial.objects if o.role == "distractor"],
            "finds": report.finds, "seconds": round(seconds, 2), "stopped": report.stopped,
            "looks": [r.to_json() for r in report.looks], "looks_around": report.looks_around}


def _brief(d: dict) -> dict:
    """One find's scoring of one object, for the trial JSON: the view it was taken from (-1: a look
    again), the viewpoint gap (deg), the pose error (box centre mm, axis deg) and ADD-S (mm)."""
    pe = d.get("pose_err")
    return {"view": d.get("view"), "gap_deg": None if d.get("gap_deg") is None else round(float(d["gap_deg"]), 1),
            "iou": None if d.get("iou") is None else round(float(d["iou"]), 3),
            "centre_err_mm": None if pe is None else round(pe[0] * 1000, 1),
            "axis_err_deg": None if pe is None else round(pe[1], 1),
            "adds_mm": None if d.get("adds") is None else round(d["adds"] * 1000, 1)}


def summarise(records: list[dict], planner: str) -> dict:
    from sinref_app.drivers.sim.trials import FAILURE_CLASSES

    rs = [r for r in records if r["planner"] == planner]
    objs = [o for r in rs for o in r["objects"]]
    fails = {c: 0 for c in FAILURE_CLASSES}
    for o in objs:
        if o["failure"]:
            fails[o["failure"]] += 1
    return {"planner": planner, "trials": len(rs), "trial_success": sum(r["success"] for r in rs),
            "trial_success_rate": (sum(r["success"] for r in rs) / len(rs)) if rs else 0.0,
            "objects": len(objs), "picked": sum(o["in_bin"] for o in objs),
            "pick_rate": (sum(o["in_bin"] for o in objs) / len(objs)) if objs else 0.0,
            "failures": fails, "median_trial_s": float(np.median([r["seconds"] for r in rs])) if rs else 0.0}


def run_sim_trials(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from sinref_app.app.cell import CellSession
    from sinref_app.app.find import _estimator
    from sinref_app.drivers.registry import scene_for
    from sinref_app.drivers.sim.process import close_cell_process

    if not args.confirm:
        raise SafetyViolation("the simulated trials move the (simulated) arm without asking: pass --confirm")
    if args.trials < 1:
        raise InputError("--trials must be at least 1")
    if not 0.25 <= args.scale <= 1.0:
        raise InputError("--scale must be in [0.25, 1]")
    planners = ("paper", "pose") if args.planner == "both" else (args.planner,)
    url = f"sim://grasp-trials-{args.seed}?objects=none&board=1&scale={args.scale:g}&seed={args.seed}"
    # the trials run the product's drivers (HSES, Modbus TCP, the RGB-D stream) against the sim
    # cell's process; unattended, so the flow clears latched faults itself (auto_recover)
    session = CellSession.open(url, url, url, assume_yes=True, auto_recover=True)
    scene = scene_for(session.requested_urls)
    assert scene is not None
    est = _estimator(args.estimator)
    look = look_policy_from(args)
    records: list[dict] = []
    t0 = time.perf_counter()
    out: dict = {"command": " ".join(sys.argv), "seed": args.seed, "placement": args.placement, "scale": args.scale,
                 "estimator": args.estimator, "look_again": args.look_again, "fuse_views": args.fuse_views,
                 "stand_ins": list(session.stand_ins),
                 "device_urls": dict(session.urls), "requested_urls": dict(session.requested_urls)}
    interrupted = False
    try:
        pool = scene.pool_names("graspable")
        bar = tqdm(total=len(pool), desc="onboard", file=sys.stderr, leave=False)
        refs, ref2model, log = onboard_pool(session, scene, pool, Path(args.out) / "references",
                                            progress=lambda e: bar.update(1))
        bar.close()
        out["onboarding"] = log
        for e in log:
            for s in e["stand_ins"]:
                if s not in out["stand_ins"]:
                    out["stand_ins"].append(s)
        teach_s = time.perf_counter() - t0
        out["onboard_seconds"] = round(teach_s, 1)
        print(f"onboarded {len(refs)}/{len(pool)} objects in {teach_s:.0f} s", file=sys.stderr)
        avail = [n for n in pool if n in refs]
        vertices: dict = {}
        bar = tqdm(total=args.trials * len(planners), desc=f"trials ({args.placement})", file=sys.stderr)
        for i in range(args.trials):
            for planner in planners:
                trial = scene.setup_trial(i, args.seed, args.placement, avail)
                rec = run_trial(session, scene, trial, refs, ref2model, planner, est, vertices, look_policy=look,
                                fuse_views=args.fuse_views == "on")
                records.append(rec)
                if args.json:  # after every trial: a killed run keeps what it did
                    _write(args.json, out, records, planners, t0, partial=True)
                bar.update(1)
                bar.set_postfix({p: f"{summarise(records, p)['trial_success']}/{summarise(records, p)['trials']}" for p in planners})
        bar.close()
    except KeyboardInterrupt:
        interrupted = True
        session.stop("Ctrl-C")
        print("\ninterrupted: keeping the finished trials", file=sys.stderr)
    finally:
        session.close()
        close_cell_process(url)
    _write(args.json, out, records, planners, t0, partial=interrupted)
    _print_summary(out, planners)
    return 130 if interrupted else 0


def _write(path, out: dict, records: list, planners, t0: float, *, partial: bool) -> None:
    out["trials"] = records
    out["summary"] = [summarise(records, p) for p in planners]
    out["seconds"] = round(time.perf_counter() - t0, 1)
    out["interrupted"] = partial
    if path:
        from sinref_app.io.atomic import atomic_write_json

        atomic_write_json(path, out)


def _print_summary(out: dict, planners) -> None:
    print(f"grasp-all, simulated cell, {out['placement']} placements, seed {out['seed']}, image scale {out['scale']:g}")
    for s in out["summary"]:
        print(f"  planner {s['planner']:<5}: trials {s['trial_success']}/{s['trials']} = {100 * s['trial_success_rate']:.1f} %,"
              f" objects {s['picked']}/{s['objects']} = {100 * s['pick_rate']:.1f} %, median {s['median_trial_s']:.1f} s per trial")
        print("    failures: " + ", ".join(f"{k} {v}" for k, v in s["failures"].items()))
    for r in out["trials"]:
        for o in r["objects"]:
            if o["failure"]:
                print(f"  trial {r['trial']:3d} [{r['planner']}] {o['name']} ({o['kind']}): {o['failure']} — {o['outcome']}: {o['reason']}"
                      f" (score {o['score']}, mask IoU {o['mask_iou']}, centre {o['centre_err_mm']} mm, axis {o['axis_err_deg']} deg,"
                      f" ADD-S {o.get('adds_mm')} mm, view {o.get('view')})")
    if out.get("stand_ins"):
        print("  stand-ins: " + "; ".join(out["stand_ins"]))
    sys.stdout.flush()
