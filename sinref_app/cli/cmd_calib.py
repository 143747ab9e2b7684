"""``sinref calib board|detect|intrinsics|handeye|tcp``: calibration from the command line.

Every sub-command prints its residuals; ``--out`` writes a versioned calibration file (an existing
one is kept as ``.bak``), ``--json`` writes the full result with residuals. Bad inputs end with a
one-line error and exit code 2 (``CalibrationError`` / ``InputError`` from the calibration package).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from sinref_app.errors import CorruptFileError, InputError, MissingFileError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calib", help="ChArUco boards, camera intrinsics, hand-eye and TCP calibration")
    cs = p.add_subparsers(dest="calib", metavar="STEP")
    cs.required = True

    def board_arg(q, required=True):
        q.add_argument("--board", required=required, default=None if required else "opencv_tutorial_5x7",
                       help="shipped board name (see `sinref calib board --list`) or a board JSON file")

    b = cs.add_parser("board", help="write a printable board (PDF or PNG) at true scale")
    b.add_argument("--board", default="sinref_a4_5x7", help="shipped board name or board JSON file")
    b.add_argument("--out", help="output .pdf or .png")
    b.add_argument("--dpi", type=float, default=300.0)
    b.add_argument("--margin-mm", type=float, default=10.0)
    b.add_argument("--list", action="store_true", help="list the shipped boards and exit")
    b.set_defaults(func=run_board)

    d = cs.add_parser("detect", help="detect the board in images; with intrinsics also the pose and reprojection error")
    d.add_argument("images", help="image file or folder")
    board_arg(d)
    d.add_argument("--intrinsics", help="camera file (SinRef calibration JSON, intrinsics JSON or OpenCV YAML)")
    d.add_argument("--draw", help="folder for images with the detection and board axes drawn")
    d.add_argument("--min-corners", type=int, default=6)
    d.add_argument("--json", help="write the per-image results here")
    d.set_defaults(func=run_detect)

    i = cs.add_parser("intrinsics", help="calibrate camera intrinsics from board views")
    i.add_argument("images", help="folder with >= 3 board images")
    board_arg(i)
    i.add_argument("--dist", type=int, default=5, choices=(0, 4, 5, 8), help="number of distortion terms")
    i.add_argument("--out", help="calibration file to write")
    i.add_argument("--json", help="write result and residuals here")
    i.set_defaults(func=run_intrinsics)

    h = cs.add_parser("handeye", help="eye-in-hand (T_cam2flange) or eye-to-hand (T_cam2base) calibration")
    h.add_argument("--setup", required=True, choices=("eye-in-hand", "eye-to-hand"))
    h.add_argument("--pairs", help='JSON list of {"T_flange2base": 4x4, "T_board2cam": 4x4} in metres')
    h.add_argument("--images", help="folder of board images (paired with --poses by file stem)")
    h.add_argument("--poses", help="folder of robot pose files (T_flange2base: JSON 4x4 or x,y,z,qx,qy,qz,qw YAML/JSON)")
    board_arg(h, required=False)
    h.add_argument("--intrinsics", help="camera file (needed with --images)")
    h.add_argument("--methods", default=None, help="comma-separated subset of tsai,park,horaud,andreff,daniilidis,shah,li")
    h.add_argument("--min-corners", type=int, default=6)
    h.add_argument("--max-residual-mm", type=float, default=10.0,
                   help="refuse the result if the median per-pair translation residual is larger (default 10)")
    h.add_argument("--max-residual-deg", type=float, default=2.0,
                   help="refuse the result if the median per-pair rotation residual is larger (default 2)")
    h.add_argument("--out", help="calibration file to write")
    h.add_argument("--json", help="write result and residuals here")
    h.set_defaults(func=run_handeye)

    pl = cs.add_parser("plan", help="propose N robot poses around the board within workspace limits (wizard)")
    pl.add_argument("--setup", required=True, choices=("eye-in-hand", "eye-to-hand"))
    board_arg(pl, required=False)
    pl.add_argument("--fixed", required=True,
                    help="pose file: T_board2base (eye-in-hand) or T_cam2base (eye-to-hand), metres")
    pl.add_argument("--mount", required=True,
                    help="pose file, a rough guess: T_cam2flange (eye-in-hand) or T_board2flange (eye-to-hand)")
    pl.add_argument("-n", type=int, default=15, help="number of poses")
    pl.add_argument("--limits", help="flange workspace box in base: xmin,ymin,zmin,xmax,ymax,zmax (m)")
    pl.add_argument("--distance", default=None, help="camera-board distance range min,max (m)")
    pl.add_argument("--max-tilt-deg", type=float, default=35.0)
    pl.add_argument("--intrinsics", help="camera file: keep the whole board in view")
    pl.add_argument("--seed", type=int, default=0)
    pl.add_argument("--json", help="write the plan (T_flange2base list) here")
    pl.set_defaults(func=run_plan)

    t = cs.add_parser("tcp", help="five-point TCP: tool point from >= 4 touch poses, axes from extra points")
    t.add_argument("--poses", required=True,
                   help='touch poses: JSON list of 4x4 (or pose objects), a folder of pose files, or a JSON object'
                        ' {"touch": [...], "reference": 4x4, "z": 4x4, "x": 4x4}')
    t.add_argument("--ref", help="pose file: TCP on the reference point (for the orientation)")
    t.add_argument("--z", help="pose file: same orientation, TCP on a point along the tool +Z")
    t.add_argument("--x", help="pose file: same orientation, TCP on a point along the tool +X")
    t.add_argument("--max-residual-mm", type=float, default=2.0,
                   help="refuse the TCP if any touch pose misses the fixed point by more (default 2)")
    t.add_argument("--out", help="calibration file to write")
    t.add_argument("--json", help="write result and residuals here")
    t.set_defaults(func=run_tcp)


def _progress(total_desc: str):
    from tqdm import tqdm

    bar = tqdm(total=100, desc=total_desc, file=sys.stderr, leave=False, disable=not sys.stderr.isatty())

    def cb(frac: float, msg: str) -> None:
        bar.n = int(frac * 100)
        bar.set_postfix_str(msg)
        bar.refresh()
        if frac >= 1:
            bar.close()

    return cb


def _check_outputs(args) -> None:
    """Refuse an unwritable ``--out`` / ``--json`` (``--draw`` folder) before any detection or solve."""
    from sinref_app.cli.common import check_output_path

    for opt in ("out", "json"):
        check_output_path(getattr(args, opt, None), what=f"--{opt}")
    check_output_path(getattr(args, "draw", None), folder=True, what="--draw")


def _write_outputs(args, record: dict | None, payload: dict) -> None:
    from sinref_app.calibration.store import save_calibration
    from sinref_app.io.atomic import atomic_write_json

    if getattr(args, "out", None) and record is not None:
        path, backup = save_calibration(args.out, record)
        print(f"wrote {path}" + (f" (previous kept as {backup.name})" if backup else ""))
    if getattr(args, "json", None):
        atomic_write_json(args.json, payload)
        print(f"wrote {args.json}")


def _fmt_T(T) -> str:
    from sinref_app.geometry.transforms import R_to_quat_xyzw

    T = np.asarray(T)
    t = T[:3, 3]
    q = R_to_quat_xyzw(T[:3, :3])
    return f"t = ({t[0]:+.4f}, {t[1]:+.4f}, {t[2]:+.4f}) m, quat_xyzw = ({q[0]:+.4f}, {q[1]:+.4f}, {q[2]:+.4f}, {q[3]:+.4f})"


def run_board(args) -> int:
    from sinref_app.calibration.board_export import export_board
    from sinref_app.calibration.boards import list_boards, load_board

    if args.list:
        for name in list_boards():
            s = load_board(name)
            print(f"{name}: {s.squares_x}x{s.squares_y} squares, {s.square_length_m * 1e3:g} mm / marker"
                  f" {s.marker_length_m * 1e3:g} mm, {s.dictionary}")
        return 0
    if not args.out:
        raise InputError("give --out board.pdf (or .png)")
    if Path(args.out).suffix.lower() not in (".pdf", ".png"):
        raise InputError(f"--out must end in .pdf or .png, got {args.out}")
    _check_outputs(args)
    spec = load_board(args.board)
    path = export_board(spec, args.out, dpi=args.dpi, margin_m=args.margin_mm / 1000.0)
    w, h = spec.size_m
    print(f"wrote {path}: {spec.name}, board {w * 1e3:.1f} x {h * 1e3:.1f} mm + {args.margin_mm:g} mm margin;"
          f" print at 100 % and measure one square ({spec.square_length_m * 1e3:g} mm)")
    return 0


def _camera(args, image_size=None):
    from sinref_app.calibration.camera_model import load_camera

    return load_camera(args.intrinsics, image_size) if args.intrinsics else None


def run_detect(args) -> int:
    from sinref_app.calibration.boards import load_board
    from sinref_app.calibration.charuco import draw_detection
    from sinref_app.calibration.workflows import IMAGE_SUFFIXES, detect_views, list_files, view_summary
    from sinref_app.io.atomic import atomic_write_image
    from sinref_app.io.images import read_rgb

    _check_outputs(args)
    spec = load_board(args.board)
    images = list_files(args.images, IMAGE_SUFFIXES, "images")
    first = read_rgb(images[0])
    camera = _camera(args, (first.shape[1], first.shape[0]))
    views = detect_views(images, spec, camera, min_corners=args.min_corners, progress=_progress("detect"))
    n_ok = 0
    for p, v in zip(images, views):
        if v.detection is None:
            print(v.skipped)
            continue
        n_ok += 1
        det = v.detection
        line = (f"{v.name}: {det.n_corners}/{spec.n_corners} corners, {det.n_markers}/{spec.n_markers} markers"
                f"{' (full board)' if det.is_full_board else ''}")
        if v.pose is not None:
            line += f", reprojection rms {v.pose.rms_px:.3f} px (max {v.pose.max_px:.3f}), distance {np.linalg.norm(v.pose.T_board2cam[:3, 3]):.3f} m"
        print(line)
        if args.draw:
            drawn = draw_detection(read_rgb(p), det, None if v.pose is None else v.pose.T_board2cam,
                                   None if camera is None else camera.K, None if camera is None else camera.dist_array)
            atomic_write_image(Path(args.draw) / f"{Path(v.name).stem}_detected.png", drawn)
    if args.json:
        _write_outputs(args, None, {"board": spec.to_dict(), "images": view_summary(views)})
    if n_ok == 0:
        from sinref_app.calibration.errors import NoBoardError

        raise NoBoardError(f"no usable board in {len(images)} image(s): {views[0].skipped}")
    return 0


def run_intrinsics(args) -> int:
    from sinref_app.calibration.boards import load_board
    from sinref_app.calibration.intrinsics import calibrate_intrinsics
    from sinref_app.calibration.workflows import IMAGE_SUFFIXES, detect_views, intrinsics_record, list_files

    _check_outputs(args)
    spec = load_board(args.board)
    images = list_files(args.images, IMAGE_SUFFIXES, "images")
    views = detect_views(images, spec, None, progress=_progress("detect"))
    for v in views:
        if v.skipped:
            print(f"skipped: {v.skipped}")
    ok = [v for v in views if v.detection is not None and v.detection.n_corners >= 8]
    res = calibrate_intrinsics([v.detection for v in ok], n_dist=args.dist, names=[v.name for v in ok])
    i = res.camera.intrinsics
    print(f"intrinsics from {res.n_views} views ({res.n_points} corners): fx {i.fx:.2f} fy {i.fy:.2f}"
          f" cx {i.cx:.2f} cy {i.cy:.2f} ({i.width}x{i.height}), dist {[round(x, 5) for x in res.camera.dist]}")
    print(f"reprojection rms {res.rms_px:.3f} px; per view: " +
          ", ".join(f"{v.name} {e:.3f}" for v, e in zip(ok, res.per_view_rms_px)))
    rec = intrinsics_record(res, {"images": [v.name for v in ok], "board": spec.to_dict()})
    _write_outputs(args, rec, {**res.to_dict(), "images": [v.name for v in ok]})
    return 0


def run_handeye(args) -> int:
    from sinref_app.calibration.boards import load_board
    from sinref_app.calibration.handeye import ALL_METHODS, calibrate_hand_eye, check_acceptance
    from sinref_app.calibration.pose_files import read_pairs
    from sinref_app.calibration.workflows import (
        IMAGE_SUFFIXES,
        handeye_from_folders,
        handeye_record,
        list_files,
        view_summary,
    )
    from sinref_app.io.images import read_rgb

    _check_outputs(args)
    methods = None
    if args.methods:
        methods = [m.strip().lower() for m in args.methods.split(",") if m.strip()]
        bad = [m for m in methods if m not in ALL_METHODS]
        if bad:
            raise InputError(f"unknown hand-eye method(s) {bad}; choose from {', '.join(ALL_METHODS)}")
    views = []
    if args.pairs:
        if args.images or args.poses:
            raise InputError("give either --pairs or --images/--poses, not both")
        robot, cams = read_pairs(args.pairs)
        kw = {} if methods is None else {"methods": methods}
        res = calibrate_hand_eye(robot, cams, args.setup, **kw)
        inputs = {"pairs_file": str(args.pairs)}
    else:
        if not (args.images and args.poses and args.intrinsics):
            raise InputError("give --pairs, or --images, --poses and --intrinsics")
        spec = load_board(args.board)
        first = read_rgb(list_files(args.images, IMAGE_SUFFIXES, "images")[0])
        camera = _camera(args, (first.shape[1], first.shape[0]))
        res, views = handeye_from_folders(args.images, args.poses, spec, camera, args.setup, methods=methods,
                                          min_corners=args.min_corners, progress=_progress("detect"))
        for v in views:
            if v.skipped:
                print(f"skipped: {v.skipped}")
        inputs = {"images": str(args.images), "poses": str(args.poses), "intrinsics": str(args.intrinsics),
                  "board": spec.to_dict(), "camera": camera.to_dict(), "views": view_summary(views)}
    s = res.residuals.summary()
    print(f"{args.setup}: {res.n_pairs} pairs; motion: max rotation {res.motion.max_rotation_deg:.1f} deg,"
          f" axis spread {res.motion.axis_spread_deg:.1f} deg")
    print(f"{'method':<11} {'score mm':>9} {'rot med/max deg':>16} {'trans med/max mm':>17}")
    for c in res.candidates:
        cs = c.residuals.summary()
        print(f"{c.method:<11} {c.score_m * 1e3:9.3f} {cs['rotation_deg']['median']:7.3f} /{cs['rotation_deg']['max']:7.3f}"
              f" {cs['translation_mm']['median']:8.3f} /{cs['translation_mm']['max']:7.3f}")
    if res.refinement.get("run"):
        print(f"refinement from {res.refinement['start']}: {'converged' if res.refinement['converged'] else 'NOT converged'}"
              f" ({res.refinement['nfev']} evaluations)")
    print(f"chosen: {res.method}; {res.x_name}: {_fmt_T(res.X)}")
    print(f"{res.y_name}: {_fmt_T(res.Y)}")
    print(f"residuals: rotation median {s['rotation_deg']['median']:.3f} deg (max {s['rotation_deg']['max']:.3f}),"
          f" translation median {s['translation_mm']['median']:.2f} mm (max {s['translation_mm']['max']:.2f})")
    for w in res.warnings:
        print(f"warning: {w}")
    check_acceptance(res, max_median_trans_m=args.max_residual_mm / 1000.0, max_median_rot_deg=args.max_residual_deg)
    rec = handeye_record(res, inputs)
    payload = {**res.to_dict(), "views": view_summary(views)} if views else res.to_dict()
    _write_outputs(args, rec, payload)
    return 0


def _load_json(path: str):
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"file not found: {p}")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CorruptFileError(f"cannot read {p}: {e}") from e


def _pose_list(items, what: str):
    from sinref_app.calibration.pose_files import pose_from_mapping
    from sinref_app.geometry.transforms import check_T

    out = []
    for k, it in enumerate(items):
        if isinstance(it, dict):
            out.append(pose_from_mapping(it, f"{what}[{k}]"))
        else:
            try:
                out.append(check_T(np.asarray(it, float), atol=1e-4))
            except (ValueError, TypeError) as e:
                raise InputError(f"{what}[{k}] is not a rigid 4x4 transform: {e}") from e
    return out


def run_tcp(args) -> int:
    from sinref_app.calibration.pose_files import read_pose_file
    from sinref_app.calibration.tcp import calibrate_tcp, check_tcp_acceptance
    from sinref_app.calibration.workflows import POSE_SUFFIXES, list_files, tcp_record

    _check_outputs(args)
    ref = z = x = None
    p = Path(args.poses)
    if p.is_dir():
        touch = [read_pose_file(f) for f in list_files(p, POSE_SUFFIXES, "pose files")]
    else:
        data = _load_json(args.poses)
        if isinstance(data, dict):
            if "touch" not in data:
                raise InputError(f"{p}: a JSON object needs a 'touch' list of poses")
            touch = _pose_list(data["touch"], "touch")
            ref, z, x = (_pose_list([data[k]], k)[0] if data.get(k) is not None else None for k in ("reference", "z", "x"))
        elif isinstance(data, list):
            touch = _pose_list(data, "touch")
        else:
            raise InputError(f"{p}: expected a JSON list of poses or an object with 'touch'")
    ref = read_pose_file(args.ref) if args.ref else ref
    z = read_pose_file(args.z) if args.z else z
    x = read_pose_file(args.x) if args.x else x
    res = calibrate_tcp(touch, T_ref=ref, T_z=z, T_x=x)
    t = res.tool_point_flange_m
    print(f"TCP from {len(touch)} poses: tool point in flange ({t[0] * 1e3:+.3f}, {t[1] * 1e3:+.3f}, {t[2] * 1e3:+.3f}) mm;"
          f" fixed point in base {np.round(res.fixed_point_base_m * 1e3, 3).tolist()} mm")
    print("residual per pose (mm): " + ", ".join(f"{r * 1e3:.3f}" for r in res.residuals_m) +
          f"; rms {res.rms_m * 1e3:.3f}, max {res.residuals_m.max() * 1e3:.3f}; condition {res.condition:.1f},"
          f" largest orientation change {res.max_rotation_deg:.1f} deg")
    print(f"orientation: {res.orientation_source}; T_tool2flange: {_fmt_T(res.T_tool2flange)}")
    check_tcp_acceptance(res, args.max_residual_mm / 1000.0)
    rec = tcp_record(res, {"n_touch_poses": len(touch), "poses": str(args.poses),
                           "orientation_points": [k for k, v in (("reference", ref), ("z", z), ("x", x)) if v is not None]})
    _write_outputs(args, rec, res.to_dict())
    return 0


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError as e:
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {text!r}") from e
    if len(vals) != n:
        raise InputError(f"{what}: expected {n} comma-separated numbers, got {len(vals)}")
    return vals


def run_plan(args) -> int:
    from sinref_app.calibration.boards import load_board
    from sinref_app.calibration.camera_model import load_camera
    from sinref_app.calibration.pose_files import read_pose_file
    from sinref_app.calibration.pose_plan import WorkspaceLimits, plan_eye_in_hand, plan_eye_to_hand

    _check_outputs(args)
    spec = load_board(args.board)
    fixed, mount = read_pose_file(args.fixed), read_pose_file(args.mount)
    kw: dict = {"max_tilt_deg": args.max_tilt_deg, "seed": args.seed}
    if args.limits:
        v = _floats(args.limits, 6, "--limits")
        try:
            kw["limits"] = WorkspaceLimits(tuple(v[:3]), tuple(v[3:]))
        except ValueError as e:
            raise InputError(f"--limits: {e}") from e
    if args.distance:
        kw["distance_m"] = tuple(_floats(args.distance, 2, "--distance"))
    if args.intrinsics:
        kw["camera"] = load_camera(args.intrinsics)
    if args.n < 3:
        raise InputError(f"-n must be at least 3, got {args.n}")
    fn = plan_eye_in_hand if args.setup == "eye-in-hand" else plan_eye_to_hand
    plan = fn(fixed, spec, mount, args.n, **kw)
    for k, T in enumerate(plan.T_flange2base):
        print(f"pose {k:2d}: {_fmt_T(T)}")
    print(f"{len(plan.T_flange2base)} poses ({plan.n_rejected} candidates rejected by the limits/visibility);"
          f" max rotation {plan.motion.max_rotation_deg:.1f} deg, axis spread {plan.motion.axis_spread_deg:.1f} deg."
          " Confirm every move on the robot; the controller's safety limits still apply.")
    _write_outputs(args, None, plan.to_dict())
    return 0
