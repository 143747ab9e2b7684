"""``sinref calib ...`` end to end on real photos, the Tabb pairs and synthetic TCP poses."""

from __future__ import annotations

import json
import shutil

from sinref_app.paths import shared_data_root

import numpy as np
import pytest

from sinref_app.calibration.pose_files import read_tabb_dataset, write_pairs
from sinref_app.calibration.store import load_calibration
from sinref_app.cli.main import main
from sinref_app.geometry.transforms import invert_T, make_T, rotvec_to_R

CALIB = shared_data_root() / "calib"
PHOTOS = CALIB / "charuco_photos"


def run(capsys, *argv):
    rc = main(["calib", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc, err, pattern):
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("sinref calib: error:"), err
    assert pattern in lines[0], lines[0]


def test_board_export(tmp_path, capsys):
    rc, out, _ = run(capsys, "board", "--out", tmp_path / "board.pdf")
    assert rc == 0 and "175.0 x 245.0 mm" in out
    assert (tmp_path / "board.pdf").read_bytes().startswith(b"%PDF")
    rc, out, _ = run(capsys, "board", "--list")
    assert rc == 0 and "rosi_charuco_5x7" in out and "opencv_tutorial_5x7" in out
    rc, _, err = run(capsys, "board", "--board", "nope", "--out", tmp_path / "b.pdf")
    assert_one_line_error(rc, err, "unknown board")


def test_detect_draws_axes_and_reports_errors(tmp_path, capsys):
    rc, out, _ = run(capsys, "detect", PHOTOS, "--board", "opencv_tutorial_5x7", "--intrinsics",
                     PHOTOS / "tutorial_camera_charuco.yml", "--draw", tmp_path / "drawn", "--json", tmp_path / "d.json")
    assert rc == 0
    assert out.count("24/24 corners, 17/17 markers (full board)") == 4
    assert "reprojection rms" in out
    drawn = sorted(p.name for p in (tmp_path / "drawn").glob("*.png"))
    assert drawn == sorted(f"{p.stem}_detected.png" for p in PHOTOS.glob("*.jpg"))
    rep = json.loads((tmp_path / "d.json").read_text())
    assert sum(1 for im in rep["images"] if im.get("full_board")) == 4
    rc, _, err = run(capsys, "detect", PHOTOS / "img_00.jpg", "--board", "sinref_a4_5x7")
    assert_one_line_error(rc, err, "no DICT_5X5_100 marker")
    rc, _, err = run(capsys, "detect", tmp_path / "missing", "--board", "sinref_a4_5x7")
    assert_one_line_error(rc, err, "not found")
    rc, _, err = run(capsys, "detect", CALIB / "rosi_charuco_handeye" / "images" / "0.png", "--board", "rosi_charuco_5x7",
                     "--intrinsics", PHOTOS / "tutorial_camera_charuco.yml")
    assert_one_line_error(rc, err, "is 1600x1200 pixels but the intrinsics are for 640x480")


def test_intrinsics_cli_writes_a_loadable_file(tmp_path, capsys):
    imgs = tmp_path / "imgs"
    imgs.mkdir()
    for i in range(4):
        shutil.copy(PHOTOS / f"img_0{i}.jpg", imgs)
    rc, out, _ = run(capsys, "intrinsics", imgs, "--board", PHOTOS / "board.json", "--out", tmp_path / "cam.json")
    assert rc == 0 and "reprojection rms 0.1" in out
    rec = load_calibration(tmp_path / "cam.json", kind="intrinsics")
    assert rec["result"]["camera"]["fx"] == pytest.approx(452.5, rel=0.02)
    # the written file feeds `detect`
    rc, out, _ = run(capsys, "detect", imgs / "img_00.jpg", "--board", "opencv_tutorial_5x7",
                     "--intrinsics", tmp_path / "cam.json")
    assert rc == 0 and "reprojection rms" in out
    (imgs / "img_01.jpg").unlink()
    (imgs / "img_02.jpg").unlink()
    rc, _, err = run(capsys, "intrinsics", imgs, "--board", "opencv_tutorial_5x7")
    assert_one_line_error(rc, err, "at least 3 board views")


@pytest.fixture(scope="module")
def tabb_pairs(tmp_path_factory):
    d = read_tabb_dataset(CALIB / "tabb_rwhec_ds1")
    path = tmp_path_factory.mktemp("tabb") / "pairs.json"
    write_pairs(path, [invert_T(B) for B in d["T_base2gripper"]], d["T_world2cam"])
    return path, d


def test_handeye_pairs_cli(tmp_path, capsys, tabb_pairs):
    pairs, d = tabb_pairs
    out_file = tmp_path / "he.json"
    rc, out, _ = run(capsys, "handeye", "--pairs", pairs, "--setup", "eye-in-hand", "--out", out_file,
                     "--json", tmp_path / "full.json")
    assert rc == 0 and "chosen: refined" in out and "88 pairs" in out
    for m in ("tsai", "park", "horaud", "andreff", "daniilidis", "shah", "li"):
        assert f"\n{m} " in out
    rec = load_calibration(out_file, kind="hand_eye")
    Z = invert_T(rec["result"]["T_cam2flange"])
    assert np.linalg.norm(Z[:3, 3] - d["T_gripper2cam"][:3, 3]) < 0.035
    full = json.loads((tmp_path / "full.json").read_text())
    assert len(full["per_pair"]) == 88 and set(full["candidates"]) >= {"park", "shah", "refined"}
    # running again keeps the earlier calibration
    rc, out, _ = run(capsys, "handeye", "--pairs", pairs, "--setup", "eye-in-hand", "--methods", "park",
                     "--out", out_file)
    assert rc == 0 and "previous kept as" in out and len(list(tmp_path.glob("he.json.*.bak"))) == 1


def test_handeye_bad_inputs(tmp_path, capsys, tabb_pairs):
    pairs, _ = tabb_pairs
    data = json.loads(pairs.read_text())
    few = tmp_path / "few.json"
    few.write_text(json.dumps(data[:2]))
    rc, _, err = run(capsys, "handeye", "--pairs", few, "--setup", "eye-in-hand")
    assert_one_line_error(rc, err, "at least 3 pose pairs")
    # pure translation: degenerate
    flat = [{"T_flange2base": make_T(np.eye(3), [0.1 * k, 0.05 * k * k, 0]).tolist(), "T_board2cam": p["T_board2cam"]}
            for k, p in enumerate(data[:6])]
    (tmp_path / "flat.json").write_text(json.dumps(flat))
    rc, _, err = run(capsys, "handeye", "--pairs", tmp_path / "flat.json", "--setup", "eye-to-hand")
    assert_one_line_error(rc, err, "degenerate motion")
    (tmp_path / "half.json").write_text(json.dumps([{"T_flange2base": data[0]["T_flange2base"]}]))
    rc, _, err = run(capsys, "handeye", "--pairs", tmp_path / "half.json", "--setup", "eye-in-hand")
    assert_one_line_error(rc, err, "needs both")
    rc, _, err = run(capsys, "handeye", "--pairs", tmp_path / "none.json", "--setup", "eye-in-hand")
    assert_one_line_error(rc, err, "not found")
    rc, out, err = run(capsys, "handeye", "--pairs", pairs, "--setup", "eye-in-hand", "--max-residual-mm", "1",
                       "--out", tmp_path / "refused.json")
    assert_one_line_error(rc, err, "rejected: median translation residual")
    assert not (tmp_path / "refused.json").exists()
    rc, _, err = run(capsys, "handeye", "--pairs", pairs, "--setup", "eye-in-hand", "--methods", "magic")
    assert_one_line_error(rc, err, "unknown hand-eye method")
    # images and poses that do not pair up
    rosi = CALIB / "rosi_charuco_handeye"
    imgs, poses = tmp_path / "imgs", tmp_path / "poses"
    imgs.mkdir()
    poses.mkdir()
    for i in range(4):
        shutil.copy(rosi / "images" / f"{i}.png", imgs)
    for i in range(3):
        shutil.copy(rosi / "poses" / f"{i}.yaml", poses)
    args = ["handeye", "--setup", "eye-to-hand", "--images", imgs, "--poses", poses, "--board", "rosi_charuco_5x7",
            "--intrinsics", rosi / "cal_data.yaml"]
    rc, _, err = run(capsys, *args)
    assert_one_line_error(rc, err, "4 images but 3 pose files")
    # wrong board definition: no marker of its dictionary in any image
    shutil.copy(rosi / "poses" / "3.yaml", poses)
    rc, out, err = run(capsys, *args[:-4], "--board", "sinref_a4_5x7", *args[-2:])
    assert_one_line_error(rc, err, "only 0 of 4 views have a usable board")
    assert "no DICT_5X5_100 marker" in err


def test_handeye_images_cli_on_rosi(tmp_path, capsys):
    rosi = CALIB / "rosi_charuco_handeye"
    rc, out, _ = run(capsys, "handeye", "--setup", "eye-to-hand", "--images", rosi / "images", "--poses", rosi / "poses",
                     "--board", "rosi_charuco_5x7", "--intrinsics", rosi / "cal_data.yaml", "--out", tmp_path / "c.json")
    assert rc == 0 and "T_cam2base" in out and "warning: 15.png is an outlier" in out
    rec = load_calibration(tmp_path / "c.json")
    assert rec["result"]["setup"] == "eye-to-hand" and len(rec["inputs"]["views"]) == 16
    assert rec["result"]["T_cam2base"][1, 3] == pytest.approx(1.27, abs=0.02)


def test_tcp_cli(tmp_path, capsys):
    rng = np.random.default_rng(5)
    t_true = np.array([0.01, -0.005, 0.2])
    c = np.array([0.6, 0.0, 0.3])
    touch = []
    for _ in range(5):
        R = rotvec_to_R([np.pi, 0, 0]) @ rotvec_to_R(rng.normal(0, 0.3, 3))
        touch.append(make_T(R, c - R @ t_true + rng.normal(0, 5e-5, 3)).tolist())
    ref = np.asarray(touch[0])
    z = make_T(ref[:3, :3], ref[:3, 3] + 0.05 * ref[:3, 2])  # tool z = flange z here
    (tmp_path / "tcp.json").write_text(json.dumps({"touch": touch, "reference": ref.tolist(), "z": z.tolist()}))
    rc, out, _ = run(capsys, "tcp", "--poses", tmp_path / "tcp.json", "--out", tmp_path / "tool.json")
    assert rc == 0 and "residual per pose (mm)" in out
    rec = load_calibration(tmp_path / "tool.json", kind="tcp")
    T_t2f = invert_T(rec["result"]["T_flange2tool"])
    assert np.linalg.norm(T_t2f[:3, 3] - t_true) < 5e-4
    assert len(rec["residuals"]["residuals_mm"]) == 5
    bad = [list(map(list, t)) for t in touch]
    bad[2][0][3] += 0.01  # one pose 10 mm off
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    rc, _, err = run(capsys, "tcp", "--poses", tmp_path / "bad.json")
    assert_one_line_error(rc, err, "TCP rejected: pose")
    (tmp_path / "three.json").write_text(json.dumps(touch[:3]))
    rc, _, err = run(capsys, "tcp", "--poses", tmp_path / "three.json")
    assert_one_line_error(rc, err, "at least 4 touch poses")


def test_plan_cli(tmp_path, capsys):
    Y = make_T(np.diag([1.0, -1.0, -1.0]), [0.6, 0.1, 0.0])  # board flat on the table, z into it
    X = make_T(np.eye(3), [0.0, 0.05, 0.08])
    (tmp_path / "Y.json").write_text(json.dumps(Y.tolist()))
    (tmp_path / "X.json").write_text(json.dumps(X.tolist()))
    base = ["plan", "--setup", "eye-in-hand", "--board", "sinref_a4_5x7", "--fixed", tmp_path / "Y.json",
            "--mount", tmp_path / "X.json", "-n", "8"]
    rc, out, _ = run(capsys, *base, "--limits", "0.2,-0.5,0.1,1.0,0.6,0.9", "--json", tmp_path / "plan.json")
    assert rc == 0 and out.count("pose ") == 8
    plan = json.loads((tmp_path / "plan.json").read_text())
    P = np.array([np.asarray(T)[:3, 3] for T in plan["T_flange2base"]])
    assert np.all(P >= [0.2, -0.5, 0.1]) and np.all(P <= [1.0, 0.6, 0.9])
    assert plan["motion"]["axis_spread_deg"] > 10
    rc, _, err = run(capsys, *base, "--limits", "0,0,0,0.1,0.1,0.1")
    assert_one_line_error(rc, err, "fit the workspace limits")
    rc, _, err = run(capsys, *base, "--limits", "1,2,3")
    assert_one_line_error(rc, err, "expected 6")
