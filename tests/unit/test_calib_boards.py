"""Board definitions, legacy frame conversion and true-scale export."""

from __future__ import annotations

import json
import re
import struct
import zlib

from sinref_app.paths import shared_data_root

import cv2
import numpy as np
import pytest

from sinref_app.calibration.board_export import export_board
from sinref_app.calibration.boards import BoardSpec, T_board2legacy, board_from_dict, list_boards, load_board
from sinref_app.calibration.charuco import cv_board, detect_board
from sinref_app.calibration.errors import BoardDefinitionError

SHARED = shared_data_root()


def test_shipped_boards_load_and_match_opencv():
    names = list_boards()
    assert {"opencv_tutorial_5x7", "rosi_charuco_5x7"} <= set(names)
    for name in names:
        spec = load_board(name)
        ref = np.asarray(cv_board(spec).getChessboardCorners(), float)
        assert spec.corner_points().shape == (spec.n_corners, 3)
        np.testing.assert_allclose(spec.corner_points(), ref, atol=1e-6)
    rosi = load_board("rosi_charuco_5x7")
    assert (rosi.squares_x, rosi.squares_y, rosi.square_length_m, rosi.dictionary) == (5, 7, 0.036195, "DICT_6X6_250")


def test_tutorial_board_json_from_shared_data_equals_shipped():
    shared = load_board(SHARED / "calib" / "charuco_photos" / "board.json")
    shipped = load_board("opencv_tutorial_5x7")
    for f in ("squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary"):
        assert getattr(shared, f) == getattr(shipped, f)


@pytest.mark.parametrize(
    "change, msg",
    [
        ({"marker_length_m": 0.05}, "marker_length_m"),
        ({"dictionary": "DICT_9X9_1"}, "unknown ArUco dictionary"),
        ({"squares_x": 1}, "2x2"),
        ({"square_length_m": 35.0, "marker_length_m": 26.0}, "millimetres"),
        ({"squares_x": 20, "squares_y": 20, "dictionary": "DICT_4X4_50"}, "has only 50"),
    ],
)
def test_bad_board_definitions_are_refused(change, msg):
    d = load_board("sinref_a4_5x7").to_dict() | change
    with pytest.raises(BoardDefinitionError, match=msg):
        board_from_dict(d)


def test_missing_fields_and_unknown_names(tmp_path):
    d = load_board("sinref_a4_5x7").to_dict()
    del d["marker_length_m"]
    with pytest.raises(BoardDefinitionError, match="missing field"):
        board_from_dict(d)
    with pytest.raises(BoardDefinitionError, match="unknown board"):
        load_board("no_such_board")
    bad = tmp_path / "b.json"
    bad.write_text("{not json")
    with pytest.raises(BoardDefinitionError, match="cannot read"):
        load_board(bad)


def test_legacy_frame_conversion_matches_the_readme_formula():
    spec = load_board("rosi_charuco_5x7")
    T = T_board2legacy(spec)
    np.testing.assert_allclose(T @ T, np.eye(4), atol=1e-12)
    p_old = np.array([0.01, 0.02, 0.0])
    p_cur = np.diag([1, -1, -1]) @ p_old + [0, 7 * 0.036195, 0]
    np.testing.assert_allclose(T[:3, :3] @ p_cur + T[:3, 3], p_old, atol=1e-12)
    # origin of the legacy frame = bottom-left outer corner in the current frame
    np.testing.assert_allclose(T[:3, :3] @ [0, 7 * 0.036195, 0] + T[:3, 3], 0, atol=1e-12)


def _pdf_streams(data: bytes) -> list[bytes]:
    out = []
    for m in re.finditer(rb"(?<!end)stream\r?\n", data):
        end = data.index(b"endstream", m.end())
        raw = data[m.end():end]
        try:
            out.append(zlib.decompress(raw))
        except zlib.error:
            out.append(raw)
    return out


def test_pdf_export_has_the_physical_size(tmp_path):
    spec = load_board("sinref_a4_5x7")
    out = export_board(spec, tmp_path / "board.pdf", dpi=150, margin_m=0.01)
    data = out.read_bytes()
    assert data.startswith(b"%PDF")
    box = [float(x) for x in re.search(rb"MediaBox\s*\[([^\]]*)\]", data).group(1).split()]
    pt_per_m = 72 / 0.0254
    assert box[2] - box[0] == pytest.approx((0.175 + 0.02) * pt_per_m, abs=0.01)
    assert box[3] - box[1] == pytest.approx((0.245 + 0.02) * pt_per_m, abs=0.01)
    # the board image is drawn over the whole page: an image XObject placed with a "W 0 0 H x y cm" matrix
    placements = []
    for s in _pdf_streams(data):
        for m in re.finditer(rb"([-\d.]+) 0 0 ([-\d.]+) ([-\d.]+) ([-\d.]+) cm\s*/\w+ Do", s):
            placements.append([float(v) for v in m.groups()])
    assert placements, "no image placement in the PDF"
    w_pt, h_pt, x0, y0 = placements[0]
    assert abs(w_pt) == pytest.approx((0.175 + 0.02) * pt_per_m, rel=2e-3)
    assert abs(h_pt) == pytest.approx((0.245 + 0.02) * pt_per_m, rel=2e-3)


def test_png_export_scale_from_detected_corners(tmp_path):
    spec = load_board("opencv_tutorial_5x7")
    out = export_board(spec, tmp_path / "board.png", dpi=200, margin_m=0.01)
    data = out.read_bytes()
    i = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[i + 4:i + 13])
    assert unit == 1 and ppm_x == ppm_y
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE)
    det = detect_board(img, spec)
    assert det.n_corners == spec.n_corners
    # neighbouring corners along x (ids k, k+1 in a row) are one square apart
    by_id = dict(zip(det.corner_ids.tolist(), det.corners_px))
    nx = spec.squares_x - 1
    d = [np.linalg.norm(by_id[k + 1] - by_id[k]) for k in by_id if (k % nx) < nx - 1 and k + 1 in by_id]
    square_m = np.mean(d) / ppm_x
    assert square_m == pytest.approx(spec.square_length_m, rel=2e-3)
    # margin: 10 mm of white around the board
    assert img.shape[1] / ppm_x == pytest.approx(spec.size_m[0] + 0.02, rel=2e-3)


def test_export_rejects_other_suffixes(tmp_path):
    with pytest.raises(ValueError, match="pdf"):
        export_board(load_board("sinref_a4_5x7"), tmp_path / "b.svg")


def test_board_spec_is_frozen():
    spec = load_board("sinref_a4_5x7")
    with pytest.raises(Exception):
        spec.squares_x = 3  # type: ignore[misc]
    assert isinstance(json.loads(json.dumps(spec.to_dict())), dict)
    assert isinstance(spec, BoardSpec)
