"""`sinref bench grasp-gap`: objects binned by their first estimate's viewpoint gap."""

from __future__ import annotations

import json

import pytest

from sinref_app.bench.grasp_gap import first_gap, gap_table, load_run
from sinref_app.errors import CorruptFileError, InputError


def _obj(gaps, in_bin):
    return {"in_bin": in_bin, "finds": [{"gap_deg": g} for g in gaps]}


RUN = {"trials": [{"objects": [_obj([None, 20.0, 100.0], True), _obj([75.0], False), _obj([], False)]},
                  {"objects": [_obj([70.0, 5.0], True), _obj([179.9], True)]}]}


def test_first_gap_is_the_first_posed_find():
    assert first_gap(_obj([None, 20.0, 100.0], True)) == 20.0
    assert first_gap(_obj([None], True)) is None


def test_gap_table_bins():
    rows = {r["bin"]: r for r in gap_table(RUN)}
    assert (rows["0-30"]["objects"], rows["0-30"]["picked"]) == (1, 1)
    assert (rows["60-90"]["objects"], rows["60-90"]["picked"]) == (2, 1)
    assert rows["60-90"]["pick_rate"] == pytest.approx(0.5)
    assert (rows["120-180"]["objects"], rows["120-180"]["picked"]) == (1, 1)
    assert (rows["no pose"]["objects"], rows["no pose"]["picked"]) == (1, 0)
    assert rows["30-60"]["pick_rate"] is None
    assert sum(r["objects"] for r in rows.values()) == 5


def test_load_run_refuses_bad_files(tmp_path):
    with pytest.raises(InputError):
        load_run(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CorruptFileError):
        load_run(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text(json.dumps({"placed": 1}))
    with pytest.raises(CorruptFileError):
        load_run(tmp_path / "other.json")
