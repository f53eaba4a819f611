"""VOPP's root parallelisation over worker processes: the combination rule, agreement with the
single-process trees it combines, Tiger's optimal actions, each worker's random stream staying
with its planner, the errors (a failing, a dying, an unloadable worker), and the processes'
lifetime (collected planners freed, pools stopped, nothing left running after the parent)."""

from __future__ import annotations

import gc
import math
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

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
    config = voila.VOPPConfig(num_parallel_sims=512, max_depth=6, simulations=512 * 3, seed=3, num_workers=2)
    belief = problem.initial_belief(500, generator=torch.Generator().manual_seed(0))
    action, info = voila.VOPP(problem.task, problem.true_model, config).plan(belief, 60.0)
    assert info["workers"] == 2 and info["simulations"] == 2 * 512 * 3

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the workers: the same reductions, the same rounding
    try:
        q, visits, steps = [], [], 0
        for i in range(2):
            single = voila.VOPP(
                problem.task, problem.true_model, replace(config, num_workers=1, seed=parallel.worker_seed(3, i))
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
        num_parallel_sims=4096, max_depth=12, depth_beta=4, alpha_o=0.5, simulations=4096 * 30, seed=1, num_workers=2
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


class DyingWorld(TigerWorld):
    """Tiger's world whose transitions end the process, as an out-of-memory kill would."""

    def sample_next_states(self, states, actions, generator=None):
        os._exit(3)


def test_a_dead_worker_is_reported_and_the_next_planner_gets_a_fresh_pool():
    task, world = TigerTask(), DyingWorld()
    planner = voila.VOPP(task, world, voila.VOPPConfig(num_parallel_sims=64, num_workers=2))
    with pytest.raises(RuntimeError, match="VOPP worker 0 exited before replying"):
        planner.plan(tiger_belief(0.5), 0.2)
    assert not planner._workers.alive  # the pool knows it is broken
    fresh = voila.VOPP(task, world, voila.VOPPConfig(num_parallel_sims=64, num_workers=2))
    assert fresh._workers is not planner._workers and fresh._workers.alive


FIXED = dict(num_parallel_sims=256, max_depth=4, simulations=512, num_workers=2, seed=5)


def test_worker_streams_stay_with_their_planner_and_collected_planners_are_freed():
    task, world, belief = TigerTask(), TigerWorld(), tiger_belief(0.5)
    first = voila.VOPP(task, world, voila.VOPPConfig(**FIXED))
    plans = [first.plan(belief, 60.0)[1]["root_q"] for _ in range(2)]
    assert plans[0] != plans[1]  # each worker's random stream goes on from one plan to the next
    first_key = first._worker_key
    pool = first._workers
    del first
    gc.collect()
    second = voila.VOPP(task, world, voila.VOPPConfig(**FIXED))
    assert second._workers is pool  # same task and world model: same pool
    assert [second.plan(belief, 60.0)[1]["root_q"] for _ in range(2)] == plans  # a fixed budget: the seed alone
    assert pool.planner_keys() == [[second._worker_key]] * 2 and first_key != second._worker_key
    parallel.shutdown_workers()
    with pytest.raises(RuntimeError, match="workers are gone: the pool was shut down"):
        second.plan(belief, 1.0)


def test_worker_processes_end_with_the_parent():
    tests = str(Path(__file__).parent)
    script = (
        "import voila\n"
        "from test_vopp import TigerTask, TigerWorld, tiger_belief\n"
        "planner = voila.VOPP(TigerTask(), TigerWorld(), voila.VOPPConfig(num_parallel_sims=64, num_workers=2))\n"
        "planner.plan(tiger_belief(0.5), 0.1)\n"
        "print(*planner._workers.pids())\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([tests, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    pids = [int(pid) for pid in done.stdout.split()]
    assert len(pids) == 2 and os.getpid() not in pids
    assert not [pid for pid in pids if _running(pid)]  # the parent joined them before it exited


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] not in ("Z", "X")
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: ask the kernel
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


class UnloadableWorld(TigerWorld):
    """Pickles in the parent, fails to load in a worker."""

    def __init__(self):
        self.state = "set"  # pickle calls __setstate__ only for a non-empty state

    def __setstate__(self, state):
        raise ValueError("this world loads nowhere")


def test_a_world_model_a_worker_cannot_load_is_reported_with_its_traceback():
    with pytest.raises(RuntimeError, match="VOPP worker 0 did not start: it could not load(.|\n)*loads nowhere"):
        voila.VOPP(TigerTask(), UnloadableWorld(), voila.VOPPConfig(num_parallel_sims=64, num_workers=2))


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
