"""Where SinRef Studio finds the shared third-party data (object models, real frames, calibration sets)."""

from __future__ import annotations

import os
from pathlib import Path

#: where this workplace keeps the shared data when it is not next to the checkout
WORKPLACE_SHARED_DATA = Path("/work/shared/data")


def shared_data_root() -> Path:
    """``$SINREF_DATA``, else ``shared/data`` beside the repository (or beside one of its parent
    folders), else the workplace's ``/work/shared/data``."""
    env = os.environ.get("SINREF_DATA")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[1]
    for folder in (repo, *repo.parents):
        cand = folder.parent / "shared" / "data"
        if cand.is_dir():
            return cand
    return WORKPLACE_SHARED_DATA
