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
        # the contents rectangle, not the whole label: the padding must not crop the image
        self.setPixmap(self._pix.scaled(self.contentsRect().size(), Qt.AspectRatioMode.KeepAspectRatio,
                                        Qt.TransformationMode.SmoothTransformation))

    def _shown_rect(self) -> tuple[float, float, float] | None:
        """(x0, y0, scale) of the shown image in widget pixels (scale: widget px per image px)."""
        pm = self.pixmap()
        if self.image is None or pm is None or pm.isNull():
            return None
        cr = self.contentsRect()
        h, w = self.image.shape[:2]
        scale = pm.width() / w
        return cr.x() + (cr.width() - pm.width()) / 2.0, cr.y() + (cr.height() - pm.height()) / 2.0, scale

    def to_image(self, x: float, y: float) -> tuple[float, float] | None:
        """Image pixel (u, v; pixel centres at integers) under widget position (x, y); None off it."""
        r = self._shown_rect()
        if r is None:
            return None
        x0, y0, s = r
        u, v = (x - x0) / s - 0.5, (y - y0) / s - 0.5
        h, w = self.image.shape[:2]
        return (u, v) if -0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5 else None

    def to_widget(self, u: float, v: float) -> tuple[float, float] | None:
        """Widget position of image pixel (u, v) (the inverse of :meth:`to_image`)."""
        r = self._shown_rect()
        if r is None:
            return None
        x0, y0, s = r
        return x0 + (u + 0.5) * s, y0 + (v + 0.5) * s

    def resizeEvent(self, e) -> None:  # noqa: N802 (Qt name)
        super().resizeEvent(e)
        self._rescale()
