"""Issue 35, item 6 "Bad input": each case is ONE typed line on stderr and exit code 2, before any work.

1. gripper ``--force`` / ``--speed`` outside what the gripper takes (refused before connecting);
2. output paths that cannot be written (parent a file, unwritable, not an image type OpenCV writes),
   refused before the command reads or computes anything;
3. depth in the wrong unit (10x too small / large) that still lies in the sensor range;
4. ``sinref synth --force`` builds beside ``--out`` and swaps in at the end; its workers die with it.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from sinref_app.cli.main import main
from sinref_app.errors import DepthUnitError, InvalidOptionError, OutputNotWritableError, SimulationError


def run_main(argv, capsys):
    """(exit code, the stderr lines, stdout, seconds) of ``sinref ARGV`` run in this process."""
    t0 = time.perf_counter()
    rc = main([str(a) for a in argv])
    seconds = time.perf_counter() - t0
    cap = capsys.readouterr()
    err = [ln for ln in cap.err.strip().splitlines() if ln.strip()]
    return rc, err, cap.out, seconds


def assert_one_line_exit_2(argv, capsys, *needles, max_s: float | None = None):
    rc, err, _, seconds = run_main(argv, capsys)
    assert rc == 2, (rc, err)
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    for n in needles:
        assert n in err[0], err[0]
    if max_s is not None:
        assert seconds < max_s, f"took {seconds:.2f} s: the check did not come first"
    return err[0]


class _NoWork:
    """Stand-in for a command's work: the test fails if it is reached."""

    def __init__(self, what: str):
        self.what = what

    def __call__(self, *args, **kwargs):
        raise AssertionError(f"{self.what} ran before the bad input was refused")


@pytest.fixture()
def a_file(tmp_path) -> Path:
    f = tmp_path / "a_file"
    f.write_text("not a folder")
    return f


# --- 1. gripper force / speed ----------------------------------------------------------------------


@pytest.mark.parametrize("option, value, needle", [
    ("--force", "0.1", "0.2-1.0"),
    ("--force", "1.5", "0.2-1.0"),
    ("--speed", "0", "0.01-1.0"),
    ("--speed", "nan", "got nan"),
    ("--speed", "-0.5", "0.01-1.0"),
])
def test_gripper_force_and_speed_out_of_range(option, value, needle, capsys, monkeypatch):
    from sinref_app.drivers import registry

    monkeypatch.setattr(registry, "open_gripper", _NoWork("connecting to the gripper"))
    line = assert_one_line_exit_2(["device", "gripper", "dh-modbus-tcp://127.0.0.1:1", "close", option, value],
                                  capsys, option, needle, "%")
    assert line.startswith("sinref device: error: ")


def test_gripper_ranges_are_the_dh_registers():
    from sinref_app.cli.cmd_device import check_gripper_options
    from sinref_app.drivers.dh_common import fraction_to_percent

    for force, speed in ((0.2, 0.01), (1.0, 1.0), (0.3, 0.5)):
        check_gripper_options(force, speed)  # the edges pass the CLI ...
        fraction_to_percent(force, 20, 100, "force")  # ... and the driver
        fraction_to_percent(speed, 1, 100, "speed")
    for force, speed in ((0.19, 0.5), (0.3, 0.004), (float("inf"), 0.5), (0.3, float("nan"))):
        with pytest.raises(InvalidOptionError):
            check_gripper_options(force, speed)


# --- 2. output paths ---------------------------------------------------------------------------------


def test_estimate_overlay_type_opencv_cannot_write(tmp_path, capsys, monkeypatch):
    import sinref_app.cli.cmd_estimate as cmd

    monkeypatch.setattr(cmd, "load_reference", _NoWork("loading the reference"))
    base = ["estimate", "--reference", tmp_path / "ref", "--rgb", "q.png", "--depth", "d.png", "--camera", "c.json",
            "--mask", "m.png", "--overlay"]
    assert_one_line_exit_2([*base, tmp_path / "out.xyz"], capsys, "--overlay", "'.xyz'", ".png", ".tiff", max_s=2)
    assert_one_line_exit_2([*base, tmp_path / "out"], capsys, "without an extension", max_s=2)


