"""One simulated pick end to end through the safety layer, and a STOP during a move.

Real parts: the pybullet cell in its own process, reached through the HSES driver (arm), the DH
Modbus TCP driver (gripper) and the RGB-D stream (camera), as a real cell; the annotator with its
simulated operator, perception, the geometric estimator, the SafeRobot. Ground truth (over the
cell's control channel) only in the assertions (the part in the bin). Small images
(``scale=0.5``) keep each test in seconds.
"""

import threading

import numpy as np
import pytest

from sinref_app.errors import SafetyViolation


def _session(url, **kw):
    from sinref_app.app.cell import CellSession

    return CellSession.open(url, url, url, **kw)


def _scene(session):
    from sinref_app.drivers.registry import scene_for

    scene = scene_for(session.requested_urls)
    assert scene is not None
    return scene


@pytest.fixture
def taught(tmp_path):
    """A cell with one taught object, put back on the table turned about the vertical."""
    from sinref_app.annotation.sim_operator import SceneOperator
    from sinref_app.app.teach import teach_object
    from sinref_app.drivers.sim.process import close_cell_process

    url = "sim://pick-test?objects=ycb:010&board=1&scale=0.5&seed=3"
    requests = []

    def confirm(req):
        requests.append(req)
        return True

    session = _session(url, confirm=confirm, auto_recover=True)
    try:
        scene = _scene(session)
        name = scene.object_names()[0]
        res = teach_object(session, name, out_dir=tmp_path / "refs", staging=scene, operator=SceneOperator(scene, name))
        assert res.ok, res.reason
        scene.rearrange([name], seed=1)
        yield session, {name: res.record}, requests
    finally:
        session.close()
        close_cell_process(url)


def test_one_pick_ends_in_the_bin_through_the_safety_layer(taught):
    from sinref_app.app.grasp_all import run_grasp_all
    from sinref_app.drivers.safety import SafeRobot

    session, refs, requests = taught
    name = next(iter(refs))
    n_before = len(requests)
    report = run_grasp_all(session, refs, planner="pose")
    assert isinstance(session.robot, SafeRobot)
    # every motion of the run was a confirmed request of the safety layer (pre-grasp, approach,
    # lift, bin, views): the robot was never commanded around it
    assert len(requests) - n_before >= 4
    assert report.objects[0].outcome == "placed", report.to_json()
    assert session.urls["robot"].startswith("hses://") and session.urls["gripper"].startswith("dh-modbus-tcp://")
    assert _scene(session).in_bin(name)  # ground truth: the part really lies in the bin
    assert report.placed == 1 and not report.stopped and report.finds >= 1


def test_stop_during_a_move_halts_the_arm_and_the_session_stays_usable(taught):
    from sinref_app.app.grasp_all import run_grasp_all

    session, refs, requests = taught
    robot = session._raw_robot  # the HSES driver: its status is what the controller reports
    armed = threading.Event()  # set once the find is done: the next move is the pick's
    n0 = [0]
    target: list = []

    def on_find(fr):
        n0[0] = len(requests)
        armed.set()

    result = {}

    def worker():
        result["report"] = run_grasp_all(session, refs, planner="paper", on_find=on_find)

    t = threading.Thread(target=worker)
    t.start()
    try:
        assert armed.wait(120), "no find"
        # wait (on the controller's status) until the pick's first move is under way
        for _ in range(6000):
            if len(requests) > n0[0] and robot.status().moving:
                break
            threading.Event().wait(0.005)
        else:
            raise AssertionError("the pick's move never started")
        target.append(requests[n0[0]].target)  # the move under way (the first one after the find)
        session.stop("test STOP")
    finally:
        t.join(120)
    assert not t.is_alive()
    report = result["report"]
    assert report.stopped and "test STOP" in report.stop_reason
    assert any(o.outcome == "stopped" for o in report.objects)
    assert not robot.status().moving
    # the arm halted short of the move's target
    assert np.linalg.norm(session.T_flange2base()[:3, 3] - target[0][:3, 3]) > 0.005
    # until the operator acknowledges, every move is refused; afterwards the session moves again
    up = session.T_flange2base()
    up[2, 3] += 0.02
    with pytest.raises(SafetyViolation):
        session.move(up)
    session.acknowledge()
    session.move(up)
    assert np.linalg.norm(session.T_flange2base()[:3, 3] - up[:3, 3]) < 0.003


