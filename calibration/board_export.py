"""Printable ChArUco boards at true scale: PDF (vector page of exact size) or PNG with DPI.

The PDF is a matplotlib figure whose size is the board plus a white margin, in inches, with the
board image placed on exactly the board's physical extent; printing at 100 % ("actual size", no
"fit to page") gives squares of ``square_length_m``. The PNG carries its DPI in the pHYs chunk.
"""

from __future__ import annotations

import os
import zlib
import struct
from pathlib import Path

import numpy as np

from sinref_app.calibration.boards import BoardSpec
from sinref_app.calibration.charuco import render_board_image
from sinref_app.io.atomic import atomic_write_bytes

INCH_M = 0.0254


def board_pixels(spec: BoardSpec, dpi: float) -> int:
    """Pixels per square at ``dpi`` (rounded; the exact scale is then set by the file's DPI/size)."""
    return max(8, int(round(spec.square_length_m / INCH_M * dpi)))


def _png_with_dpi(img: np.ndarray, dpi: float) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError("PNG encoding failed")
    data = buf.tobytes()
    ppm = int(round(dpi / INCH_M))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    # insert right after IHDR (8-byte signature + 25-byte IHDR chunk)
    return data[:33] + chunk + data[33:]


def export_board(spec: BoardSpec, out: str | os.PathLike, *, dpi: float = 300.0, margin_m: float = 0.01) -> Path:
    """Write the board as ``.pdf`` or ``.png`` at true scale; returns the path.

    ``margin_m``: white border around the chessboard (metres). The PNG's pixel pitch is exactly
    ``square_length_m / px_per_square``; its pHYs DPI is that pitch rounded to a pixel per metre.
    """
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".pdf", ".png"):
        raise ValueError(f"board export supports .pdf and .png, got {out.suffix!r}")
    pps = board_pixels(spec, dpi)
    true_dpi = pps / (spec.square_length_m / INCH_M)
    margin_px = int(round(margin_m / spec.square_length_m * pps))
    img = render_board_image(spec, pps, margin_px)
    if suffix == ".png":
        return atomic_write_bytes(out, _png_with_dpi(img, true_dpi))
    import io

    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    w_m, h_m = spec.size_m
    fw, fh = (w_m + 2 * margin_m) / INCH_M, (h_m + 2 * margin_m) / INCH_M
    fig = Figure(figsize=(fw, fh))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_axis_off()
    # the image (margin included) spans the whole page: extent in metres
    ax.imshow(img, cmap="gray", vmin=0, vmax=255, interpolation="nearest",
              extent=(0.0, w_m + 2 * margin_m, 0.0, h_m + 2 * margin_m), aspect="auto")
    ax.set_xlim(0.0, w_m + 2 * margin_m)
    ax.set_ylim(0.0, h_m + 2 * margin_m)
    fig.text(0.01, 0.003, f"{spec.name}: {spec.squares_x}x{spec.squares_y}, square {spec.square_length_m * 1e3:g} mm,"
             f" marker {spec.marker_length_m * 1e3:g} mm, {spec.dictionary}. Print at 100 %.", fontsize=5, color="0.4")
    buf = io.BytesIO()
    fig.savefig(buf, format="pdf", dpi=true_dpi)
    return atomic_write_bytes(out, buf.getvalue())
