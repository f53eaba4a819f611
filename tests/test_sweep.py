"""`voila sweep` (here, without Ray): the grid's cells, their logs and table, resume, and bad input."""

import json

import pytest

from voila.cli import main
from voila.experiments.evaluate import EvaluationConfig
from voila.experiments.sweep import Axis, cell_name, cells, parse_seeds


def test_seeds_and_axes_are_read_and_checked():
    assert parse_seeds("3-7") == (3, 5) and parse_seeds("4") == (4, 1)
    for bad in ("7-3", "a-b", "1,2"):
        with pytest.raises(ValueError, match="--seeds takes FIRST-LAST"):
            parse_seeds(bad)
    with pytest.raises(ValueError, match="a sweep varies the config fields"):
        Axis("config", "episodes", (1, 2))
    grid = cells(EvaluationConfig(planner_options=(("k_o", 1.0),)),
                 [Axis("config", "lam", (1.0, 2.0)), Axis("planner", "k_o", (1.0, 3.0)),
                  Axis("filter", "roughening", (0.0,))])
    assert [labels for labels, _ in grid][1] == {"lam": 1.0, "k_o": 3.0, "roughening": 0.0}
    assert [(c.lam, dict(c.planner_options)["k_o"]) for _, c in grid] == [(1.0, 1.0), (1.0, 3.0), (2.0, 1.0),
                                                                          (2.0, 3.0)]
    assert dict(grid[0][1].filter_options) == {"roughening": 0.0}
    assert cell_name({"lam": 1.25, "leaf_estimate": "mean"}) == "lam=1.25_leaf_estimate=mean"


def test_cli_sweep_writes_a_table_of_every_cell_and_resumes(tmp_path, capsys, one_thread):
    out = tmp_path / "sweep"
    args = ["sweep", "floor-positioning", "--planner", "greedy", "--seeds", "0-1", "--particles", "200,400",
            "--planner-option", "num_samples=16,64", "--planning-time", "0.01", "--out", str(out)]
    assert main(args) == 0
    table = capsys.readouterr().out
    assert "| planning_time_s | num_particles | num_samples | episodes | success (%) |" in table
    saved = json.loads((out / "sweep.json").read_text())  # a flag of one value is an axis of one cell
    assert [c["labels"] for c in saved["cells"]] == [{"planning_time_s": 0.01, "num_particles": p, "num_samples": n}
                                                     for p in (200, 400) for n in (16, 64)]
    assert all(c["episodes"] == 2 for c in saved["cells"])
    assert len(list((out / "cells").glob("*.episodes.jsonl"))) == 4
    assert main(args) == 0  # everything logged: nothing runs again, the same table
    assert "2 of the 2 episodes logged already" in capsys.readouterr().err
    assert json.loads((out / "sweep.json").read_text())["cells"] == saved["cells"]


@pytest.mark.parametrize("flag, value, message", [
    ("--lam", "1,x", "--lam takes comma-separated float values"),
    ("--particles", "0,10", "--particles values must be >= 1"),
    ("--planner-option", "nope=1,2", "unknown --planner-option 'nope'"),
    ("--seeds", "5-1", "--seeds takes FIRST-LAST"),
    ("--planner-option", "k_o=1,", "--planner-option takes KEY=VALUE, got 'k_o='"),
])
def test_cli_sweep_names_a_bad_grid_flag(tmp_path, capsys, flag, value, message):
    code = main(["sweep", "floor-positioning", flag, value, "--out", str(tmp_path / "s")])
    assert code == 2 and message in capsys.readouterr().err


def test_simulations_is_refused_for_a_planner_without_a_budget(tmp_path, capsys):
    code = main(["evaluate", "floor-positioning", "--planner", "greedy", "--simulations", "64"])
    assert code == 2 and "--simulations sets a planner's simulation budget (vopp); 'greedy' has none" in \
        capsys.readouterr().err
