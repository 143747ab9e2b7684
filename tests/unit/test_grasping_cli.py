"""``sinref grasp-all`` refuses bad invocations with one line and exit 2 (no motion, no traceback)."""

import pytest

from sinref_app.cli.main import main


@pytest.mark.parametrize("argv, needle", [
    (["grasp-all", "--sim", "--trials", "1"], "--confirm"),
    (["grasp-all", "--sim", "--trials", "0", "--confirm"], "--trials"),
    (["grasp-all", "--sim", "--scale", "3", "--confirm"], "--scale"),
    (["grasp-all"], "--camera"),
    (["grasp-all", "--camera", "sim://", "--robot", "sim://", "--gripper", "sim://"], "--references"),
    (["grasp-all", "--camera", "sim://", "--robot", "sim://", "--gripper", "sim://", "--references", "/nonexistent/refs"],
     "not found"),
    (["grasp-all", "--camera", "sim://", "--robot", "sim://", "--gripper", "sim://", "--references", ".", "--bin", "1,2"],
     "--bin"),
    (["grasp-all", "--camera", "sim://", "--robot", "sim://", "--gripper", "sim://", "--references", ".",
      "--extra-views", "missing.json"], "--extra-views"),
    (["grasp-all", "--camera", "sim://", "--robot", "sim://", "--gripper", "sim://", "--references", ".",
      "--extra-views", "views.json"], "list of 4x4"),
    (["grasp-all", "--camera", "sim://", "--robot", "sim://", "--gripper", "sim://", "--references", ".",
      "--find-view", "views.json"], "--find-view"),
])
def test_bad_invocations_exit_2_with_one_line(argv, needle, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "views.json").write_text("[[1, 2, 3]]")  # not a list of 4x4 poses
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and needle in err[0], err


def test_demo_refuses_a_real_cell_and_headless_motion(capsys):
    assert main(["demo", "--cell", "hses://10.0.0.2"]) == 2
    assert "simulated cell only" in capsys.readouterr().err
    assert main(["demo"]) == 2
    assert "--confirm" in capsys.readouterr().err
