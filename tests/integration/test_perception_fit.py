"""Identification by fit on a rendered scene (pybullet TinyRenderer, CPU).

Two look-alikes stand on a grey table: a box and a cylinder of the same plain orange and about
the same size (colour and size cannot tell them apart). Each has one reference view, rendered
alone; the query shows both from another side. Posing each reference in each candidate and
scoring the fit must give each object its own region; the renderer's segmentation scores the
answer and is never given to the code under test.
"""

import numpy as np
import pytest

from sinref_app.geometry.transforms import invert_T, look_at, make_T

COLOUR = [0.85, 0.45, 0.15, 1.0]
BOX = (0.07, 0.05, 0.10)  # metres, full sides
CYL = (0.03, 0.10)  # radius, height (metres)


def _scene():
    import pybullet as p

    c = p.connect(p.DIRECT)
    table = p.createMultiBody(0, -1, p.createVisualShape(p.GEOM_BOX, halfExtents=[0.5, 0.5, 0.01], rgbaColor=[0.55, 0.55, 0.55, 1],
                                                         physicsClientId=c), [0, 0, -0.01], physicsClientId=c)
    box = p.createMultiBody(0, -1, p.createVisualShape(p.GEOM_BOX, halfExtents=[s / 2 for s in BOX], rgbaColor=COLOUR,
                                                       physicsClientId=c), [0, 0, BOX[2] / 2], physicsClientId=c)
    cyl = p.createMultiBody(0, -1, p.createVisualShape(p.GEOM_CYLINDER, radius=CYL[0], length=CYL[1], rgbaColor=COLOUR,
                                                       physicsClientId=c), [0, 0, CYL[1] / 2], physicsClientId=c)
    return c, table, box, cyl


def _place(c, body, xy, yaw, z):
    import pybullet as p

    p.resetBasePositionAndOrientation(body, [xy[0], xy[1], z], p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=c)


def _T_obj2world(c, body):
    import pybullet as p

    pos, q = p.getBasePositionAndOrientation(body, physicsClientId=c)
    R = np.asarray(p.getMatrixFromQuaternion(q, physicsClientId=c)).reshape(3, 3)
    return make_T(R, np.asarray(pos))


def _camera(target, az, el, dist):
    a, e = np.radians(az), np.radians(el)
    eye = np.asarray(target) + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return look_at(eye, target)


@pytest.fixture(scope="module")
def scene():
    import pybullet as p

    from sinref_app.io.reference import ReferenceRecord
    from sinref_app.sim.render import L515_COLOR_640x480, Light, render

    intr = L515_COLOR_640x480.scaled(0.5)
    c, table, box, cyl = _scene()
    refs = {}
    far = (5.0, 5.0)
    for name, body, size, other in (("box", box, BOX, cyl), ("cylinder", cyl, (2 * CYL[0], 2 * CYL[0], CYL[1]), box)):
        _place(c, other, far, 0.0, 0.05)  # the other one out of the reference view
        _place(c, body, (0.0, 0.0), 0.3, size[2] / 2)
        T_c2w = _camera([0, 0, 0.04], 30.0, 45.0, 0.45)
        res = render(c, intr, T_c2w, light=Light())
        refs[name] = ReferenceRecord(name=name, rgb=res.rgb, depth_m=res.depth_m, mask=res.seg == body, intrinsics=intr,
                                     T_obj2cam=invert_T(T_c2w) @ _T_obj2world(c, body), box_size_m=np.asarray(size))
    # the query: both on the table, seen from another side
    _place(c, box, (-0.06, 0.03), 1.1, BOX[2] / 2)
    _place(c, cyl, (0.07, -0.04), 0.0, CYL[1] / 2)
    T_c2w = _camera([0, 0, 0.04], 80.0, 50.0, 0.5)
    q = render(c, intr, T_c2w, light=Light())
    truth = {"box": q.seg == box, "cylinder": q.seg == cyl}
    yield refs, q, intr, truth
    p.disconnect(c)


def test_identification_by_fit_tells_two_look_alikes_apart(scene):
    from sinref_app.app.estimators import make_estimator
    from sinref_app.perception import find_objects, mask_iou

    refs, q, intr, truth = scene
    assert truth["box"].sum() > 200 and truth["cylinder"].sum() > 200
    est = _Counting(make_estimator("geometric"))
    res = find_objects(refs, q.rgb, q.depth_m, intr, est, identify_by_fit=True)
    found = res.by_name()
    for name in ("box", "cylinder"):
        assert found[name].mask is not None, found[name].reason
        assert mask_iou(found[name].mask, truth[name]) >= 0.5, (name, [mask_iou(found[name].mask, t) for t in truth.values()])
        assert found[name].estimate is not None
    # look alone leaves the pairs open: colour and size give both references about the same
    # similarity to the cylinder's candidate
    j = max(range(len(res.proposals)), key=lambda k: mask_iou(res.proposals[k].mask, truth["cylinder"]))
    names = list(refs)
    s_box, s_cyl = res.similarity[names.index("box"), j], res.similarity[names.index("cylinder"), j]
    assert abs(s_box - s_cyl) < 0.25 * max(s_box, s_cyl), (s_box, s_cyl)
    # the two objects never share a pixel
    assert not np.any(found["box"].mask & found["cylinder"].mask)
    # the found objects' poses are poses identification made (never posed twice), and only the
    # open pairs were posed: at most the two found plus the rivals of the budget
    from sinref_app.perception.fit_assign import FitConfig

    assert len(est.made) == res.n_poses <= 2 + FitConfig().max_extra_poses + 2
    for name in ("box", "cylinder"):
        assert any(found[name].estimate is e for e in est.made)


class _Counting:
    """The estimator, keeping every estimate it made."""

    def __init__(self, inner):
        self.inner, self.name, self.made = inner, inner.name, []

    def estimate(self, *args):
        e = self.inner.estimate(*args)
        self.made.append(e)
        return e