def test_estimate_overlay_under_a_file(a_file, tmp_path, capsys, monkeypatch):
    import sinref_app.cli.cmd_estimate as cmd

    monkeypatch.setattr(cmd, "load_reference", _NoWork("loading the reference"))
    assert_one_line_exit_2(["estimate", "--reference", tmp_path / "ref", "--rgb", "q.png", "--depth", "d.png",
                            "--camera", "c.json", "--mask", "m.png", "--overlay", a_file / "overlay.png"],
                           capsys, "--overlay", f"{a_file} is a file, not a folder", max_s=2)


def test_evaluate_json_under_a_file(a_file, tmp_path, capsys, monkeypatch):
    import sinref_app.cli.cmd_evaluate as cmd

    monkeypatch.setattr(cmd, "BopDataset", _NoWork("opening the dataset"))
    monkeypatch.setattr(cmd, "evaluate_results", _NoWork("evaluation"))
    assert_one_line_exit_2(["evaluate", "--dataset", tmp_path, "--results", tmp_path / "r.csv",
                            "--json", a_file / "deeper" / "report.json"],
                           capsys, "--json", f"{a_file} is a file", max_s=2)


def test_calib_handeye_out_under_a_file(a_file, tmp_path, capsys, monkeypatch):
    import sinref_app.calibration.handeye as handeye
    import sinref_app.calibration.pose_files as pose_files

    monkeypatch.setattr(pose_files, "read_pairs", _NoWork("reading the pairs"))
    monkeypatch.setattr(handeye, "calibrate_hand_eye", _NoWork("the hand-eye solve"))
    assert_one_line_exit_2(["calib", "handeye", "--setup", "eye-in-hand", "--pairs", tmp_path / "pairs.json",
                            "--out", a_file / "handeye.json"], capsys, "--out", "is a file, not a folder", max_s=2)
    assert_one_line_exit_2(["calib", "handeye", "--setup", "eye-in-hand", "--pairs", tmp_path / "pairs.json",
                            "--json", a_file / "handeye.json"], capsys, "--json", "is a file", max_s=2)


def test_predict_out_under_a_file_or_a_folder(a_file, tmp_path, capsys, monkeypatch):
    import sinref_app.cli.cmd_predict as cmd

    monkeypatch.setattr(cmd, "open_dataset_with_refs", _NoWork("opening the dataset"))
    monkeypatch.setattr(cmd, "predict_dataset", _NoWork("the predictions"))
    assert_one_line_exit_2(["predict", "--dataset", tmp_path, "--out", a_file / "results.csv"],
                           capsys, "--out", "is a file, not a folder", max_s=2)
    assert_one_line_exit_2(["predict", "--dataset", tmp_path, "--out", tmp_path], capsys, "is a folder", max_s=2)


def test_predict_out_in_an_unwritable_folder(tmp_path, capsys, monkeypatch):
    """Permission checks: root writes anywhere, so ``os.access`` stands in for a read-only folder."""
    import sinref_app.cli.cmd_predict as cmd
    import sinref_app.cli.common as common

    ro = tmp_path / "read_only"
    ro.mkdir()
    real_access = os.access
    monkeypatch.setattr(common.os, "access", lambda p, mode: False if Path(p) == ro else real_access(p, mode))
    monkeypatch.setattr(cmd, "open_dataset_with_refs", _NoWork("opening the dataset"))
    assert_one_line_exit_2(["predict", "--dataset", tmp_path, "--out", ro / "new" / "results.csv"],
                           capsys, "--out", f"the folder {ro} is not writable", max_s=2)


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root may write into a 0o500 folder")
def test_evaluate_json_in_a_read_only_folder(tmp_path, capsys, monkeypatch):
    import sinref_app.cli.cmd_evaluate as cmd

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        monkeypatch.setattr(cmd, "BopDataset", _NoWork("opening the dataset"))
        assert_one_line_exit_2(["evaluate", "--dataset", tmp_path, "--results", "r.csv", "--json", ro / "r.json"],
                               capsys, "not writable", max_s=2)
    finally:
        ro.chmod(0o700)


