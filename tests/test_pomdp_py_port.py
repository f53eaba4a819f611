"""The pomdp_py port of FloorPositioning (``voila bench planner``'s POMCP reference) against the
batched model, side by side: the benchmark's speed ratio compares the two planners on the same
problem only if the port is that problem. And the benchmark loads the port through the spec."""

from __future__ import annotations

import json
import math
import random
from dataclasses import replace

import pytest
import torch

import voila
from voila.envs import floor_positioning as fp
from voila.problems import REGISTRY, load_reference
from voila.problems import spec as problem_spec

pomdp_py = pytest.importorskip("pomdp_py")

TASKS = ["default", *problem_spec("floor-positioning").task_variants]


def _states(n: int, seed: int) -> torch.Tensor:
    """``[n, 2]`` float64 states over the arena, a third of them near a short wall or a goal, and
    a few on the borders and the middle wall."""
    g = torch.Generator().manual_seed(seed)
    k = n // 3
    arena = torch.tensor([fp.ARENA_WIDTH, fp.ARENA_HEIGHT], dtype=torch.float64)
    uniform = torch.rand(n - 2 * k, 2, generator=g, dtype=torch.float64) * arena
    walls = torch.tensor(fp.SHORT_WALLS, dtype=torch.float64)[torch.randint(len(fp.SHORT_WALLS), (k,), generator=g)]
    near_walls = torch.stack(
        [walls[:, 0] + 0.12 * (torch.rand(k, generator=g, dtype=torch.float64) - 0.5),
         walls[:, 1] + (walls[:, 2] - walls[:, 1]) * (1.4 * torch.rand(k, generator=g, dtype=torch.float64) - 0.2)],
        dim=1,
    )
    goals = torch.tensor(fp.TRUE_GOALS + fp.FALSE_GOALS, dtype=torch.float64)[torch.randint(4, (k,), generator=g)]
    near_goals = goals + 0.3 * (torch.rand(k, 2, generator=g, dtype=torch.float64) - 0.5)
    edges = torch.tensor([[0.0, 0.25], [2.0, 0.75], [1.0, 0.5], [0.4, 0.05], [1.2, 0.95], [0.0, 0.0], [2.0, 1.0]],
                         dtype=torch.float64)
    states = torch.cat([uniform, near_walls, near_goals, edges])
    states[:, 0].clamp_(0, fp.ARENA_WIDTH)
    states[:, 1].clamp_(0, fp.ARENA_HEIGHT)
    return states


@pytest.fixture(scope="module", params=TASKS)
def both(request):
    """(batched problem, port agent, port transition model) for one task variant."""
    options = {} if request.param == "default" else problem_spec("floor-positioning").task_variants[request.param]
    problem = voila.make("floor-positioning", **options)
    make_agent, transition = load_reference(problem.spec.planning_reference)(pomdp_py, problem.task)
    return problem, make_agent([[1.0, 0.2]]), transition


def _port_types(agent):
    state_type = type(next(iter(agent.belief.particles)))
    return state_type, list(agent.policy_model.get_all_actions())


def test_port_steps_rewards_and_ends_as_the_batched_model(both):
    problem, agent, transition = both
    State, actions = _port_types(agent)
    assert [a.k for a in actions] == list(range(fp.NUM_ACTIONS))
    states = _states(300, seed=0)
    n = states.shape[0]
    batch = states.repeat_interleave(fp.NUM_ACTIONS, dim=0)
    batch_actions = torch.arange(fp.NUM_ACTIONS).repeat(n)
    next_states = problem.true_model.sample_next_states(batch, batch_actions)
    rewards = problem.task.reward(batch, batch_actions, next_states)
    terminal = problem.task.is_terminal(next_states)
    port_next, port_rewards, port_done = [], [], []
    for x, y in states.tolist():
        for action in actions:
            state = State(x, y)
            following = transition.sample(state, action)
            port_next.append((following.x, following.y))
            port_done.append(following.done)
            port_rewards.append(agent.reward_model.sample(state, action, following))
    assert torch.equal(torch.tensor(port_next, dtype=torch.float64), next_states)
    assert port_done == terminal.tolist()
    assert torch.equal(torch.tensor(port_rewards, dtype=torch.float64), rewards)
    # The sample exercises every kind of step: blocked moves, goals reached, false goals entered.
    assert bool((next_states == batch).all(dim=1).logical_and(batch_actions != fp.STAY).any())
    assert bool(terminal.any()) and bool((rewards == problem.task.step_reward + problem.task.false_goal_reward).any())


