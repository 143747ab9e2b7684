"""Reading images with typed errors: RGB (uint8, RGB order), raw depth (uint16/float), masks (bool)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sinref_app.errors import CorruptFileError, InvalidDepthError, InvalidMaskError, MissingFileError


def _read(path: str | os.PathLike, flags: int) -> np.ndarray:
    import cv2

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(f"file not found: {path}")
    data = np.fromfile(str(path), dtype=np.uint8)
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise CorruptFileError(f"cannot decode image file {path} (corrupt or not an image)")
    return img


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 image in RGB order. Grey images are expanded to 3 channels."""
    import cv2

    img = _read(path, cv2.IMREAD_COLOR)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth_raw(path: str | os.PathLike) -> np.ndarray:
    """Raw single-channel depth (H, W) as stored (uint16 PNG, float TIFF/EXR, or .npy)."""
    import cv2

    path = Path(path)
    if path.suffix == ".npy":
        if not path.is_file():
            raise MissingFileError(f"file not found: {path}")
        try:
            d = np.load(path, allow_pickle=False)
        except Exception as e:  # numpy raises several types for bad files
            raise CorruptFileError(f"cannot read depth array {path}: {e}") from e
    else:
        d = _read(path, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_UNCHANGED)
    if d.ndim == 3:
        if d.shape[2] == 1:
            d = d[..., 0]
        else:
            raise CorruptFileError(f"depth image {path} has {d.shape[2]} channels; expected a single-channel image")
    if d.ndim != 2:
        raise CorruptFileError(f"depth image {path} has shape {d.shape}; expected a single-channel (H, W) image")
    if d.dtype in (np.uint8, np.int8, np.bool_) or not np.issubdtype(d.dtype, np.number) or np.iscomplexobj(d):
        # 8 bits cannot hold metric depth at any useful scale (256 steps): this is a visualisation
        raise InvalidDepthError(
            f"depth image {path} is {d.dtype} ({'8-bit' if d.dtype.itemsize == 1 else 'not a real number'}); expected"
            " metric depth: a 16-bit PNG in depth-scale units (e.g. millimetres), a float TIFF/EXR or a float/uint16 .npy"
            " (an 8-bit PNG is usually a depth visualisation saved by mistake)")
    return d


def read_mask(path: str | os.PathLike) -> np.ndarray:
    """(H, W) bool mask: any non-zero pixel is object."""
    import cv2

    m = _read(path, cv2.IMREAD_GRAYSCALE)
    mask = m > 0
    if not mask.any():
        raise InvalidMaskError(f"mask {path} is empty (no non-zero pixel)")
    return mask
