"""The type checker (mypy) passes on the packages that are held to it: the flows (``app``), the
grasp planning (``grasping``) and the geometry under both (``geometry``). More packages join as they are cleaned; the settings live in
pyproject.toml's ``[tool.mypy]``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

#: packages the type checker must pass on
TYPE_CHECKED = ("sinref_app.app", "sinref_app.grasping", "sinref_app.geometry")

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(600)
def test_mypy_passes_on_the_checked_packages():
    args = [sys.executable, "-m", "mypy", "--no-incremental", "--config-file", str(ROOT / "pyproject.toml")]
    for pkg in TYPE_CHECKED:
        args += ["-p", pkg]
    r = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