def test_folder_outputs_refused_before_work(a_file, tmp_path, capsys, monkeypatch):
    import sinref_app.cli.common as common
    import sinref_app.sim.objects as objects

    monkeypatch.setattr(common, "open_dataset_with_refs", _NoWork("opening the dataset"))
    monkeypatch.setattr(objects, "resolve_objects", _NoWork("reading the meshes"))
    assert_one_line_exit_2(["bench", "pose", "--dataset", tmp_path, "--out", a_file], capsys,
                           "--out", "is a file, not a folder", max_s=2)
    assert_one_line_exit_2(["synth", "--objects", "ycb:cracker", "--out", a_file / "set"], capsys,
                           "--out", "is a file, not a folder", max_s=2)
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("earlier data")
    assert_one_line_exit_2(["synth", "--objects", "ycb:cracker", "--out", full], capsys, "--force", max_s=2)


def test_check_output_path_accepts_what_can_be_written_and_creates_nothing(tmp_path, a_file):
    from sinref_app.cli.common import IMAGE_SUFFIXES, check_output_path

    assert check_output_path(None) is None
    new = tmp_path / "a" / "b" / "overlay.JPG"
    assert check_output_path(new, suffixes=IMAGE_SUFFIXES) == new
    assert check_output_path(tmp_path / "a" / "b", folder=True) == tmp_path / "a" / "b"
    assert check_output_path(a_file) == a_file  # an existing file is replaced (atomically)
    assert check_output_path(tmp_path, folder=True) == tmp_path
    assert not (tmp_path / "a").exists()
    with pytest.raises(OutputNotWritableError, match="is a file, not a folder"):
        check_output_path(a_file, folder=True)


# --- 3. depth in the wrong unit ----------------------------------------------------------------------

W, H = 160, 120
OBJECT_MM = 380  # the case: the object at 38 cm


@pytest.fixture()
def frame(tmp_path):
    """A 0.1 m box at 38 cm seen by a 160x120 camera; its reference from the same view."""
    from sinref_app.geometry import CameraIntrinsics, make_T
    from sinref_app.io.atomic import atomic_write_image, atomic_write_json
    from sinref_app.io.reference import ReferenceRecord, save_reference

    K = CameraIntrinsics(200.0, 200.0, 80.0, 60.0, W, H)
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    mask = np.zeros((H, W), np.uint8)
    mask[35:85, 55:105] = 255  # 50 px at 0.38 m and f = 200 px: 0.095 m
    depth = np.zeros((H, W), np.uint16)
    depth[mask > 0] = OBJECT_MM + rng.integers(0, 20, int((mask > 0).sum()))
    ref = ReferenceRecord("box", rgb, depth.astype(float) / 1000, mask > 0, K,
                          make_T(np.eye(3), [0, 0, OBJECT_MM / 1000 + 0.05]), np.array([0.1, 0.1, 0.1]))
    paths = {"reference": save_reference(ref, tmp_path / "ref"), "camera": tmp_path / "camera.json",
             "rgb": tmp_path / "rgb.png", "mask": tmp_path / "mask.png", "K": K}
    atomic_write_json(paths["camera"], {"cam_K": K.K.ravel().tolist(), "depth_scale": 1.0})
    atomic_write_image(paths["rgb"], rgb)
    atomic_write_image(paths["mask"], mask)
    for name, factor in (("depth", 1.0), ("depth_cm", 0.1), ("depth_tenth_mm", 10.0)):
        paths[name] = tmp_path / f"{name}.png"
        atomic_write_image(paths[name], np.round(depth * factor).astype(np.uint16))
    return paths


def _estimate(frame, depth_key):
    return ["estimate", "--reference", frame["reference"], "--rgb", frame["rgb"], "--depth", frame[depth_key],
            "--camera", frame["camera"], "--mask", frame["mask"], "--estimator", "centroid"]


