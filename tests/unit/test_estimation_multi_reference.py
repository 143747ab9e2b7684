"""Choosing between the estimates of one query against several reference views of an object."""

import numpy as np
import pytest

from sinref_app.estimation.interface import PoseEstimate
from sinref_app.estimation.multi_reference import estimate_rank, pick_reference
from sinref_app.estimation.scoring import PoseScore


def _estimate(score: PoseScore | None, plain_score: float = 0.5) -> PoseEstimate:
    details = {"score": score.as_dict()} if score is not None else {}
    return PoseEstimate(np.eye(4), plain_score if score is None else score.score, {}, "", details)


def test_rank_is_the_geometric_rank_where_the_estimator_reports_its_pose_score():
    # a pose that faces the whole reference to the camera pays the view prior: rank < score
    s = PoseScore(score=0.6, support=90, violations=0, expected=100, color=0.8, n_points=100, view_prior=0.4)
    assert estimate_rank(_estimate(s)) == pytest.approx(s.rank)
    assert estimate_rank(_estimate(s)) < s.score


def test_rank_falls_back_to_the_score_and_no_estimate_ranks_last():
    assert estimate_rank(_estimate(None, 0.37)) == pytest.approx(0.37)
    foreign = PoseEstimate(np.eye(4), 0.2, {}, "", {"score": {"inlier_ratio": 0.9}})  # another estimator's dict
    assert estimate_rank(foreign) == pytest.approx(0.2)
    assert estimate_rank(PoseEstimate.none("too few points")) == float("-inf")


def test_pick_reference_takes_the_best_rank_and_the_earlier_view_on_ties():
    assert pick_reference([0.1, 0.3]) == (1, 2)
    assert pick_reference([0.3, 0.3]) == (0, 2)
    assert pick_reference([float("-inf"), 0.05]) == (1, 2)


def test_on_demand_consults_the_second_view_only_below_the_threshold():
    assert pick_reference([0.2, 0.9], second_below=0.15) == (0, 1)  # confident first pose: one estimate
    assert pick_reference([0.1, 0.9], second_below=0.15) == (1, 2)
    assert pick_reference([0.1, 0.05], second_below=0.15) == (0, 2)  # consulted, but the first is still better


def test_pick_reference_refuses_an_empty_list():
    with pytest.raises(ValueError):
        pick_reference([])
