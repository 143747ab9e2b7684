"""``sinref estimate``: pose of one referenced object in one query RGB-D frame, printed as JSON."""

from __future__ import annotations

import argparse

from sinref_app.cli.common import IMAGE_SUFFIXES, add_estimator_option, check_output_path, load_camera_file, print_json
from sinref_app.app.estimators import make_estimator
from sinref_app.estimation.plausibility import check_depth_unit, check_metric_depth
from sinref_app.geometry.camera import depth_to_metres
from sinref_app.io.images import read_depth_raw, read_mask, read_rgb
from sinref_app.io.reference import load_reference


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("estimate", help="estimate T_obj2cam of a referenced object in a query frame")
    p.add_argument("--reference", required=True, help="reference record folder")
    p.add_argument("--rgb", required=True, help="query colour image")
    p.add_argument("--depth", required=True, help="query depth image (uint16 PNG or .npy), aligned to colour")
    p.add_argument("--camera", required=True, help="camera JSON: cam_K + depth_scale (mm/unit), or fx/fy/cx/cy + depth_scale_m")
    p.add_argument("--mask", required=True, help="query object mask (non-zero = object)")
    p.add_argument("--im-id", type=int, default=None, help="entry of a BOP scene_camera.json to use")
    add_estimator_option(p)
    p.add_argument("--weights", default=None, help="checkpoint for the learned estimators")
    p.add_argument("--overlay", default=None, help="write the posed reference and box over the query image here (PNG)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_output_path(args.overlay, suffixes=IMAGE_SUFFIXES, what="--overlay")
    reference = load_reference(args.reference)
    rgb = read_rgb(args.rgb)
    depth_raw = read_depth_raw(args.depth)
    mask = read_mask(args.mask)
    K, depth_scale_m = load_camera_file(args.camera, rgb.shape[1], rgb.shape[0], args.im_id)
    depth_m = depth_to_metres(depth_raw, depth_scale_m)
    # the estimator's gates check these too; here the message can name the camera file's scale
    check_metric_depth(depth_m, "query depth")
    check_depth_unit(reference, depth_m, K, mask, depth_scale_m=depth_scale_m, what=f"query depth {args.depth}")
    estimator = make_estimator(args.estimator, args.weights)
    est = estimator.estimate(reference, rgb, depth_m, K, mask)
    out = {"reference": reference.name, "estimator": estimator.name, **est.to_json()}
    if args.overlay and est.ok:
        from sinref_app.estimation.overlay import draw_pose_overlay
        from sinref_app.io.atomic import atomic_write_image

        pts, _ = reference.cloud_obj()
        img = draw_pose_overlay(rgb, K, est.T_obj2cam, pts, reference.box_size_m, reference.box_center_m)
        atomic_write_image(args.overlay, img)
        out["overlay"] = str(args.overlay)
    print_json(out)
    return 0 if est.ok else 1
