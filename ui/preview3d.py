"""3-D preview of the annotation: the points near the box and the box, rendered off screen by
Open3D (``open3d.visualization.rendering.OffscreenRenderer``; works without a display, also
under ``QT_QPA_PLATFORM=offscreen``). Qt-free: returns an RGB image the widget shows.

ONE renderer is created and reused (its first frame costs ~1.4 s, later ones tens of ms). The
points (up frame, metres) are taken and uploaded once per frame, around the proposal grown by
:data:`NEAR_BOX_M`; a key press only replaces the box and axes line sets (re-uploading the points
each press tripled the render time). The preview camera looks at the box centre from the annotated
camera's side, turned :data:`TURN_DEG` about the vertical and raised, so the box's depth (what
the image view cannot show) is visible.
"""

from __future__ import annotations

import atexit
import weakref

import numpy as np

from sinref_app.annotation.box import BOX_EDGES, Box, Rz, points_in_box

NEAR_BOX_M = 0.05
MAX_POINTS = 6000  # 20000 points cost ~110 ms CPU per render here, 6000 ~80 ms; the preview shows shape, not detail
TURN_DEG = 50.0
ELEV_DEG = 35.0
BACKGROUND = (0.12, 0.12, 0.14, 1.0)

_LIVE: "weakref.WeakSet[PreviewRenderer]" = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    # Filament aborts the process if a renderer is destroyed while its scene still holds
    # geometry (a PreconditionPanic at interpreter exit): empty every live scene first.
    for r in list(_LIVE):
        r.close()


class PreviewRenderer:
    """Reusable Open3D off-screen renderer of an annotation session (``render(session) -> rgb``)."""

    def __init__(self, width: int = 320, height: int = 240) -> None:
        import open3d as o3d

        self._o3d = o3d
        rendering = o3d.visualization.rendering
        self.size = (int(width), int(height))
        self.renderer = rendering.OffscreenRenderer(*self.size)
        self.renderer.scene.set_background(list(BACKGROUND))
        self._pts_mat = rendering.MaterialRecord()
        self._pts_mat.shader = "defaultUnlit"
        self._pts_mat.point_size = 2.0
        self._line_mat = rendering.MaterialRecord()
        self._line_mat.shader = "unlitLine"
        self._line_mat.line_width = 2.0
        self._frame_key = None
        self._P = np.zeros((0, 3))
        self._C = np.zeros((0, 3))
        _LIVE.add(self)

    def close(self) -> None:
        """Empty the scene and release the renderer (safe to call twice)."""
        r = getattr(self, "renderer", None)
        if r is not None:
            r.scene.clear_geometry()
            self.renderer = None
            del r
        self._frame_key = None

    def _points_for(self, session) -> None:
        key = (session.fingerprint, session.proposal.box)
        if key == self._frame_key:
            return
        geo = session.geometry
        grown = Box(session.proposal.box.centre_m, tuple(session.proposal.box.size + 2 * NEAR_BOX_M),
                    session.proposal.box.yaw_rad)
        idx = np.flatnonzero(geo.valid)
        P = geo.xyz_up.reshape(-1, 3)[idx].astype(np.float64)
        sel = points_in_box(P, grown)
        idx, P = idx[sel], P[sel]
        if len(P) > MAX_POINTS:
            keep = np.arange(0, len(P), int(np.ceil(len(P) / MAX_POINTS)))
            idx, P = idx[keep], P[keep]
        self._P = P
        self._C = session.rgb.reshape(-1, 3)[idx].astype(np.float64) / 255.0
        self._frame_key = key

    def render(self, session, box: Box | None = None) -> np.ndarray:
        """(H, W, 3) uint8 preview of ``session`` with ``box`` (default: the current box)."""
        o3d = self._o3d
        box = box or session.box
        scene = self.renderer.scene
        key = self._frame_key
        self._points_for(session)
        if key != self._frame_key:  # a new frame: upload its points once
            scene.clear_geometry()
            if len(self._P):
                pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self._P))
                pc.colors = o3d.utility.Vector3dVector(self._C)
                scene.add_geometry("points", pc, self._pts_mat)
        for g in ("box", "axes"):
            if scene.has_geometry(g):
                scene.remove_geometry(g)
        R = Rz(box.yaw_rad)
        corners = box.corners_obj() @ R.T + box.centre
        ls = o3d.geometry.LineSet(o3d.utility.Vector3dVector(corners), o3d.utility.Vector2iVector(np.array(BOX_EDGES)))
        ls.colors = o3d.utility.Vector3dVector(np.tile([1.0, 0.82, 0.0], (len(BOX_EDGES), 1)))
        scene.add_geometry("box", ls, self._line_mat)
        h = box.size / 2
        ends = np.array([box.centre] + [box.centre + R[:, i] * h[i] for i in range(3)])
        axes = o3d.geometry.LineSet(o3d.utility.Vector3dVector(ends), o3d.utility.Vector2iVector(np.array([[0, 1], [0, 2], [0, 3]])))
        axes.colors = o3d.utility.Vector3dVector(np.array([[1, 0.2, 0.2], [0.2, 0.9, 0.2], [0.3, 0.5, 1.0]]))
        scene.add_geometry("axes", axes, self._line_mat)
        self.renderer.setup_camera(45.0, box.centre.astype(np.float32), self._eye(session, box).astype(np.float32),
                                   np.array([0.0, 0.0, 1.0], np.float32))
        return np.asarray(self.renderer.render_to_image())[..., :3].copy()

    @staticmethod
    def _eye(session, box: Box) -> np.ndarray:
        """Preview eye: the annotated camera's horizontal direction from the box, turned and raised."""
        from sinref_app.annotation.box import T_UP2BOARD
        from sinref_app.geometry.transforms import invert_T

        cam_up = (T_UP2BOARD @ invert_T(session.observation.T_board2cam))[:3, 3]  # camera centre, up frame
        d = cam_up[:2] - box.centre[:2]
        d = d / (np.linalg.norm(d) + 1e-12)
        t = np.radians(TURN_DEG)
        d = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]) @ d
        r = 1.5 * float(np.linalg.norm(box.size)) + 0.08
        e = np.radians(ELEV_DEG)
        return box.centre + r * np.array([np.cos(e) * d[0], np.cos(e) * d[1], np.sin(e)])
