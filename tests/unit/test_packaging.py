"""The wheel installs exactly one top-level import name, `sinref_app` (PyPI already has `drivers`),
and carries the shipped assets."""

import subprocess
import sys
import zipfile

import pytest


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory, repo_root) -> tuple[zipfile.ZipFile, list[str]]:
    out = tmp_path_factory.mktemp("wheel")
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(repo_root)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    (wheel,) = out.glob("sinref_studio-*.whl")
    zf = zipfile.ZipFile(wheel)
    return zf, zf.namelist()


def test_wheel_has_only_sinref_app_top_level(wheel_names):
    zf, names = wheel_names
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


def test_wheel_ships_the_trained_checkpoint_and_board_definitions(wheel_names):
    _, names = wheel_names
    for f in ("model.safetensors", "config.json", "TRAINING.md", "loss_curve.png"):
        assert f"sinref_app/assets/weights/cpu-small/{f}" in names
    assert any(n.startswith("sinref_app/assets/boards/") and n.endswith(".json") for n in names)
