"""Devices section: device URLs, connect/disconnect, status, alarms + acknowledge, live camera image.

Status and frames are read on a one-thread pool (never on the GUI thread: a simulated render holds
the cell for tens of milliseconds), one poll in flight at a time; while a job runs only the robot's
status is read (frames and the gripper belong to the job).
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QObject, QRunnable, QThreadPool, QTimer, Signal
from PySide6.QtWidgets import (QCheckBox, QComboBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel, QListWidget,
                               QPushButton, QVBoxLayout, QWidget)

from sinref_app.drivers.registry import CAMERA_SCHEMES, GRIPPER_SCHEMES, ROBOT_SCHEMES
from sinref_app.ui.images import ImageView

URL_EXAMPLES = {
    "camera": ["sim://", "realsense://", "replay:///path/to/bop/scene"],
    "robot": ["sim://", "hses://192.168.255.1", "ur://192.168.1.10"],
    "gripper": ["sim://", "dh-modbus:///dev/ttyUSB0?baud=115200&id=1", "dh-modbus-tcp://HOST:PORT?id=1",
                "dh-can://can0?id=1"],
}


DEVICES_PLACEHOLDER_OFF = "No camera image: not connected.\nPress Connect (Ctrl+D) to open the devices above."
DEVICES_PLACEHOLDER_WAIT = "Connected: waiting for the first camera image ..."
DEVICES_PLACEHOLDER_NO_LIVE = "Live camera image is off: tick 'Live camera image' to see the camera."


def _short(url: str, n: int = 40) -> str:
    """A URL cut to ``n`` characters with an ellipsis (a label cannot wrap a URL)."""
    return url if len(url) <= n else url[: n - 1] + "\u2026"


class _PollSignals(QObject):
    polled = Signal(object)


class _Poll(QRunnable):
    def __init__(self, session, want_frame: bool, want_gripper: bool, sig: _PollSignals) -> None:
        super().__init__()
        self.session, self.want_frame, self.want_gripper, self.sig = session, want_frame, want_gripper, sig

    def run(self) -> None:
        out: dict = {}
        s = self.session
        try:
            st = s.robot.status()
            out["robot"] = st
            out["fault"] = s.robot.fault
        except Exception as e:
            out["robot_error"] = str(e)
        if self.want_gripper:
            try:
                out["gripper"] = s.gripper.status()
            except Exception as e:
                out["gripper_error"] = str(e)
        if self.want_frame:
            try:
                out["frame"] = s.capture()
            except Exception as e:
                out["frame_error"] = str(e)
        self.sig.polled.emit(out)


class DevicesSection(QWidget):
    """See module docstring."""

    title = "Devices"

    def __init__(self, ctl, parent=None) -> None:
        super().__init__(parent)
        self.ctl = ctl
        self._pool = QThreadPool(self)
        self._pool.setMaxThreadCount(1)
        self._polling = False
        self._sig = _PollSignals()
        self._sig.polled.connect(self._on_polled)
        self.last_status: dict = {}

        urls = QGroupBox("Device URLs")
        form = QFormLayout(urls)
        self.url_edits: dict[str, QComboBox] = {}
        for kind, schemes in (("camera", CAMERA_SCHEMES), ("robot", ROBOT_SCHEMES), ("gripper", GRIPPER_SCHEMES)):
            cb = QComboBox()
            cb.setEditable(True)
            cb.addItems(URL_EXAMPLES[kind])
            cb.setCurrentText(getattr(ctl.settings, f"{kind}_url"))
            cb.setToolTip(f"{kind} schemes: " + ", ".join(f"{s}://" for s in schemes))
            form.addRow(f"{kind.capitalize()}", cb)
            self.url_edits[kind] = cb
        row = QHBoxLayout()
        self.connect_btn = QPushButton("Connect (Ctrl+D)")
        self.disconnect_btn = QPushButton("Disconnect")
        self.connect_btn.clicked.connect(self.connect_devices)
        self.disconnect_btn.clicked.connect(ctl.disconnect_devices)
        row.addWidget(self.connect_btn)
        row.addWidget(self.disconnect_btn)
        form.addRow(row)

        status = QGroupBox("Status")
        sform = QFormLayout(status)
        self.conn_label = QLabel("not connected")
        self.robot_label = QLabel("-")
        self.gripper_label = QLabel("-")
        self.camera_label = QLabel("-")
        # long URLs wrap instead of being cut at the group's edge ("connected: ... sim:/")
        for w in (self.conn_label, self.robot_label, self.gripper_label, self.camera_label):
            w.setWordWrap(True)
        sform.addRow("Connection", self.conn_label)
        sform.addRow("Robot", self.robot_label)
        sform.addRow("Gripper", self.gripper_label)
        sform.addRow("Camera", self.camera_label)

        alarms = QGroupBox("Alarms and faults")
        av = QVBoxLayout(alarms)
        self.alarm_list = QListWidget()
        self.alarm_list.setMaximumHeight(90)
        self.ack_btn = QPushButton("Acknowledge (Ctrl+Shift+A)")
        self.ack_btn.clicked.connect(ctl.acknowledge)
        av.addWidget(self.alarm_list)
        av.addWidget(self.ack_btn)

        left = QVBoxLayout()
        left.addWidget(urls)
        left.addWidget(status)
        left.addWidget(alarms)
        left.addStretch(1)
        right = QVBoxLayout()
        self.live_check = QCheckBox("Live camera image")
        self.live_check.setChecked(True)
        self.image = ImageView(DEVICES_PLACEHOLDER_OFF)
        self.live_check.toggled.connect(lambda _on: self._update_placeholder())
        right.addWidget(self.live_check)
        right.addWidget(self.image, 1)
        lay = QHBoxLayout(self)
        lw = QWidget()
        lw.setLayout(left)
        lw.setMaximumWidth(430)
        lay.addWidget(lw)
        lay.addLayout(right, 1)

        self.timer = QTimer(self)
        self.timer.timeout.connect(self.poll)
        self.timer.start(int(max(0.1, min(ctl.settings.live_period_s, 2.0)) * 1000 // 2))
        ctl.session_changed.connect(self._session_changed)
        ctl.stopped.connect(lambda r: self.poll())
        ctl.acknowledged.connect(self.poll)
        self._session_changed(ctl.session)

    # ------------------------------------------------------------------ actions
    def connect_devices(self) -> None:
        urls = {k: cb.currentText().strip() for k, cb in self.url_edits.items()}
        try:
            self.ctl.update_settings(camera_url=urls["camera"], robot_url=urls["robot"], gripper_url=urls["gripper"])
        except Exception as e:
            self.ctl.error(str(e))
            return
        self.conn_label.setText("connecting ...")
        self.ctl.connect_devices(on_error=lambda msg: self.conn_label.setText(f"not connected: {msg.splitlines()[0]}"))

    def toggle_connection(self) -> None:
        if self.ctl.session is None:
            self.connect_devices()
        else:
            self.ctl.disconnect_devices()

    def _session_changed(self, session) -> None:
        on = session is not None
        self.connect_btn.setEnabled(not on)
        self.disconnect_btn.setEnabled(on)
        for cb in self.url_edits.values():
            cb.setEnabled(not on)
        if on:
            # what the operator asked for (short: "sim://"); what it resolved to (a long endpoint URL
            # without spaces, which cannot wrap) goes into the tooltip
            asked = getattr(session, "requested_urls", None) or getattr(session, "urls", {})
            urls = getattr(session, "urls", {})
            self.conn_label.setText("connected: " + ", ".join(f"{k} {_short(v)}" for k, v in asked.items()))
            self.conn_label.setToolTip("\n".join(f"{k}: {v}" for k, v in urls.items()))
            self.camera_label.setText(f"{getattr(session.camera, 'serial', '?')}, "
                                      f"{session.camera.intrinsics.width}x{session.camera.intrinsics.height}")
            self.poll()
        else:
            self.image.set_image(None)  # a stale frame of a closed cell would look live
            self.conn_label.setText("not connected")
            self.robot_label.setText("-")
            self.gripper_label.setText("-")
            self.camera_label.setText("-")
        self._update_placeholder()

    def _update_placeholder(self) -> None:
        """The empty camera panel says what to do next: connect, wait, or turn the live image on."""
        if self.ctl.session is None:
            self.image.set_placeholder(DEVICES_PLACEHOLDER_OFF)
        elif not self.live_check.isChecked():
            self.image.set_placeholder(DEVICES_PLACEHOLDER_NO_LIVE)
        else:
            self.image.set_placeholder(DEVICES_PLACEHOLDER_WAIT)

    # ------------------------------------------------------------------ polling
    def poll(self) -> None:
        s = self.ctl.session
        if s is None or self._polling:
            return
        self._polling = True
        idle = not self.ctl.runner.busy
        want = self.live_check.isChecked() and self.isVisible() and idle
        # the running job owns the gripper: a status read is not side-effect free on every backend
        # (the simulated gripper updates its caught/dropped latch on each read)
        self._pool.start(_Poll(s, want, idle, self._sig))

    def _on_polled(self, out: dict) -> None:
        self._polling = False
        self.last_status = out
        if self.ctl.session is None:
            return
        st = out.get("robot")
        alarms: list[str] = []
        if st is not None:
            p = np.round(np.asarray(st.T_flange2base)[:3, 3] * 1000).astype(int).tolist()
            self.robot_label.setText(f"{st.mode.value}, servo {'on' if st.servo_on else 'off'}, "
                                     f"{'moving' if st.moving else 'idle'}; flange at {p} mm")
            alarms += [f"robot alarm: {a}" for a in st.alarms]
        else:
            self.robot_label.setText(f"unreadable: {out.get('robot_error')}")
            alarms.append(f"robot status unreadable: {out.get('robot_error')}")
        if out.get("fault"):
            alarms.append(f"safety fault latched: {out['fault']}")
        g = out.get("gripper")
        if g is None and "gripper_error" not in out:
            pass  # not read while a job runs
        elif g is not None:
            mm = f", {g.position_mm:.1f} mm" if g.position_mm is not None else ""
            self.gripper_label.setText(f"{g.state.value}, open {g.position * 100:.0f} %{mm}")
        else:
            self.gripper_label.setText(f"unreadable: {out.get('gripper_error')}")
        if [self.alarm_list.item(i).text() for i in range(self.alarm_list.count())] != alarms:
            self.alarm_list.clear()
            self.alarm_list.addItems(alarms or [])
        self.ack_btn.setEnabled(bool(alarms))
        if "frame" in out:
            self.image.set_image(out["frame"].rgb)
        elif "frame_error" in out:
            self.camera_label.setText(f"frame failed: {out['frame_error']}")

    def shutdown(self) -> None:
        self.timer.stop()
        self._pool.waitForDone(5000)
