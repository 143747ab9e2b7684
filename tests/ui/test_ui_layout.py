"""The window fits a 1280 x 800 screen and no label or button of any section is cut off there."""

from __future__ import annotations

from PySide6.QtWidgets import QCheckBox, QLabel, QPushButton


def _clipped(win) -> list[str]:
    out = []
    for w in win.findChildren(QLabel):
        if not w.isVisible() or w.wordWrap() or not w.text() or (w.pixmap() is not None and not w.pixmap().isNull()):
            continue
        need = max(w.fontMetrics().horizontalAdvance(line) for line in w.text().split("\n"))
        if need > w.contentsRect().width() + 1:
            out.append(f"label {w.text()[:50]!r}: {need} > {w.contentsRect().width()} px")
    for w in win.findChildren(QPushButton) + win.findChildren(QCheckBox):
        if w.isVisible() and w.minimumSizeHint().width() > w.width() + 1:
            out.append(f"button {w.text()!r}: {w.minimumSizeHint().width()} > {w.width()} px")
    return out


def test_the_window_fits_1280_by_800_with_nothing_clipped(qtbot, make_window):
    win = make_window()
    hint = win.minimumSizeHint()
    assert hint.width() <= 1280 and hint.height() <= 800, hint
    win.resize(1280, 800)
    qtbot.waitUntil(lambda: win.height() == 800 and win.width() == 1280, timeout=2000)
    for name in win.sections:
        win.show_section(name)
        qtbot.wait(5)
        assert _clipped(win) == [], name


def test_a_long_device_url_does_not_widen_the_window(qtbot, make_window):
    import threading
    from types import SimpleNamespace as NS

    win = make_window()
    win.resize(1280, 800)
    win.sections["devices"].timer.stop()
    long_url = "hses://127.0.0.1:36213?axes=7&pulses_per_rad=" + ",".join(["100000"] * 7) + "&timeout=20&retries=1"
    win.ctl.session = NS(robot=NS(fault=None), stopped=threading.Event(), requested_urls={"robot": long_url},
                         urls={"robot": long_url})
    try:
        win.banner.refresh()
        qtbot.wait(20)
        assert win.banner.state.state == "connected" and len(win.banner.text()) < 90
        assert win.minimumSizeHint().width() <= 1280 and win.width() == 1280
    finally:
        win.ctl.session = None
