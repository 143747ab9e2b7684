"""Fuzz suite set-up: ``fuzzlib`` importable, hypothesis profile chosen by ``SINREF_FUZZ``."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import fuzzlib  # noqa: E402,F401  (registers the profiles)
