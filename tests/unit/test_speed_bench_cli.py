"""``sinref bench speed`` is registered and its stage profile sums the estimator's timing keys
into the issue's stages (no timing is measured here)."""

import pytest


def test_bench_speed_is_a_bench_command(capsys):
    from sinref_app.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["bench", "speed", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for opt in ("--dataset", "--limit", "--rounds", "--json", "--render-far"):
        assert opt in out


def test_stage_profile_sums_the_timing_keys_per_stage():
    from sinref_app.cli.bench_speed import STAGES, stage_profile

    t = {k: 0.01 for keys in STAGES.values() for k in keys}
    t["total_s"] = 1.0
    prof = stage_profile([t, dict(t, total_s=3.0), dict(t, total_s=2.0)])
    assert prof["total"] == pytest.approx(2.0)
    assert prof["ICP"] == pytest.approx(0.01) and prof["seeds"] == pytest.approx(0.04)
    assert set(prof) == set(STAGES) | {"total"}
