"""Test configuration shared by every test.

- Qt runs offscreen unless ``--headed`` is given (pytest-qt, PySide6).
- ``hardware`` tests (a physical camera/robot/gripper) are deselected unless ``--hardware``.
- ``shared_data`` points at the real third-party data in ``../shared/data`` (read only).
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def _shared_data() -> Path:
    from sinref_app.paths import shared_data_root  # $SINREF_DATA, ../shared/data, /work/shared/data

    return shared_data_root()


SHARED_DATA = _shared_data()


def pytest_addoption(parser):
    parser.addoption("--headed", action="store_true", help="show Qt windows instead of rendering offscreen")
    parser.addoption("--hardware", action="store_true", help="run tests that need physical devices")


def pytest_configure(config):
    if not config.getoption("--headed"):
        os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    os.environ.setdefault("OMP_NUM_THREADS", "2")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--hardware"):
        return
    skip = pytest.mark.skip(reason="needs physical hardware; run with --hardware at the cell")
    for item in items:
        if "hardware" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.fail(f"shared data folder not found at {SHARED_DATA}; set SINREF_DATA")
    return SHARED_DATA


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT
