"""The app's teach view on the simulated cell frames a tall object whole: the cracker box (the
first object the app offers) used to be cut off at the bottom (proposal 7 x 156 x 152 mm for a
71 x 156 x 215 mm box, 26 presses of the simulated operator). Ground truth only drives the
simulated operator, which scores the proposal."""

from __future__ import annotations


def test_the_teach_view_shows_the_whole_cracker_box(tmp_path):
    from sinref_app.annotation.framing import check_session
    from sinref_app.annotation.session import AnnotationSession
    from sinref_app.annotation.sim_operator import SceneOperator
    from sinref_app.app.cell import CellSession
    from sinref_app.app.teach import _default_board, finish_teach_view, prepare_teach_view
    from sinref_app.drivers.registry import scene_for
    from sinref_app.drivers.sim.process import close_cell_process

    url = "sim://teach-view?objects=ycb:003&scale=0.5"
    session = CellSession.open(url, url, url, assume_yes=True)
    try:
        scene = scene_for(session.requested_urls)
        name = scene.object_names()[0]
        frame, staged, T_back = prepare_teach_view(session, name, staging=scene)
        try:
            s = AnnotationSession.start(frame.rgb, frame.depth_m, frame.intrinsics, _default_board(), name=name)
            check = check_session(s)
            assert check.ok, check.reason  # no object pixel on the border, every box corner in the image
            assert s.proposal.box.size_m[2] > 0.19  # the box's full height (215 mm), not the visible part
            presses = SceneOperator(scene, name)(s)
            assert presses <= 12
        finally:
            finish_teach_view(session, staged, T_back)
    finally:
        session.close()
        close_cell_process(url)
