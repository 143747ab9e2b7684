"""A clone without ``shared/data`` still runs the tests that do not need it; those that do skip
with a message saying where the folder was looked for (``tests/conftest.py``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _pytest(env_extra: dict) -> subprocess.CompletedProcess:
    env = {**os.environ, "SINREF_DATA": "/nonexistent/shared/data", **env_extra}
    # one test reading a shared-data file (rosi yaml) and the pure ones of the same module
    return subprocess.run([sys.executable, "-m", "pytest", "tests/unit/test_calib_pose_files.py", "-q", "-rs",
                           "-p", "no:cacheprovider", "-k", "rosi or json or pairs"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=300)


def test_tests_needing_the_data_skip_with_where_it_was_looked_for():
    proc = _pytest({})
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "skipped" in proc.stdout and "passed" in proc.stdout, proc.stdout
    assert "needs the shared data folder, not found at /nonexistent/shared/data" in proc.stdout
