"""Empty image panels say what to do next, and keep saying it through resizes (issue 37)."""

from __future__ import annotations

import numpy as np

from sinref_app.ui.images import ImageView


def test_placeholder_survives_resize_and_returns_after_the_image_is_cleared(qtbot):
    v = ImageView("press Find")
    qtbot.addWidget(v)
    v.show()
    v.resize(400, 300)
    v.resize(800, 500)  # each resize rescales: this used to clear the text
    qtbot.waitUntil(lambda: v.width() == 800)
    assert v.showing_placeholder and v.text() == "press Find"
    v.set_image(np.zeros((20, 30, 3), np.uint8))
    assert not v.showing_placeholder and not v.pixmap().isNull()
    v.set_image(None)
    v.resize(500, 400)
    assert v.showing_placeholder and v.text() == "press Find"
    v.set_placeholder("connect first")
    assert v.text() == "connect first"


def test_every_empty_panel_of_the_window_shows_its_placeholder_after_resize(qtbot, make_window):
    win = make_window()
    win.resize(1280, 800)
    for name in ("devices", "calibration", "live", "grasp"):
        win.show_section(name)
        win.resize(1000, 700)
        win.resize(1280, 800)
        qtbot.wait(10)
        img = win.sections[name].image
        assert img.image is None
        assert img.showing_placeholder and len(img.text()) > 20, (name, img.text())
    assert "Connect" in win.sections["devices"].image.text()
