"""The wheel installs exactly one top-level import name, `sinref_app` (PyPI already has `drivers`)."""

import subprocess
import sys
import zipfile


def test_wheel_has_only_sinref_app_top_level(tmp_path, repo_root):
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(repo_root)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("sinref_studio-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        top_level = next(n for n in names if n.endswith("top_level.txt"))
        assert zf.read(top_level).decode().split() == ["sinref_app"]
        roots = {n.split("/")[0] for n in names if not n.endswith("/")}
        assert {r for r in roots if not r.endswith(".dist-info")} == {"sinref_app"}
        # the repo-root folders are shipped inside sinref_app
        for sub in ("ui", "drivers", "calibration", "assets"):
            assert f"sinref_app/{sub}/__init__.py" in names
        assert "sinref_app/drivers/interfaces.py" in names
        entry = zf.read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
        assert "sinref = sinref_app.cli.main:main" in entry


def test_wheel_ships_the_trained_checkpoint_and_board_definitions(tmp_path, repo_root):
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(tmp_path), str(repo_root)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = tmp_path.glob("sinref_studio-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for f in ("model.safetensors", "config.json", "TRAINING.md", "loss_curve.png"):
        assert f"sinref_app/assets/weights/cpu-small/{f}" in names
    assert any(n.startswith("sinref_app/assets/boards/") and n.endswith(".json") for n in names)
