"""CNOS-style detection JSON: COCO RLE both ways, the reader, bad files."""

import json

import numpy as np
import pytest

from sinref_app.errors import CorruptFileError, InvalidMaskError, MissingFileError
from sinref_app.perception.external import best_detection_mask, read_cnos_detections, rle_decode, rle_encode


def test_rle_by_hand():
    m = np.array([[0, 1], [1, 1], [0, 0]], bool)  # column-major: 0 1 0 | 1 1 0
    assert rle_encode(m, compressed=False) == {"size": [3, 2], "counts": [1, 1, 1, 2, 1]}
    # pycocotools' string: the first three counts as chr(48 + c), later ones as deltas to c[i-2]
    assert rle_encode(m)["counts"] == "11110"
    assert np.array_equal(rle_decode({"size": [3, 2], "counts": "11110"}), m)
    starts_with_one = np.array([[1, 0]], bool)
    assert rle_encode(starts_with_one, compressed=False)["counts"] == [0, 1, 1]


def test_rle_round_trip_on_random_masks():
    rng = np.random.default_rng(3)
    for shape in [(1, 1), (7, 5), (48, 64)]:
        for density in (0.0, 0.3, 1.0):
            m = rng.random(shape) < density
            m[: shape[0] // 2] |= rng.random((shape[0] // 2, shape[1])) < 0.05
            for compressed in (True, False):
                assert np.array_equal(rle_decode(rle_encode(m, compressed)), m)
    # long runs (multi-character counts, negative deltas)
    big = np.zeros((480, 640), bool)
    big[100:300, 50:600] = True
    big[10:12, 5:7] = True
    assert np.array_equal(rle_decode(rle_encode(big)), big)


def test_reader_picks_the_best_detection_of_the_object(tmp_path):
    a = np.zeros((4, 6), bool)
    a[1:3, 1:3] = True
    b = np.zeros((4, 6), bool)
    b[0, 4:] = True
    dets = [
        {"scene_id": 2, "image_id": 3, "category_id": 5, "score": 0.4, "bbox": [4, 0, 2, 1], "segmentation": rle_encode(b)},
        {"scene_id": 2, "image_id": 3, "category_id": 5, "score": 0.9, "bbox": [1, 1, 2, 2], "segmentation": rle_encode(a)},
        {"scene_id": 2, "image_id": 3, "category_id": 7, "score": 0.99, "bbox": [4, 0, 2, 1],
         "segmentation": rle_encode(b, compressed=False)},
    ]
    f = tmp_path / "cnos.json"
    f.write_text(json.dumps(dets))
    read = read_cnos_detections(f)
    assert [d.score for d in read[(2, 3)]] == [0.99, 0.9, 0.4]
    assert np.array_equal(best_detection_mask(read, 2, 3, 5, (4, 6)), a)
    assert np.array_equal(best_detection_mask(read, 2, 3, 7, (4, 6)), b)
    assert best_detection_mask(read, 2, 3, 1, (4, 6)) is None
    assert best_detection_mask(read, 9, 9, 5, (4, 6)) is None
    with pytest.raises(InvalidMaskError):
        best_detection_mask(read, 2, 3, 5, (8, 6))


def test_bad_detection_files_are_typed_errors(tmp_path):
    with pytest.raises(MissingFileError):
        read_cnos_detections(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    for text in ("{not json", '{"a": 1}', '[{"scene_id": 1}]'):
        bad.write_text(text)
        with pytest.raises(CorruptFileError):
            read_cnos_detections(bad)
    with pytest.raises(CorruptFileError):
        rle_decode({"size": [2, 2], "counts": [1, 1]})  # sums to 2, the mask needs 4
    with pytest.raises(CorruptFileError):
        rle_decode({"counts": [4]})