def test_port_observes_as_the_batched_model(both):
    problem, agent, _ = both
    State, actions = _port_types(agent)
    model, world = agent.observation_model, problem.true_model
    Observation = type(model.sample(State(1.0, 0.25), actions[0]))
    random.seed(0)  # the port samples its noise with Python's random
    states = _states(300, seed=1)
    actions_batch = torch.zeros(states.shape[0], dtype=torch.long)
    means = world.observation_means(states)
    port_means = torch.tensor([model.mean(State(x, y)) for x, y in states.tolist()], dtype=torch.float64)
    assert torch.equal(port_means, means)
    # Likelihoods of the state's own observation and of another state's (far from the mean).
    observations = world.sample_observations(states, actions_batch, generator=torch.Generator().manual_seed(2))
    for obs in (observations, observations.roll(1, dims=0)):
        exact = world.log_likelihood(states, actions_batch, obs)
        port = [
            model.log_probability(Observation(tuple(o)), State(x, y), actions[0])
            for (x, y), o in zip(states.tolist(), obs.tolist())
        ]
        assert port == pytest.approx(exact.tolist(), rel=1e-9, abs=1e-9)
    # The port's noise is the batched model's: N(0, OBS_STD^2) on each reading.
    noise = torch.tensor([model.sample(State(x, y), actions[0]).readings for x, y in states.tolist()]) - means
    assert abs(float(noise.mean())) < 0.1 * fp.OBS_STD and 0.9 < float(noise.std()) / fp.OBS_STD < 1.1
    state = State(1.0, 0.25)
    obs = model.sample(state, actions[0])
    log_density = model.log_probability(obs, state, actions[0])
    assert model.probability(obs, state, actions[0]) == pytest.approx(math.exp(log_density))


def test_port_terminal_state_is_absorbing_and_worth_nothing(both):
    problem, agent, transition = both
    State, actions = _port_types(agent)
    (gx, gy), _ = problem.task.true_goals
    entered = transition.sample(State(gx - 0.05 if gx > 1 else gx + 0.05, gy), actions[4])  # STAY inside the goal
    assert entered.done
    for action in actions:
        assert transition.sample(entered, action) is entered
        assert agent.reward_model.sample(entered, action, entered) == 0.0


def test_port_counts_its_transitions_and_pomcp_plans_with_it():
    problem = voila.make("floor-positioning")
    make_agent, transition = load_reference(problem.spec.planning_reference)(pomdp_py, problem.task)
    agent = make_agent(problem.task.sample_initial_states(50, generator=torch.Generator().manual_seed(0)).tolist())
    transition.steps = 0
    planner = pomdp_py.POMCP(max_depth=5, num_sims=50, discount_factor=problem.task.discount,
                             exploration_const=100.0, rollout_policy=agent.policy_model)
    action = planner.plan(agent)
    assert 0 <= action.k < fp.NUM_ACTIONS and transition.steps >= 50


def test_bench_planner_loads_the_reference_from_the_spec(tmp_path):
    from voila.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench", "planner", "--budget", "0.05", "--runs", "1", "--tuned", "", "--threads", "1",
                 "--pomcp-depth", "5", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["reference"]["name"] == "pomdp_py POMCP" and result["reference"]["sim_steps_per_s"] > 0
    assert result["configurations"][0]["ratio_vs_reference"] > 0


def test_bench_planner_without_a_port_asks_for_no_reference(monkeypatch, capsys):
    from voila.cli import main

    spec = problem_spec("floor-positioning")
    monkeypatch.setitem(REGISTRY, "no-port", replace(spec, name="no-port", planning_reference=None))
    with pytest.raises(SystemExit, match="no-port has no pomdp_py port.*pass --no-reference"):
        main(["bench", "planner", "--problem", "no-port", "--budget", "0.05", "--runs", "1", "--tuned", ""])
    args = ["bench", "planner", "--problem", "no-port", "--budget", "0.05", "--runs", "1", "--tuned", "",
            "--threads", "1", "--no-reference"]
    assert main(args) in (0, None)
    assert "reference" not in json.loads(capsys.readouterr().out)
