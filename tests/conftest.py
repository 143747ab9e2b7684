"""Test configuration shared by every test.

- Qt runs offscreen unless ``--headed`` is given (pytest-qt, PySide6).
- ``hardware`` tests (a physical camera/robot/gripper) are deselected unless ``--hardware``.
- ``shared_data`` points at the real third-party data in ``../shared/data`` (read only). Without
  that folder the tests that need it are *skipped* with a message saying where it was looked for
  (``SINREF_REQUIRE_SHARED_DATA=1`` makes them fail instead, e.g. in CI); every other test runs.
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


def _missing_data_message() -> str:
    return (f"needs the shared data folder, not found at {SHARED_DATA} (set SINREF_DATA, or put shared/data beside"
            " the checkout)")


def _data_required() -> bool:
    return os.environ.get("SINREF_REQUIRE_SHARED_DATA", "") not in ("", "0")


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        (pytest.fail if _data_required() else pytest.skip)(_missing_data_message())
    return SHARED_DATA


def _mentions_shared_data(excinfo) -> bool:
    """The failure is about a file under the (missing) shared data folder."""
    root = str(SHARED_DATA)
    e = excinfo.value if excinfo is not None else None
    while e is not None:
        if root in str(e) or root in str(getattr(e, "filename", "") or ""):
            return True
        e = e.__cause__ or e.__context__
    return False


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Without the shared data folder, a test that fails reading a file inside it is reported as
    skipped (with where the folder was looked for), so a clone without the data still gives a
    clean run of everything else. The data present, nothing changes."""
    outcome = yield
    rep = outcome.get_result()
    if rep.failed and call.excinfo is not None and not SHARED_DATA.is_dir() and not _data_required() \
            and _mentions_shared_data(call.excinfo):
        rep.outcome = "skipped"
        rep.longrepr = (str(item.path), item.location[1] or 0, f"Skipped: {_missing_data_message()}")


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO_ROOT