def test_depth_10x_too_small_is_refused(frame, capsys):
    """Written in centimetres, read as millimetres: the object at 3.8 cm, still inside the sensor range."""
    line = assert_one_line_exit_2(_estimate(frame, "depth_cm"), capsys, "wrong unit", "too small",
                                  "depth_scale 1 -> 10 mm per unit", "depth_scale_m 0.001 -> 0.01")
    assert str(frame["depth_cm"]) in line


def test_depth_10x_too_large_is_refused(frame, capsys):
    """0.1 mm units (a D405) read as millimetres: the object at 3.8 m."""
    assert_one_line_exit_2(_estimate(frame, "depth_tenth_mm"), capsys, "wrong unit", "too large",
                           "depth_scale 1 -> 0.1 mm per unit")


def test_depth_in_the_right_unit_keeps_its_pose(frame, capsys):
    import json

    rc, err, out, _ = run_main(_estimate(frame, "depth"), capsys)
    assert rc == 0, err
    est = json.loads(out)
    assert est["ok"] and 0.38 < est["T_obj2cam"][2][3] < 0.48  # the box centre just behind its face at 38 cm


def test_the_estimator_entry_point_refuses_it_too(frame):
    """``make_estimator`` (estimate, predict, the benches) gates the depth unit before estimating."""
    from sinref_app.app.estimators import make_estimator
    from sinref_app.io.images import read_mask, read_rgb
    from sinref_app.io.reference import load_reference

    reference = load_reference(frame["reference"])
    rgb, mask = read_rgb(frame["rgb"]), read_mask(frame["mask"])
    depth_m = reference.depth_m.copy()
    est = make_estimator("centroid")
    ok = est.estimate(reference, rgb, depth_m, frame["K"], mask)
    assert ok.ok and 0.38 < ok.T_obj2cam[2, 3] < 0.48
    with pytest.raises(DepthUnitError, match="multiply the depth scale by 10"):
        est.estimate(reference, rgb, depth_m * 0.1, frame["K"], mask)


def test_valid_views_that_differ_in_one_measure_pass(frame):
    """A small visible sliver (extent far below the box) or a query much farther than the reference
    view (median depth far above it) alone is no unit error."""
    from sinref_app.estimation.plausibility import check_depth_unit
    from sinref_app.io.reference import load_reference

    reference = load_reference(frame["reference"])
    K = frame["K"]
    sliver = np.zeros((H, W), bool)
    sliver[55:63, 75:83] = True  # 8 px: 1.5 cm of a 0.17 m box, at the reference's depth
    d = np.where(sliver, 0.38, 0.0)
    check_depth_unit(reference, d, K, sliver)
    far = np.zeros((H, W), bool)
    far[53:67, 73:87] = True  # the same box at 1.5 m (4x the reference's distance): 14 px
    check_depth_unit(reference, np.where(far, 1.5, 0.0), K, far)
    with pytest.raises(DepthUnitError):
        check_depth_unit(reference, d * 0.1, K, sliver)  # a sliver 10x nearer: both measures agree


# --- 4. synth: build beside --out, swap in at the end ---------------------------------------------


def _dataset(folder: Path, tag: str) -> Path:
    (folder / "test" / "000000").mkdir(parents=True)
    (folder / "refs.json").write_text(f'{{"tag": "{tag}"}}')
    (folder / "test" / "000000" / "scene_gt.json").write_text("{}")
    return folder


def _cfg(out: Path):
    from sinref_app.sim.generate import SynthConfig

    return SynthConfig(out=out, objects=())


def _fake_build(tag: str, fail: bool = False):
    from sinref_app.sim.generate import GenerationResult

    def build(cfg):
        out = Path(cfg.out)
        assert out.name.startswith(".") and ".partial-" in out.name  # a hidden sibling, not --out
        (out / "models").mkdir()
        (out / "models" / "models_info.json").write_text("{}")
        if fail:
            raise KeyboardInterrupt  # Ctrl-C half-way
        _dataset(out / "x", tag)
        for p in (out / "x").iterdir():
            p.rename(out / p.name)
        (out / "x").rmdir()
        return GenerationResult(out, 1, 1, 0.1)

    return build


