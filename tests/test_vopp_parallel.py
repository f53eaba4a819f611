"""VOPP's root parallelisation over worker processes: the combination rule, agreement with the
single-process trees it combines, Tiger's optimal actions, and the errors."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
import torch
from test_vopp import LISTEN, OPEN_RIGHT, TigerTask, TigerWorld, tiger_belief

import voila
from voila.planning import parallel
from voila.problems import make


@pytest.fixture(autouse=True)
def _stop_workers():
    yield
    parallel.shutdown_workers()


def test_combine_roots_is_the_visit_weighted_mean_of_expanded_actions():
    nan = math.nan
    q = torch.tensor([[1.0, nan, 3.0, nan], [2.0, 5.0, nan, nan]])
    visits = torch.tensor([[1.0, 0.0, 3.0, 0.0], [3.0, 2.0, 0.0, 0.0]])
    combined = parallel.combine_roots(q, visits)
    assert combined[:3].tolist() == pytest.approx([(1 * 1 + 2 * 3) / 4, 5.0, 3.0])
    assert math.isnan(combined[3])


def test_workers_agree_with_the_single_process_trees_they_combine():
    problem = make("floor-positioning")
    config = voila.VOPPConfig(num_parallel_sims=512, max_depth=6, max_simulations=512 * 3, seed=3, num_workers=2)
    belief = problem.initial_belief(500, generator=torch.Generator().manual_seed(0))
    action, info = voila.VOPP(problem.task, problem.world_model, config).plan(belief, 60.0)
    assert info["workers"] == 2 and info["simulations"] == 2 * 512 * 3

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the workers: the same reductions, the same rounding
    try:
        q, visits, steps = [], [], 0
        for i in range(2):
            single = voila.VOPP(
                problem.task, problem.world_model, replace(config, num_workers=1, seed=parallel.worker_seed(3, i))
            )
            _, single_info = single.plan(belief, 60.0)
            q.append(single_info["root_q"])
            visits.append(single.tree["action_visits"][1].tolist())
            steps += single_info["sim_steps"]
    finally:
        torch.set_num_threads(threads)
    assert q[0] != q[1]  # the workers' seeds differ
    expected = parallel.combine_roots(torch.tensor(q, dtype=torch.float64), torch.tensor(visits, dtype=torch.float64))
    assert info["root_q"] == pytest.approx(expected.tolist(), rel=1e-9, nan_ok=True)
    assert info["root_visits"] == pytest.approx(torch.tensor(visits).sum(dim=0).tolist())
    assert action == int(torch.nan_to_num(expected, nan=-math.inf).argmax())
    assert info["sim_steps"] == steps


@pytest.mark.parametrize(("p_left", "optimal"), [(0.5, LISTEN), (0.995, OPEN_RIGHT)])
def test_tiger_root_action_is_optimal_with_two_workers(p_left, optimal):
    config = voila.VOPPConfig(
        num_parallel_sims=4096, max_depth=12, depth_beta=4, alpha_o=0.5, max_simulations=4096 * 30, seed=1, num_workers=2
    )
    action, info = voila.VOPP(TigerTask(), TigerWorld(), config).plan(tiger_belief(p_left), 60.0)
    assert action == optimal, info["root_q"]


class FailingWorld(TigerWorld):
    """Tiger's world whose transitions raise, to see a worker's error reach the parent."""

    def sample_next_states(self, states, actions, generator=None):
        raise ValueError("transition model exploded")


def test_a_worker_error_is_raised_in_the_parent_with_its_traceback():
    planner = voila.VOPP(TigerTask(), FailingWorld(), voila.VOPPConfig(num_parallel_sims=64, num_workers=2))
    with pytest.raises(RuntimeError, match="VOPP worker 0 failed while planning(.|\n)*transition model exploded"):
        planner.plan(tiger_belief(0.5), 0.2)


def test_workers_need_picklable_models_and_the_cpu():
    class LocalWorld(TigerWorld):
        pass

    with pytest.raises(TypeError, match="cannot be pickled"):
        voila.VOPP(TigerTask(), LocalWorld(), voila.VOPPConfig(num_workers=2))
    with pytest.raises(ValueError, match="num_workers > 1 parallelises over CPU cores"):
        voila.VOPPConfig(num_workers=2, device="cuda")
    with pytest.raises(ValueError, match="num_workers must be >= 1"):
        voila.VOPPConfig(num_workers=0)


def test_cli_evaluate_plans_with_workers_and_refuses_them_for_greedy(tmp_path, capsys):
    from voila.cli import main

    path = tmp_path / "w2.json"
    assert main(["evaluate", "floor-positioning", "--planner", "vopp", "--workers", "2", "--episodes", "1",
                 "--planning-time", "0.1", "--particles", "200", "--json", str(path)]) == 0
    report = __import__("json").loads(path.read_text())
    assert report["config"]["workers"] == 2 and report["config"]["planner_options"]["num_workers"] == 2
    assert report["episodes"] == 1
    capsys.readouterr()
    assert main(["evaluate", "floor-positioning", "--planner", "greedy", "--workers", "2", "--episodes", "1"]) == 2
    assert "runs in one process" in capsys.readouterr().err
