"""Files shipped with SinRef Studio (board definitions, trained weights). Use :func:`asset_path`."""

from pathlib import Path

ASSETS_DIR = Path(__file__).resolve().parent


def asset_path(*parts: str) -> Path:
    """Absolute path of a shipped asset, e.g. ``asset_path("boards", "charuco_5x7.json")``."""
    return ASSETS_DIR.joinpath(*parts)
