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
    """Shows the last image set, scaled to the label keeping its aspect ratio; while there is none,
    the ``placeholder`` text says what to do next (kept through resizes and ``set_image(None)``)."""

    def __init__(self, placeholder: str = "no image", parent=None) -> None:
        super().__init__(placeholder, parent)
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.setMinimumSize(320, 240)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Expanding)
        self.setWordWrap(True)
        self.setStyleSheet("QLabel { background: #202124; color: #c8ccd0; font-size: 13pt; padding: 12px; }")
        self.placeholder = placeholder
        self._pix: QPixmap | None = None
        self.image: np.ndarray | None = None

    def set_placeholder(self, text: str) -> None:
        """Change the "what to do next" text (shown only while no image is set)."""
        self.placeholder = text
        if self._pix is None:
            self.setText(text)

    @property
    def showing_placeholder(self) -> bool:
        """True while the label shows the placeholder text instead of an image."""
        return self._pix is None and self.text() == self.placeholder

    def set_image(self, rgb: np.ndarray | None) -> None:
        self.image = None if rgb is None else np.asarray(rgb)
        self._pix = None if rgb is None else QPixmap.fromImage(to_qimage(rgb))
        self._rescale()

    def _rescale(self) -> None:
        if self._pix is None:
            # setPixmap(QPixmap()) would clear the label's text: the panel went black, without the
            # placeholder, on every resize before the first image
            if self.text() != self.placeholder:
                self.setText(self.placeholder)
            return
        self.setPixmap(self._pix.scaled(self.size(), Qt.AspectRatioMode.KeepAspectRatio,
                                        Qt.TransformationMode.SmoothTransformation))

    def resizeEvent(self, e) -> None:  # noqa: N802 (Qt name)
        super().resizeEvent(e)
        self._rescale()
