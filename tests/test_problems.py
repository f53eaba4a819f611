"""Conformance suite: every registered problem (and the tests' toy problem) passes these checks.

A new problem gets them by registering. Where a problem ships a scalar reference
(``tests/references/<name with underscores>.py`` with ``check_parity(problem)``), the batched
model is checked against it.
"""

import importlib.util
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import toy_problem
import voila
from voila.problems import STATE_KINDS, ProblemSpec, Split, register
from voila.problems import spec as problem_spec

register(toy_problem.SPEC, replace=True)
NAMES = voila.problems()
B = 7


@pytest.fixture(params=NAMES)
def spec(request) -> ProblemSpec:
    return problem_spec(request.param)


def _dtype(spec):
    return torch.uint8 if spec.image else torch.float64


def test_the_registry_holds_the_toy_and_the_shipped_problems():
    assert {"floor-positioning", toy_problem.NAME} <= set(NAMES)
    with pytest.raises(KeyError, match="known problems: .*floor-positioning"):
        voila.make("no-such-problem")
    with pytest.raises(ValueError, match="registered already"):
        register(toy_problem.SPEC)


def test_gymnasium_env_passes_the_checker_with_the_declared_space(spec):
    env = gym.make(spec.env_id)
    check_env(env.unwrapped)
    obs, info = env.reset(seed=3)
    assert env.observation_space.dtype == (np.uint8 if spec.image else np.float32)
    assert obs.dtype == env.observation_space.dtype and env.observation_space.contains(obs)
    again, info2 = env.reset(seed=3)
    np.testing.assert_array_equal(obs, again)
    np.testing.assert_array_equal(info["state"], info2["state"])
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert isinstance(reward, float) and isinstance(terminated, bool) and "state" in info


def test_every_world_variant_has_a_gymnasium_id_that_steps_in_it(spec):
    from voila.envs.gym_env import variant_env_ids

    for world, (env_id, split) in variant_env_ids(spec).items():
        env = gym.make(env_id)
        check_env(env.unwrapped)
        problem = env.unwrapped.problem
        assert vars(problem.simulator) == vars(voila.make(spec.name, world=world).simulator)  # that world's parameters
        assert split is None or (problem.split == split and spec.splits[split].world == world)
        obs, info = env.reset(seed=1)
        assert env.observation_space.contains(obs)
        env.step(env.action_space.sample())


def test_every_interface_method_has_the_documented_shape_and_dtype(spec):
    problem = voila.make(spec.name)
    wm, task = problem.simulator, problem.task
    S, A = wm.state_dim, wm.num_actions
    assert len(spec.state_kinds) == S and set(spec.state_kinds) <= set(STATE_KINDS)
    assert task.num_actions == A and 0 <= spec.null_action < A
    assert not spec.action_names or len(spec.action_names) == A
    g = torch.Generator().manual_seed(0)
    states = problem.sample_start_states(B, generator=g).double()
    assert states.shape == (B, S) and torch.isfinite(states).all()
    b0 = task.sample_initial_states(B, generator=g)
    assert b0.shape == (B, S) and b0.is_floating_point()
    actions = torch.randint(A, (B,), generator=g)
    nxt = wm.sample_next_states(states, actions, generator=g)
    assert nxt.shape == (B, S) and nxt.dtype == states.dtype
    obs = wm.sample_observations(nxt, actions, generator=g)
    assert obs.shape == (B, *wm.obs_shape)
    assert obs.dtype == torch.uint8 if spec.image else obs.is_floating_point()
    log_lik = wm.log_likelihood(nxt, actions, obs)
    assert log_lik.shape == (B,) and torch.isfinite(log_lik).all()
    reward = task.reward(states, actions, nxt)
    assert reward.shape == (B,) and reward.is_floating_point()
    for flags in (task.is_terminal(nxt), task.is_success(nxt)):
        assert flags.shape == (B,) and flags.dtype == torch.bool
    together = task.reward_and_terminal(states, actions, nxt)  # what planners call: the same two answers
    assert torch.equal(together[0], reward) and torch.equal(together[1], task.is_terminal(nxt))
    if task.heuristic_value is not None:
        h = task.heuristic_value(nxt)
        assert h.shape == (B,) and torch.isfinite(h).all()
    static = [j for j, kind in enumerate(spec.state_kinds) if kind in ("static", "parameter")]
    assert torch.equal(nxt[:, static], states[:, static])  # static dimensions never change
    angles = [j for j, kind in enumerate(spec.state_kinds) if kind == "angle"]
    assert ((nxt[:, angles] >= -math.pi) & (nxt[:, angles] < math.pi)).all()


