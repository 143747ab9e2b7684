"""A part in clutter (pybullet TinyRenderer, CPU): a flat printed part (5 mm thick) lies on a printed
book. Depth cannot cut it out (5 mm is below every depth and height threshold) and colour cannot
either (both are busy prints), so the partition holds part and book as one; the part's own
texture (its keypoint matches) must still give it a candidate and its name. The renderer's
segmentation scores the answer and is never given to the code under test."""

import numpy as np
import pytest

from sinref_app.geometry.transforms import invert_T, look_at, make_T

PART = (0.10, 0.07, 0.005)  # metres, full sides
BOOK = (0.30, 0.22, 0.03)


def _texture(path, seed):
    """A busy print: random coloured blobs and strokes (SIFT finds plenty of keypoints on it)."""
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((512, 512, 3), 230, np.uint8)
    for _ in range(900):
        c = tuple(int(x) for x in rng.integers(0, 255, 3))
        x, y = (int(v) for v in rng.integers(0, 512, 2))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), int(rng.integers(3, 14)), c, -1)
        else:
            cv2.line(img, (x, y), (int(x + rng.integers(-30, 30)), int(y + rng.integers(-30, 30))), c, int(rng.integers(2, 5)))
    cv2.imwrite(str(path), img)
    return str(path)


def _body(p, c, half, rgba, pos, tex=None):
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=c)
    b = p.createMultiBody(0, -1, vis, pos, physicsClientId=c)
    if tex is not None:
        p.changeVisualShape(b, -1, textureUniqueId=p.loadTexture(tex, physicsClientId=c), rgbaColor=[1, 1, 1, 1],
                            physicsClientId=c)
    return b


def _camera(target, az, el, dist):
    a, e = np.radians(az), np.radians(el)
    eye = np.asarray(target) + dist * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
    return look_at(eye, target)


def _T_obj2world(p, c, body):
    pos, q = p.getBasePositionAndOrientation(body, physicsClientId=c)
    return make_T(np.asarray(p.getMatrixFromQuaternion(q, physicsClientId=c)).reshape(3, 3), np.asarray(pos))


@pytest.fixture(scope="module")
def clutter(tmp_path_factory):
    import pybullet as p

    from sinref_app.io.reference import ReferenceRecord
    from sinref_app.sim.render import L515_COLOR_640x480, Light, render

    d = tmp_path_factory.mktemp("clutter")
    intr = L515_COLOR_640x480.scaled(0.5)
    c = p.connect(p.DIRECT)
    _body(p, c, [0.6, 0.6, 0.01], [0.55, 0.55, 0.55, 1], [0, 0, -0.01])
    book = _body(p, c, [s / 2 for s in BOOK], [1, 1, 1, 1], [5.0, 5.0, BOOK[2] / 2], _texture(d / "book.png", 1))
    part = _body(p, c, [s / 2 for s in PART], [1, 1, 1, 1], [0, 0, PART[2] / 2], _texture(d / "part.png", 2))
    # the reference: the part alone on the table (the book far away)
    T_c2w = _camera([0, 0, 0], 30.0, 60.0, 0.3)
    res = render(c, intr, T_c2w, light=Light())
    ref = ReferenceRecord(name="part", rgb=res.rgb, depth_m=res.depth_m, mask=res.seg == part, intrinsics=intr,
                          T_obj2cam=invert_T(T_c2w) @ _T_obj2world(p, c, part), box_size_m=np.asarray(PART))
    # the query: the part on the book, seen from another side
    p.resetBasePositionAndOrientation(book, [0.02, 0.01, BOOK[2] / 2], [0, 0, 0, 1], physicsClientId=c)
    p.resetBasePositionAndOrientation(part, [0.0, 0.0, BOOK[2] + PART[2] / 2],
                                      p.getQuaternionFromEuler([0, 0, 0.5]), physicsClientId=c)
    q = render(c, intr, _camera([0, 0, 0.03], 70.0, 65.0, 0.32), light=Light())
    yield {"part": ref}, q, intr, q.seg == part
    p.disconnect(c)


def test_a_printed_part_on_a_printed_book_is_proposed_and_named(clutter):
    from sinref_app.perception import find_objects, mask_iou

    refs, q, intr, truth = clutter
    assert truth.sum() > 300
    res = find_objects(refs, q.rgb, q.depth_m, intr, None)
    assert max(mask_iou(p.mask, truth) for p in res.proposals) >= 0.5
    part = res.by_name()["part"]
    assert part.mask is not None, part.reason
    assert mask_iou(part.mask, truth) >= 0.5
    # depth and colour alone hold the part and the book as one: the candidate is the keypoints'
    plain = find_objects(refs, q.rgb, q.depth_m, intr, None, keypoint_candidates=False)
    assert max([mask_iou(p.mask, truth) for p in plain.proposals], default=0.0) < 0.5
