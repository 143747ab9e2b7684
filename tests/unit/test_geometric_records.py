"""The geometric estimator's typed seed and candidate records."""

import numpy as np
import pytest

from sinref_app.estimation.geometric import Candidate, GeometricConfig, Seed, SeedKind, candidate_records
from sinref_app.estimation.geometric.seeds import spared_by_pre_score
from sinref_app.estimation.scoring import PoseScore


def _T(x: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.5]
    return T


def _score(rank: float) -> PoseScore:
    return PoseScore(score=rank, support=100, violations=0, expected=100, color=1.0)


def test_seed_names_are_the_strings_the_estimator_reports():
    sift = Seed(SeedKind.SIFT, _T(0))
    box = Seed(SeedKind.BOX, _T(0), index=12)
    assert Seed(SeedKind.PRIOR).name == "prior"
    assert Seed(SeedKind.FPFH).name == "fpfh"
    assert Seed(SeedKind.FPFH_MUTUAL).name == "fpfh-mutual"
    assert sift.name == "sift"
    assert Seed(SeedKind.REST, index=90).name == "rest90"
    assert box.name == "box12"
    assert Seed(SeedKind.BOX, index=12, refined=True).name == "box12-icp"
    assert Seed(SeedKind.BOXFACE, index=3).name == "boxface3"
    assert Seed(SeedKind.GRID, index=5).name == "grid5"
    assert Seed(SeedKind.FLIP, _T(1), index=1, parent=sift).name == "sift+flip1"
    refined_box = Seed(SeedKind.BOX, index=104, refined=True)
    assert Seed(SeedKind.ROT, index=4, parent=refined_box).name == "box104-icp+rot4"


@pytest.mark.parametrize("name", ["prior", "fpfh", "fpfh-mutual", "sift", "rest0", "rest337", "box12", "box12-icp",
                                  "boxface5", "boxface125-icp", "grid547", "sift+flip1", "box104-icp+flip0",
                                  "boxface12+rot5", "grid3+rot0+flip2"])
def test_a_seed_name_reads_back_to_the_same_name(name):
    seed = Seed.parse(name, _T(0.1))
    assert seed.name == name
    np.testing.assert_array_equal(seed.T_obj2cam, _T(0.1))


def test_parsed_names_give_their_kinds_parents_and_indices():
    s = Seed.parse("box104-icp+rot4")
    assert (s.kind, s.index) == (SeedKind.ROT, 4)
    assert (s.parent.kind, s.parent.index, s.parent.refined, s.parent.parent) == (SeedKind.BOX, 104, True, None)
    assert Seed.parse("fpfh-mutual").kind is SeedKind.FPFH_MUTUAL
    assert Seed.parse("fpfh").kind is SeedKind.FPFH
    assert Seed.parse("boxface3").kind is SeedKind.BOXFACE  # not a "box" seed with a stray suffix
    assert (Seed.parse("rest90").kind, Seed.parse("rest90").index) == (SeedKind.REST, 90)


@pytest.mark.parametrize("name", ["", "box", "grid", "sift3", "grid5-icp", "sift+flop1", "sift+flip", "ransac",
                                  "box12+icp", "prior-icp"])
def test_names_no_generator_makes_are_refused(name):
    with pytest.raises(ValueError):
        Seed.parse(name)


def test_seed_records_refuse_inconsistent_fields():
    with pytest.raises(ValueError, match="index"):
        Seed(SeedKind.GRID)
    with pytest.raises(ValueError, match="parent"):
        Seed(SeedKind.FLIP, index=0)
    with pytest.raises(ValueError, match="parent"):
        Seed(SeedKind.SIFT, parent=Seed(SeedKind.PRIOR))
    with pytest.raises(ValueError, match="refined"):
        Seed(SeedKind.SIFT, refined=True)


def test_box_resting_seeds_stay_unrefined_and_skip_the_pre_score_cut():
    """Only box poses straight from their generator are kept unrefined next to their ICP twin (what
    ``name.startswith("box") and "+" not in name and not name.endswith("-icp")`` used to say)."""
    cfg = GeometricConfig()
    box, boxface = Seed(SeedKind.BOX, index=1), Seed(SeedKind.BOXFACE, index=2)
    assert box.kept_unrefined and boxface.kept_unrefined
    assert not Seed(SeedKind.BOX, index=1, refined=True).kept_unrefined
    assert not Seed(SeedKind.FLIP, index=0, parent=box).kept_unrefined
    assert not Seed(SeedKind.GRID, index=1).kept_unrefined
    assert spared_by_pre_score(cfg, box) and spared_by_pre_score(cfg, boxface) and spared_by_pre_score(cfg, Seed(SeedKind.SIFT))
    assert not spared_by_pre_score(cfg, Seed(SeedKind.GRID, index=1)) and not spared_by_pre_score(cfg, Seed(SeedKind.PRIOR))
    off = GeometricConfig(keep_sift_seed=False, box_rest_protect=False)
    assert not spared_by_pre_score(off, box) and not spared_by_pre_score(off, Seed(SeedKind.SIFT))


def test_a_candidate_seeds_the_next_round_at_its_own_pose():
    seed = Seed(SeedKind.GRID, _T(0.0), index=7)
    c = Candidate(seed=seed, rank=0.8, T_obj2cam=_T(0.02), score=_score(0.8))
    assert c.name == "grid7"
    nxt = c.as_seed()
    assert nxt.name == "grid7" and nxt.kind is SeedKind.GRID
    np.testing.assert_array_equal(nxt.T_obj2cam, _T(0.02))
    np.testing.assert_array_equal(seed.T_obj2cam, _T(0.0))  # the original seed is left as it was


def test_candidate_records_are_plain_dicts_best_first_and_copies():
    cands = [Candidate(Seed(SeedKind.SIFT, _T(0)), 0.9, _T(0.01).astype(np.float32), _score(0.9)),
             Candidate(Seed(SeedKind.BOX, _T(0), index=3, refined=True), 0.5, _T(0.02), _score(0.5)),
             Candidate(Seed(SeedKind.PRIOR, _T(0)), 0.1, _T(0.03), _score(0.1))]
    recs = candidate_records(cands, 2)
    assert [list(r) for r in recs] == [["name", "rank", "T_obj2cam", "score"]] * 2
    assert [r["name"] for r in recs] == ["sift", "box3-icp"]
    assert [r["rank"] for r in recs] == [0.9, 0.5] and all(type(r["rank"]) is float for r in recs)
    assert recs[0]["T_obj2cam"].dtype == np.float64 and recs[0]["score"] is cands[0].score
    recs[1]["T_obj2cam"][0, 3] = 9.0
    assert cands[1].T_obj2cam[0, 3] == pytest.approx(0.02)  # a record does not alias the candidate's pose
