"""NumPy images in Qt: RGB uint8 arrays to ``QImage`` and a label that shows one scaled to fit."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtGui import QImage, QPixmap
from PySide6.QtWidgets import QLabel, QSizePolicy


def to_qimage(rgb: np.ndarray) -> QImage:
    """A deep-copied ``QImage`` of an (H, W, 3) RGB or (H, W) grey uint8 array."""
    a = np.ascontiguousarray(rgb)
    if a.dtype != np.uint8:
        a = np.clip(a, 0, 255).astype(np.uint8)
    if a.ndim == 2:
        h, w = a.shape
        return QImage(a.data, w, h, w, QImage.Format.Format_Grayscale8).copy()
    h, w, _ = a.shape
    return QImage(a.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()


class ImageView(QLabel):
    """Shows the last image set, scaled to the label keeping its aspect ratio."""

    def __init__(self, placeholder: str = "no image", parent=None) -> None:
        super().__init__(placeholder, parent)
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.setMinimumSize(320, 240)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setStyleSheet("QLabel { background: #202124; color: #9aa0a6; }")
        self._pix: QPixmap | None = None
        self.image: np.ndarray | None = None

    def set_image(self, rgb: np.ndarray | None) -> None:
        self.image = None if rgb is None else np.asarray(rgb)
        self._pix = None if rgb is None else QPixmap.fromImage(to_qimage(rgb))
        self._rescale()

    def _rescale(self) -> None:
        if self._pix is None:
            self.setPixmap(QPixmap())
            return
        self.setPixmap(self._pix.scaled(self.size(), Qt.AspectRatioMode.KeepAspectRatio,
                                        Qt.TransformationMode.SmoothTransformation))

    def resizeEvent(self, e) -> None:  # noqa: N802 (Qt name)
        super().resizeEvent(e)
        self._rescale()
