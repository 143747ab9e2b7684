"""The one-way layers of pyproject.toml's [tool.importlinter] hold (PySide6 only in ui, torch only in
model, pybullet only in the simulator, lower layers never importing higher ones).

import-linter analyses a package on disk, and ``ui/``, ``drivers/``, ``calibration/`` are mapped
into ``sinref_app`` only when installed; so the sources are copied into the installed layout (Python
files only) and the linter runs there, in a subprocess whose ``sinref_app`` is that copy.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MAPPED = ("ui", "drivers", "calibration", "assets")


def _installed_layout(dest: Path) -> Path:
    only_py = shutil.ignore_patterns("__pycache__", "*.pyc", "*.png", "*.pdf", "*.safetensors", "*.json", "*.csv", "*.md", "*.txt")
    pkg = dest / "sinref_app"
    shutil.copytree(ROOT / "sinref_app", pkg, ignore=only_py)
    for name in MAPPED:
        shutil.copytree(ROOT / name, pkg / name, ignore=only_py)
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def _lint(tree: Path) -> subprocess.CompletedProcess:
    lint = Path(sys.executable).with_name("lint-imports")
    if not lint.exists():
        pytest.fail("import-linter is not installed (it is in the dev extra: pip install -e '.[dev]')")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(tree)  # the copy's sinref_app shadows the editable install
    return subprocess.run([str(lint), "--config", str(tree / "pyproject.toml"), "--no-cache"], cwd=tree, env=env,
                          capture_output=True, text=True, timeout=300)


def test_layer_contracts_hold(tmp_path):
    r = _lint(_installed_layout(tmp_path))
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert "broken" not in r.stdout.lower().replace("0 broken", "")


def test_a_lower_layer_importing_a_higher_one_is_caught(tmp_path):
    """The check can fail: geometry (the bottom layer) importing the window breaks the contract."""
    tree = _installed_layout(tmp_path)
    (tree / "sinref_app" / "geometry" / "_layer_probe.py").write_text("import sinref_app.ui\n")
    r = _lint(tree)
    assert r.returncode != 0
    assert "sinref_app.geometry is not allowed to import sinref_app.ui" in r.stdout
