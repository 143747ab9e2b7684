"""Calibration section: live board detection, the hand-eye wizard (sampled poses, each motion
confirmed, solve, residuals, accept/reject), the TCP five-point wizard and intrinsics; accepted
results are stored in the project folder (``calibrations/*.json``, atomic, earlier kept).

All work runs through :mod:`sinref_app.app.calibration_flow` on the worker thread.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (QCheckBox, QComboBox, QDoubleSpinBox, QFormLayout, QGroupBox, QHBoxLayout, QLabel,
                               QPlainTextEdit, QPushButton, QScrollArea, QSpinBox, QVBoxLayout, QWidget)

from sinref_app.app import calibration_flow as cf
from sinref_app.errors import SinrefError
from sinref_app.geometry.transforms import invert_T, look_at, rotation_angle
from sinref_app.ui.images import ImageView


class CalibrationSection(QWidget):
    """See module docstring. ``pending`` holds the solved, not yet accepted record per kind."""

    title = "Calibration"

    def __init__(self, ctl, parent=None) -> None:
        super().__init__(parent)
        self.ctl = ctl
        self.board_view: cf.BoardView | None = None
        self.board_T_flange2base: np.ndarray | None = None
        self.handeye_run: cf.HandEyeRun | None = None
        self.pending: dict[str, dict] = {}
        self.tcp = cf.TcpWizard()
        from sinref_app.calibration.boards import list_boards

        self.image = ImageView("No board image yet.\nConnect the devices (Ctrl+D), then press 'Camera over the board'"
                               " and Detect board (Ctrl+B): the board's corners and axes appear here.")
        # board
        board_box = QGroupBox("Board")
        bf = QFormLayout(board_box)
        self.board = QComboBox()
        self.board.addItems(list_boards())
        self.board.setCurrentText(cf.DEFAULT_BOARD)
        self.board_x = QDoubleSpinBox(minimum=-1.5, maximum=1.5, singleStep=0.01, decimals=3, value=0.40)
        self.board_y = QDoubleSpinBox(minimum=-1.5, maximum=1.5, singleStep=0.01, decimals=3, value=-0.34)
        xy = QHBoxLayout()
        xy.addWidget(self.board_x)
        xy.addWidget(self.board_y)
        self.over_btn = QPushButton("Camera over the board")
        self.detect_btn = QPushButton("Detect board (Ctrl+B)")
        self.live_detect = QCheckBox("Live detection")
        self.live_detect.setToolTip("detect the board again after each result while no other job runs")
        self.board_label = QLabel("-")
        self.board_label.setWordWrap(True)
        bf.addRow("Board", self.board)
        bf.addRow("Centre x, y (m, base)", xy)
        bf.addRow(self.over_btn)
        bf.addRow(self.detect_btn)
        bf.addRow(self.live_detect)
        bf.addRow(self.board_label)
        self.over_btn.clicked.connect(self.camera_over_board)
        self.detect_btn.clicked.connect(self.detect)
        # hand-eye
        he = QGroupBox("Hand-eye (eye-in-hand)")
        hf = QFormLayout(he)
        self.n_poses = QSpinBox(minimum=4, maximum=30, value=8)
        self.confirm_each = QCheckBox("Confirm each motion")
        self.confirm_each.setChecked(True)
        self.handeye_btn = QPushButton("Run hand-eye wizard (Ctrl+H)")
        self.handeye_btn.clicked.connect(self.run_handeye)
        self.accept_btn = QPushButton("Accept")
        self.reject_btn = QPushButton("Reject")
        self.accept_btn.clicked.connect(lambda: self.accept("hand_eye"))
        self.reject_btn.clicked.connect(lambda: self.reject("hand_eye"))
        ar = QHBoxLayout()
        ar.addWidget(self.accept_btn)
        ar.addWidget(self.reject_btn)
        hf.addRow("Poses", self.n_poses)
        hf.addRow(self.confirm_each)
        hf.addRow(self.handeye_btn)
        hf.addRow(ar)
        # intrinsics
        intr = QGroupBox("Intrinsics")
        iv = QHBoxLayout(intr)
        self.intr_btn = QPushButton("Solve from the wizard's views")
        self.intr_accept = QPushButton("Accept")
        self.intr_btn.clicked.connect(self.solve_intrinsics)
        self.intr_accept.clicked.connect(lambda: self.accept("intrinsics"))
        iv.addWidget(self.intr_btn)
        iv.addWidget(self.intr_accept)
        # tcp
        tcp = QGroupBox("TCP five-point")
        tv = QVBoxLayout(tcp)
        r1 = QHBoxLayout()
        self.touch_btn = QPushButton("Record touch pose")
        self.touch_btn.clicked.connect(self.record_touch)
        self.tcp_count = QLabel("0 touch poses")
        r1.addWidget(self.touch_btn)
        r1.addWidget(self.tcp_count)
        r2 = QHBoxLayout()
        for which, label in (("ref", "Ref"), ("z", "+Z"), ("x", "+X")):
            b = QPushButton(label)
            b.clicked.connect(lambda _=False, w=which: self.record_axis(w))
            r2.addWidget(b)
        r3 = QHBoxLayout()
        self.tcp_solve = QPushButton("Solve TCP")
        self.tcp_accept = QPushButton("Accept")
        self.tcp_clear = QPushButton("Clear")
        self.tcp_solve.clicked.connect(self.solve_tcp)
        self.tcp_accept.clicked.connect(lambda: self.accept("tcp"))
        self.tcp_clear.clicked.connect(self.clear_tcp)
        for b in (self.tcp_solve, self.tcp_accept, self.tcp_clear):
            r3.addWidget(b)
        for r in (r1, r2, r3):
            tv.addLayout(r)
        self.results = QPlainTextEdit()
        self.results.setReadOnly(True)
        self.results.setMaximumHeight(160)
        self.stored = QLabel("no project")
        self.stored.setWordWrap(True)

        left = QVBoxLayout()
        for w in (board_box, he, intr, tcp, self.stored):
            left.addWidget(w)
        left.addStretch(1)
        lw = QWidget()
        lw.setLayout(left)
        # the four groups are taller than a 1280 x 800 window leaves: they scroll instead of
        # pushing the window past the screen (and clipping the rest)
        scroll = QScrollArea()
        scroll.setWidget(lw)
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QScrollArea.Shape.NoFrame)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        scroll.setMinimumWidth(lw.sizeHint().width() + 16)
        scroll.setMaximumWidth(420)
        self.results.setMaximumHeight(120)
        right = QVBoxLayout()
        right.addWidget(self.image, 1)
        right.addWidget(self.results)
        lay = QHBoxLayout(self)
        lay.addWidget(scroll)
        lay.addLayout(right, 1)
        ctl.project_changed.connect(lambda p: self.show_stored())
        from PySide6.QtCore import QTimer

        self._live_timer = QTimer(self)
        self._live_timer.setSingleShot(True)
        self._live_timer.timeout.connect(self._live_again)
        self.live_detect.toggled.connect(lambda on: self.detect() if on and not ctl.runner.busy else None)
        ctl.stopped.connect(lambda r: self.live_detect.setChecked(False))
        self._update_buttons()
        self.show_stored()

    # ------------------------------------------------------------------ helpers
    def _say(self, text: str) -> None:
        self.results.appendPlainText(text)

    def _update_buttons(self) -> None:
        self.accept_btn.setEnabled("hand_eye" in self.pending)
        self.reject_btn.setEnabled("hand_eye" in self.pending)
        self.intr_accept.setEnabled("intrinsics" in self.pending)
        self.tcp_accept.setEnabled("tcp" in self.pending)
        self.intr_btn.setEnabled(self.handeye_run is not None and len(self.handeye_run.views) >= 3)

    def show_stored(self) -> None:
        p = self.ctl.project
        if p is None:
            self.stored.setText("no project: accepted calibrations are stored in the project folder")
            return
        lines = []
        for kind in ("hand_eye", "tcp", "intrinsics"):
            try:
                rec = p.load_calibration(kind)
            except SinrefError as e:
                lines.append(f"{kind}: unreadable ({e})")
                continue
            lines.append(f"{kind}: {rec['created_utc'] if rec else 'none'}")
        self.stored.setText("Stored: " + "; ".join(lines))

    def mount_guess(self) -> np.ndarray:
        """The first guess of T_cam2flange for planning: the project's calibration, else the session's."""
        p = self.ctl.project
        if p is not None:
            T = p.T_cam2flange()
            if T is not None:
                return T
        return np.asarray(self.ctl.require_session().T_cam2flange, float)

    def _board(self):
        from sinref_app.calibration.boards import load_board

        return load_board(self.board.currentText())

    # ------------------------------------------------------------------ board
    def camera_over_board(self) -> None:
        try:
            session = self.ctl.require_session()
            guess = self.mount_guess()
        except SinrefError as e:
            self.ctl.error(str(e))
            return
        centre = np.array([self.board_x.value(), self.board_y.value(), 0.0])
        T_cam2base = look_at(centre + [0.0, 0.0, 0.40], centre, up=(1.0, 0.3, 0.0))
        T = T_cam2base @ invert_T(guess)

        def job(state):
            state.progress(0.2, "camera over the board")
            session.move(T)
            return None

        self.ctl.run_job("camera over board", job, on_done=lambda _: self.detect())

    def detect(self) -> None:
        try:
            session = self.ctl.require_session()
            board = self._board()
        except SinrefError as e:
            self.ctl.error(str(e))
            return

        def job(state):
            frame, T = session.capture_posed()
            return cf.detect_live(frame, board), T

        self.ctl.run_job("detect board", job, on_done=self._detected)

    def _live_again(self) -> None:
        if self.live_detect.isChecked() and self.ctl.session is not None:
            if self.ctl.runner.busy:  # another job runs: try again later
                self._live_timer.start(int(self.ctl.settings.live_period_s * 1000))
            else:
                self.detect()

    def _detected(self, out) -> None:
        view, T = out
        if self.live_detect.isChecked():
            self._live_timer.start(int(self.ctl.settings.live_period_s * 1000))
        self.board_view, self.board_T_flange2base = view, T
        self.image.set_image(view.overlay)
        if view.T_board2cam is None:
            self.board_label.setText(f"{view.n_corners} corners; no pose: {view.reason}")
        else:
            d = float(np.linalg.norm(view.T_board2cam[:3, 3]))
            self.board_label.setText(f"{view.n_corners} corners, reprojection {view.rms_px:.2f} px, board at {d:.3f} m")

    # ------------------------------------------------------------------ hand-eye
    def run_handeye(self) -> None:
        try:
            self._run_handeye()
        except SinrefError as e:
            self.ctl.error(str(e))

    def _run_handeye(self) -> None:
        session = self.ctl.require_session()
        if self.board_view is None or self.board_view.T_board2cam is None:
            raise SinrefError("the board must be in view first: Camera over the board, then Detect board")
        guess = self.mount_guess()
        board = self._board()
        T_board2base = cf.board_in_base(self.board_T_flange2base, guess, self.board_view.T_board2cam)
        lim = self.ctl.settings.limits
        plan = cf.plan_handeye(T_board2base, board, guess, self.n_poses.value(), workspace_lo=lim.workspace_lo_m,
                               workspace_hi=lim.workspace_hi_m, camera=cf.camera_model(session.camera.intrinsics))
        approve = not self.confirm_each.isChecked()
        if approve and not self.ctl.asker("Hand-eye wizard", f"Visit {len(plan.T_flange2base)} poses around the "
                                                              "board without asking per motion?"):
            return
        T_back = session.T_flange2base()
        speed = self.ctl.settings.limits.move_speed_m_s
        self._say(f"hand-eye: {len(plan.T_flange2base)} planned poses ({plan.n_rejected} candidates rejected)")

        def job(state):
            return cf.run_handeye(session.robot, session.capture, board, plan, speed=speed,
                                  camera=cf.camera_model(session.camera.intrinsics), progress=state.progress,
                                  cancel=state.cancel, T_return=T_back)

        def done(run: cf.HandEyeRun) -> None:
            self.handeye_run = run
            if run.views:
                self.image.set_image(run.views[-1].overlay)
            if run.cancelled:
                self._say(f"hand-eye: cancelled after {len(run.views)} views")
            else:
                self.pending["hand_eye"] = run.record
                self._say("hand-eye: " + run.summary())
                X = run.result.X
                self._say(f"  T_cam2flange t = {np.round(X[:3, 3] * 1000, 2).tolist()} mm")
                try:
                    prev = self.mount_guess()
                    self._say(f"  vs the first guess: {np.linalg.norm(X[:3, 3] - prev[:3, 3]) * 1000:.1f} mm, "
                              f"{np.degrees(rotation_angle(prev[:3, :3].T @ X[:3, :3])):.2f} deg")
                except SinrefError:
                    pass
                for w in run.result.warnings:
                    self._say(f"  warning: {w}")
            for s in run.skipped:
                self._say(f"  skipped {s}")
            self._update_buttons()

        self.ctl.run_job("hand-eye wizard", job, approve_motions=approve, on_done=done)

    def solve_intrinsics(self) -> None:
        if self.handeye_run is None:
            self.ctl.error("run the hand-eye wizard first: its board views are the intrinsics input")
            return
        views = self.handeye_run.views

        def job(state):
            return cf.solve_intrinsics(views)

        def done(out) -> None:
            res, rec = out
            self.pending["intrinsics"] = rec
            cam = rec["result"]["camera"]
            self._say(f"intrinsics: rms {res.rms_px:.3f} px, fx {cam['fx']:.1f} fy {cam['fy']:.1f} "
                      f"cx {cam['cx']:.1f} cy {cam['cy']:.1f}")
            self._update_buttons()

        self.ctl.run_job("intrinsics", job, on_done=done)

    # ------------------------------------------------------------------ tcp
    def record_touch(self) -> None:
        try:
            T = self.ctl.require_session().T_flange2base()
        except SinrefError as e:
            self.ctl.error(str(e))
            return
        n = self.tcp.record_touch(T)
        self.tcp_count.setText(f"{n} touch poses")

    def record_axis(self, which: str) -> None:
        try:
            self.tcp.record_axis(which, self.ctl.require_session().T_flange2base())
            self._say(f"TCP: {which} pose recorded")
        except SinrefError as e:
            self.ctl.error(str(e))

    def clear_tcp(self) -> None:
        self.tcp.clear()
        self.pending.pop("tcp", None)
        self.tcp_count.setText("0 touch poses")
        self._update_buttons()

    def solve_tcp(self) -> None:
        try:
            res, rec = self.tcp.solve()
        except SinrefError as e:
            self.ctl.error(f"TCP: {e}")
            return
        self.pending["tcp"] = rec
        self._say(f"TCP: tool point {np.round(res.tool_point_flange_m * 1000, 2).tolist()} mm in the flange, "
                  f"rms {rec['residuals']['rms_mm']:.2f} mm, max {rec['residuals']['max_mm']:.2f} mm")
        self._update_buttons()

    # ------------------------------------------------------------------ accept / reject
    def accept(self, kind: str) -> None:
        rec = self.pending.get(kind)
        if rec is None:
            return
        if self.ctl.project is None:
            self.ctl.error("open a project first: accepted calibrations are stored in it")
            return
        try:
            path = self.ctl.project.save_calibration(kind, rec)
        except SinrefError as e:
            self.ctl.error(str(e))
            return
        self.pending.pop(kind)
        if kind == "hand_eye" and self.ctl.session is not None:
            self.ctl.session.T_cam2flange = np.asarray(rec["result"]["T_cam2flange"], float)
        self.ctl.info(f"{kind} calibration accepted and stored in {path}")
        self._update_buttons()
        self.show_stored()

    def reject(self, kind: str) -> None:
        if self.pending.pop(kind, None) is not None:
            self.ctl.info(f"{kind} calibration rejected (not stored)")
        self._update_buttons()
