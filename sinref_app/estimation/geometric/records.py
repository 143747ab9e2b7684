"""Plain records of the geometric estimator's candidates for a re-ranker above the estimation layer."""

from __future__ import annotations

import numpy as np


def candidate_records(candidates: list, at_most: int) -> list[dict]:
    """The refined candidates of the global alignment, best rank first, as plain records for a
    re-ranker above this layer (the learned verifier): ``name`` (seed), ``rank``
    (:attr:`PoseScore.rank`), ``T_obj2cam`` (4x4 float64, metres, object -> query camera, after
    ICP, before the loop's WSVD refinement) and ``score`` (:class:`PoseScore`)."""
    return [{"name": name, "rank": float(rank), "T_obj2cam": np.array(T, dtype=np.float64), "score": sc}
            for rank, name, T, sc in candidates[:at_most]]