def test_same_seed_same_numbers(spec):
    problem = voila.make(spec.name)

    def draw(seed):
        g = torch.Generator().manual_seed(seed)
        states = problem.sample_start_states(B, generator=g).double()
        actions = torch.randint(problem.simulator.num_actions, (B,), generator=g)
        nxt = problem.simulator.sample_next_states(states, actions, generator=g)
        return states, nxt, problem.simulator.sample_observations(nxt, actions, generator=g)

    first, second, other = draw(5), draw(5), draw(6)
    for a, b in zip(first, second):
        assert torch.equal(a, b)
    assert not torch.equal(first[0], other[0])


def test_every_split_and_world_variant_builds(spec):
    for name, split in spec.splits.items():
        problem = voila.make(spec.name, split=name)
        assert problem.split == name
        # the agent's "true" model is the reference world, whatever world the robot lives in
        if split.world == spec.reference_world:
            assert problem.true_model is problem.simulator
        else:
            assert problem.true_model is not problem.simulator
        states = problem.sample_start_states(4, generator=torch.Generator().manual_seed(1))
        assert states.shape == (4, problem.simulator.state_dim)
    with pytest.raises(KeyError, match="splits:"):
        voila.make(spec.name, split="no-such-split")


def test_batched_model_matches_the_scalar_reference_where_one_is_shipped(spec):
    path = Path(__file__).parent / "references" / f"{spec.name.replace('-', '_')}.py"
    if not path.is_file():
        pytest.skip(f"{spec.name} ships no scalar reference")
    module_spec = importlib.util.spec_from_file_location(f"reference_{path.stem}", path)
    reference = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(reference)
    reference.check_parity(voila.make(spec.name))


def test_the_agent_loop_runs_and_starts_from_o0(spec):
    problem = voila.make(spec.name)
    belief = problem.initial_belief(64, generator=torch.Generator().manual_seed(0))
    assert belief.state_kinds == spec.state_kinds
    planner = voila.GreedyPlanner(problem.task, problem.true_model)
    result = voila.run_episode(problem, planner, problem.true_model, belief, planning_time_s=0.01, seed=2,
                               max_steps=3, record_particles=True)
    assert 1 <= result.num_steps <= 3 and result.initial_observation is not None
    assert np.asarray(result.initial_observation).shape == tuple(problem.simulator.obs_shape)


def test_a_learned_model_trained_briefly_loads_and_plans_one_step(spec, tmp_path):
    from voila.learning import PROFILES, collect_problem, load_world_model, train_world_model

    problem = voila.make(spec.name, split=spec.data_split)
    data = collect_problem(problem, 600, seed=0, num_envs=8)
    assert data.header["state_kinds"] == list(spec.state_kinds) and data.header["split"] == spec.data_split
    tiny = {name: {"width": 32, "num_layers": 2, "steps": 30, "batch_size": 64, "warmup_steps": 5}
            for name in ("transition_diffusion", "transition_distilled", "observation_mean", "observation_diffusion",
                         "observation_distilled", "likelihood", "autoencoder")}
    cfg = PROFILES["fast"].override({**tiny, "distill_target_batch": 4096, "distill_ode_steps": 3,
                                     "distill_targets_per_row": 1})
    train_world_model(data, tmp_path / "model", cfg)
    learned = load_world_model(tmp_path / "model")
    evaluation = voila.make(spec.name)
    belief = evaluation.initial_belief(64, generator=torch.Generator().manual_seed(0))
    planner = voila.VOPP(evaluation.task, learned, voila.VOPPConfig(num_parallel_sims=64, max_depth=3,
                                                                    simulations=128))
    action, info = planner.plan(belief, 30.0)
    assert 0 <= action < learned.num_actions and info["simulations"] >= 128