def test_an_object_the_find_view_misses_is_picked_from_a_second_view(taught):
    """The find view looks at an empty stretch of the table: the flow looks again from the extra
    view, finds the part there, plans from that frame and picks it."""
    from sinref_app.app.grasp_all import run_grasp_all
    from sinref_app.drivers.sim.trials import TRIAL_CENTRE

    session, refs, requests = taught
    name = next(iter(refs))
    seen = []
    session.extra_views = [session.find_view]
    session.find_view = _scene(session).view_pose(TRIAL_CENTRE + [0.0, 0.42, 0.0], 180.0, 75.0, 0.45)
    report = run_grasp_all(session, refs, planner="pose", on_find=lambda fr: seen.append((fr.view, fr.get(name).found)))
    out = report.objects[0]
    assert seen[0] == (0, False)  # not in the find view's frame
    assert (1, True) in seen
    assert out.outcome == "placed" and out.view == 1, report.to_json()
    assert _scene(session).in_bin(name)


def test_looking_again_sees_the_object_as_its_reference_did(taught):
    """After a find, the camera moves to the pose that sees the part as its reference's camera did
    (or the nearest reachable one on the viewing sphere) and the new estimate's viewpoint gap is
    that view's distance from the exact one: the frame really shows the taught side."""
    from sinref_app.app.find import LOOK_AGAIN_VIEW, find_all
    from sinref_app.app.look_again import LookAgainPolicy, look_again

    session, refs, _ = taught
    name = next(iter(refs))
    first = find_all(session, refs)
    fo = first.get(name)
    assert fo.accepted and fo.gap_deg is not None
    pol = LookAgainPolicy(min_gain_deg=0.0)
    record, second = look_again(session, first, name, refs, estimator="geometric", min_score=0.05, policy=pol,
                                why="test")
    assert second is not None, record.reason
    assert second.view == LOOK_AGAIN_VIEW
    fo2 = second.get(name)
    assert fo2.accepted, fo2.reason
    assert fo2.gap_deg <= record.off_deg + 15.0  # the view chosen is the one the camera had
    assert record.kept in ("second", "first")
    assert record.apart_mm is not None and record.apart_mm < 30.0  # both views agree where the part is


def test_a_close_on_nothing_backs_out_without_lifting(taught):
    """The part is gone after planning: the fingers close on nothing, the flow reports "not
    caught" and backs out along the approach to the pre-grasp pose instead of lifting."""
    from sinref_app.app.find import find_all
    from sinref_app.app.grasp_all import execute_pick, plan_grasps
    from sinref_app.grasping.chain import flange_target

    session, refs, _ = taught
    fr = find_all(session, refs)
    plan = plan_grasps(fr, refs, planner="pose", session=session)[0]
    assert plan.ok, plan.reason
    _scene(session).clear_objects()
    info: dict = {}
    outcome, reason = execute_pick(session, plan, info)
    assert outcome == "not caught" and "closed on nothing" in reason
    assert info["grip_mm"] is not None and info["grip_mm"] < 3.0
    assert info["expected_mm"] == pytest.approx(plan.width_m * 1000, abs=0.1)
    pre = flange_target(plan.T_pre, session.T_tcp2flange)
    assert np.linalg.norm(session.T_flange2base()[:3, 3] - pre[:3, 3]) < 0.005  # backed out, not lifted


def test_an_unattended_run_clears_a_refusal_left_latched_and_picks(taught):
    """A fault latched before the run (a move the controller refused midway); an
    unattended run (auto_recover) clears it at its first view instead of ending with every object
    an error, and leaves nothing latched behind."""
    from sinref_app.app.grasp_all import run_grasp_all

    session, refs, _ = taught
    # the state a refused move in the middle of a move leaves (seen in the trials: "UnreachableError
    # during linear move"): the safety layer's own latch, set as it sets it
    session.robot._emergency_stop("UnreachableError during linear move: test")
    assert session.robot.fault is not None
    report = run_grasp_all(session, refs, planner="pose")
    assert report.objects[0].outcome == "placed", report.to_json()
    assert session.robot.fault is None


def test_a_taught_record_carries_the_estimators_reference_side(taught, tmp_path):
    """Teaching prepares the geometric estimator's reference side and saves it with the record, so
    the first find does not compute it."""
    from sinref_app.io.reference import PRECOMPUTED_FILE, load_reference

    session, refs, _ = taught
    name = next(iter(refs))
    folder = tmp_path / "refs" / name
    assert (folder / PRECOMPUTED_FILE).is_file()
    assert load_reference(folder).precomputed  # read back: not empty