def test_synth_failure_leaves_the_previous_set(tmp_path):
    from sinref_app.sim.generate import generate_replacing

    out = _dataset(tmp_path / "set", "old")
    with pytest.raises(KeyboardInterrupt):
        generate_replacing(_cfg(out), force=True, build=_fake_build("new", fail=True))
    assert (out / "refs.json").read_text() == '{"tag": "old"}' and not (out / "models").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]  # no build folder, no .bak


def test_synth_success_swaps_in_and_keeps_a_bak(tmp_path):
    from sinref_app.sim.generate import generate_replacing

    out = _dataset(tmp_path / "set", "old")
    res, bak = generate_replacing(_cfg(out), force=True, build=_fake_build("new"))
    assert res.root == out and (out / "refs.json").read_text() == '{"tag": "new"}'
    assert bak is not None and (bak / "refs.json").read_text() == '{"tag": "old"}'
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["set", bak.name])
    with pytest.raises(SimulationError, match="--force"):
        generate_replacing(_cfg(out), force=False, build=_NoWork("the generation"))


_KILLED_BUILD = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from sinref_app.sim.generate import SynthConfig, generate_replacing

    def build(cfg):
        (Path(cfg.out) / "models").mkdir()
        (Path(cfg.out) / "models" / "obj_000001.ply").write_text("half")
        print(cfg.out, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)  # killed mid-build

    generate_replacing(SynthConfig(out=Path(sys.argv[1]), objects=()), force=True, build=build)
""")


def test_synth_killed_midway_leaves_the_previous_set_and_the_next_run_cleans_up(tmp_path):
    from sinref_app.sim.generate import generate_replacing

    out = _dataset(tmp_path / "set", "old")
    proc = subprocess.run([sys.executable, "-c", _KILLED_BUILD, str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    partial = Path(proc.stdout.strip())
    assert partial.parent == tmp_path and partial.name.startswith(".set.partial-") and partial.is_dir()
    assert (out / "refs.json").read_text() == '{"tag": "old"}' and not (out / "models").exists()
    res, bak = generate_replacing(_cfg(out), force=True, build=_fake_build("new"))
    assert not partial.exists()  # the killed run's build folder is gone
    assert (out / "refs.json").read_text() == '{"tag": "new"}' and (bak / "refs.json").read_text() == '{"tag": "old"}'


_PARENT_OF_A_WORKER = textwrap.dedent("""
    import os, signal, subprocess, sys
    child = subprocess.Popen([sys.executable, "-c",
        "import os, time; from sinref_app.sim.generate import die_with_parent; "
        "die_with_parent(os.getppid()); print('armed', flush=True); time.sleep(120)"], stdout=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "armed"
    print(child.pid, flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
""")


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")  # a zombie has died (only its exit status waits to be collected)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux-only")
def test_synth_workers_die_with_a_killed_parent():
    proc = subprocess.run([sys.executable, "-c", _PARENT_OF_A_WORKER], capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    pid = int(proc.stdout.strip())
    deadline = time.monotonic() + 10
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    if _alive(pid):
        os.kill(pid, signal.SIGKILL)
        pytest.fail("the worker outlived its killed parent")



def test_grasp_all_report_path_refused_before_the_cell_opens(a_file, tmp_path, capsys, monkeypatch):
    """`grasp-all --json` (and the trials' `--out`) that cannot be written is refused before any
    cell is opened, so a finished run's report is never lost."""
    import sinref_app.app.cell as cell

    monkeypatch.setattr(cell.CellSession, "open", _NoWork("opening the cell"))
    assert_one_line_exit_2(["grasp-all", "--sim", "--confirm", "--json", a_file / "r.json"], capsys,
                           "--json", "is a file, not a folder", max_s=2)
    assert_one_line_exit_2(["grasp-all", "--sim", "--confirm", "--json", tmp_path / "r.txt"], capsys,
                           "--json", ".json", max_s=2)
    assert_one_line_exit_2(["grasp-all", "--sim", "--confirm", "--out", a_file / "refs"], capsys,
                           "--out", "is a file, not a folder", max_s=2)
    assert_one_line_exit_2(["grasp-all", "--camera", "sim://", "--json", a_file / "r.json"], capsys,
                           "--json", max_s=2)