def test_a_bad_spec_is_refused_with_what_to_fix():
    base = dict(name="bad", env_id="voila/Bad-v0", make_world=toy_problem.CorridorWorld,
                make_task=toy_problem.CorridorTask, null_action=1)
    with pytest.raises(ValueError, match="unknown state kinds"):
        ProblemSpec(state_kinds=("continuous", "wobbly"), **base)
    with pytest.raises(ValueError, match="unknown world"):
        ProblemSpec(state_kinds=("continuous", "static"), splits={"default": Split("x", world="moon")}, **base)
    with pytest.raises(ValueError, match=r"draw state dimensions 0..1, got \(0, 2\) \(goal\)"):
        ProblemSpec(state_kinds=("continuous", "static"), plot_more_dims=((0, 2, "goal"),), **base)
    with pytest.raises(ValueError, match="unknown split"):
        ProblemSpec(state_kinds=("continuous", "static"), eval_splits=("nope",), **base)
    for view in (((1.0, 0.0, 0.0),), ()):
        with pytest.raises(ValueError, match=r"observation_view must be F >= 1 rows of 2 coefficients"):
            ProblemSpec(state_kinds=("continuous", "static"), observation_view=view, **base)


def test_voila_experiment_runs_the_toy_problem_end_to_end(tmp_path):
    """The toy problem goes through collection, training, both evaluation splits (one in a world
    variant), its task variant, tables and figures with no code of its own outside its file."""
    from voila.cli import main

    tiny = json.dumps({name: {"width": 32, "num_layers": 2, "steps": 40, "batch_size": 64, "warmup_steps": 5}
                       for name in ("transition_diffusion", "transition_distilled", "observation_mean",
                                    "observation_diffusion", "observation_distilled", "likelihood")}
                      | {"distill_ode_steps": 3, "distill_targets_per_row": 1})
    args = ["experiment", toy_problem.NAME, "--out", str(tmp_path), "--transitions", "800", "--episodes", "2",
            "--variant-episodes", "1", "--planning-time", "0.05", "--particles", "200", "--threads", "1",
            "--train-override", tiny]
    assert main(args) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["splits"]) == {"default", "slippery"}
    assert results["splits"]["default"]["learned"]["episodes"] == 2
    assert results["splits"]["slippery"]["true_model"]["episodes"] == 2  # --episodes over the split's own count
    assert results["variants"]["big reward"]["learned"]["episodes"] == 1
    log = (tmp_path / "eval_slippery_true.json.episodes.jsonl").read_text().splitlines()
    assert json.loads(log[0])["header"]["split"] == "slippery"
    data_header = json.loads((tmp_path / "data" / "header.json").read_text())
    assert data_header["split"] == "train" and data_header["state_kinds"] == ["continuous", "static"]
    table = (tmp_path / "results.md").read_text()
    assert "a paper" in table and "Split slippery" in table and "big reward" in table
    assert (tmp_path / "results.csv").is_file() and (tmp_path / "results_slippery.csv").is_file()
    assert (tmp_path / "belief_evolution.png").stat().st_size > 10_000
    assert (tmp_path / "belief_evolution_slippery.png").stat().st_size > 10_000  # the other world's split


def test_a_problems_training_override_applies_to_every_profile_or_to_the_one_it_names():
    """FloorPositioning's description trains its fast profile's transition samplers otherwise; the
    paper profile is left as it is, a field outside a profile's key reaches every profile, and a
    field no TrainConfig has is refused by name."""
    from voila.learning.config import FAST, PAPER, profile_config

    fast = profile_config("fast", 0, problem_spec("floor-positioning").train_override)
    assert fast.fourier_scale == 0.5 and fast.transition_distilled.steps == 32000 and fast.profile == "fast"
    assert fast.transition_distilled.width == FAST.transition_distilled.width  # partial component entries merge
    paper = profile_config("paper", 0, problem_spec("floor-positioning").train_override)
    assert paper.to_dict() == PAPER.to_dict()
    both = profile_config("paper", 3, {"likelihood_group": 2, "fast": {"fourier_scale": 0.5}})
    assert both.likelihood_group == 2 and both.fourier_scale == PAPER.fourier_scale and both.seed == 3
    with pytest.raises(ValueError, match="unknown training option 'fourier_scal'"):
        profile_config("fast", 0, {"fast": {"fourier_scal": 0.5}})
