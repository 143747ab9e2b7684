"""``sinref annotate``: onboard an object from one RGB-D view (the semi-automatic annotator).

Sources: image files (``--rgb --depth --camera``) or a camera URL (``--camera-url``, ``sim://``
included). Opens the annotator window; ``--accept-proposal`` (alias ``--headless``) saves the
proposed box without a window (scripts). ``--add-view`` annotates another view of the object
already in ``--out`` and stores it in the same object frame after registration. Bad input: one line
on stderr, exit 2; an unfinished annotation (autosave) is kept.
"""

from __future__ import annotations

import argparse
import sys

from sinref_app.cli.common import check_output_path, load_camera_file, print_json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("annotate", help="onboard an object from one RGB-D view (board + proposed box + key nudges)")
    src = p.add_argument_group("source (files or a camera URL)")
    src.add_argument("--rgb", help="colour image")
    src.add_argument("--depth", help="depth image aligned to colour (uint16 PNG or .npy)")
    src.add_argument("--camera", help="camera JSON: cam_K + depth_scale (mm/unit), or fx/fy/cx/cy + depth_scale_m")
    src.add_argument("--im-id", type=int, default=None, help="entry of a BOP scene_camera.json to use")
    src.add_argument("--camera-url", help="camera URL (sim://..., realsense://..., replay://...)")
    src.add_argument("--sim-place", metavar="OBJECT", default=None,
                     help="sim:// only: stand OBJECT on the board and move the wrist camera to look at it (scene set-up)")
    p.add_argument("--board", required=True, help="board name (e.g. opencv_tutorial_5x7) or board JSON")
    p.add_argument("--out", required=True, help="reference record folder to write (the object)")
    p.add_argument("--name", default=None, help="object name (default: the --out folder's name)")
    p.add_argument("--accept-proposal", "--headless", dest="headless", action="store_true",
                   help="save the proposed box without opening a window")
    p.add_argument("--resume", action="store_true", help="continue the autosaved annotation next to --out (its own frame)")
    p.add_argument("--discard-autosave", action="store_true", help="set an autosaved annotation aside (kept as .bak) and start afresh")
    p.add_argument("--screenshot", metavar="PNG", default=None,
                   help="open the window, save screenshots (PNG, *_image.png, *_preview.png) and close without saving")
    p.add_argument("--add-view", action="store_true", help="add this view to the object in --out (registered, same object frame)")
    p.set_defaults(func=run)


def _frame(args):
    """(rgb, depth_m, intrinsics) from the files or the camera URL."""
    from sinref_app.errors import InputError

    if args.camera_url:
        if args.rgb or args.depth or args.camera:
            raise InputError("give either --camera-url or --rgb/--depth/--camera, not both")
        from sinref_app.drivers.registry import open_camera

        if args.sim_place is not None or args.camera_url.startswith("sim://"):
            if not args.camera_url.startswith("sim://"):
                raise InputError("--sim-place needs a sim:// camera URL")
            from sinref_app.drivers.sim.staging import move_camera_to_board

            move_camera_to_board(args.camera_url, name=args.sim_place)
        cam = open_camera(args.camera_url)
        cam.start()
        try:
            f = cam.get_frame()
        finally:
            cam.stop()
        return f.rgb, f.depth_m, f.intrinsics
    if not (args.rgb and args.depth and args.camera):
        raise InputError("give --rgb, --depth and --camera (or --camera-url)")
    from sinref_app.geometry.camera import depth_to_metres
    from sinref_app.io.images import read_depth_raw, read_rgb

    rgb = read_rgb(args.rgb)
    depth_raw = read_depth_raw(args.depth)
    K, scale = load_camera_file(args.camera, rgb.shape[1], rgb.shape[0], args.im_id)
    return rgb, depth_to_metres(depth_raw, scale), K


def run(args: argparse.Namespace) -> int:
    from sinref_app.annotation import store
    from sinref_app.calibration.boards import load_board

    out = check_output_path(args.out, folder=True, what="--out")
    check_output_path(args.screenshot, what="--screenshot")
    name = args.name or out.name
    board = load_board(args.board)
    if args.discard_autosave:
        moved = store.discard_autosave(out)
        if moved:
            print(f"set the unfinished annotation aside: {moved}", file=sys.stderr)
    if args.add_view:
        from sinref_app.annotation.onboard import add_view

        rgb, depth, K = _frame(args)
        if args.headless:
            res = add_view(out, rgb, depth, K, board, accept=True)
            print_json({"object": str(out), "view": str(res.saved), "score": float(res.estimate.score)})
            return 0
        return _window(out, name, board, rgb, depth, K, add_view=True, screenshot=args.screenshot)
    if args.resume:
        session = store.resume_session(out, board)
    else:
        rgb, depth, K = _frame(args)
        session, resumed = store.open_session(rgb, depth, K, board, name=name, out=out)
        if resumed:
            print(f"reopened the unfinished annotation ({session.presses} key presses)", file=sys.stderr)
    if args.headless:
        store.save_annotation(session, out, extra={"operator": "accepted proposal (--accept-proposal)"})
        print_json({"out": str(out), "name": name, "presses": session.presses, "box": session.box.to_dict(),
                    "board": session.observation.to_dict(), "timings_s": session.timings_s})
        return 0
    from sinref_app.ui.annotator_widget import run_standalone

    return run_standalone(session=session, out=out, screenshot=args.screenshot)


def _window(out, name, board, rgb, depth, K, add_view=False, screenshot=None) -> int:
    from sinref_app.ui.annotator_widget import run_standalone

    return run_standalone(out=out, name=name, board=board, frame=(rgb, depth, K), add_view=add_view, screenshot=screenshot)
