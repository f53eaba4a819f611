import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from references import floor_positioning as ref
import voila
from voila.envs.floor_positioning import NUM_ACTIONS


@pytest.fixture(scope="module")
def problem():
    return voila.make("floor-positioning")


def _test_states(n_random=3000, seed=0):
    """Uniform states over the arena plus states within 0.06 m of every wall, band edge and goal."""
    g = torch.Generator().manual_seed(seed)
    uniform = torch.rand(n_random, 2, generator=g, dtype=torch.float64) * torch.tensor([2.0, 1.0], dtype=torch.float64)
    near = []
    for wx, lo, hi in ref.WALLS:
        for y_edge in (lo, hi):
            xs = wx + (torch.rand(200, generator=g, dtype=torch.float64) - 0.5) * 0.12
            ys = y_edge + (torch.rand(200, generator=g, dtype=torch.float64) - 0.5) * 0.12
            near.append(torch.stack([xs, ys], 1))
    for y_edge in (0.0, 0.5, 1.0):
        xs = torch.rand(300, generator=g, dtype=torch.float64) * 2
        ys = y_edge + (torch.rand(300, generator=g, dtype=torch.float64) - 0.5) * 0.12
        near.append(torch.stack([xs, ys], 1))
    for x_edge in (0.0, 2.0):
        xs = x_edge + (torch.rand(300, generator=g, dtype=torch.float64) - 0.5) * 0.12
        ys = torch.rand(300, generator=g, dtype=torch.float64)
        near.append(torch.stack([xs, ys], 1))
    for gx, gy in [(2.0, 0.25), (0.0, 0.75), (0.0, 0.25), (2.0, 0.75)]:
        xs = gx + (torch.rand(300, generator=g, dtype=torch.float64) - 0.5) * 0.4
        ys = gy + (torch.rand(300, generator=g, dtype=torch.float64) - 0.5) * 0.4
        near.append(torch.stack([xs, ys], 1))
    # exact grid points on the walls and band edges (the strict comparisons matter there)
    grid = torch.tensor([[x, y] for x in (0.35, 0.4, 0.45, 1.15, 1.2, 1.25) for y in (0.0, 0.05, 0.1, 0.4, 0.45, 0.5, 0.55, 0.6, 0.9, 0.95, 1.0)], dtype=torch.float64)
    states = torch.cat([uniform, *near, grid]).clamp(min=torch.tensor([-0.05, 0.0], dtype=torch.float64), max=torch.tensor([2.05, 1.0], dtype=torch.float64))
    return states


def test_batched_step_equals_scalar_reference(problem):
    states = _test_states()
    n = states.shape[0]
    all_states = states.repeat_interleave(NUM_ACTIONS, 0)
    actions = torch.arange(NUM_ACTIONS).repeat(n)
    next_states = problem.true_model.sample_next_states(all_states, actions)
    rewards = problem.task.reward(all_states, actions, next_states)
    terminal = problem.task.is_terminal(next_states)
    expected = [ref.step(float(x), float(y), int(a)) for (x, y), a in zip(all_states.tolist(), actions.tolist())]
    exp_next = torch.tensor([[e[0], e[1]] for e in expected], dtype=torch.float64)
    assert torch.equal(next_states, exp_next)
    assert torch.equal(rewards, torch.tensor([e[2] for e in expected], dtype=torch.float64))
    assert torch.equal(terminal, torch.tensor([e[3] for e in expected]))
    together = problem.task.reward_and_terminal(all_states, actions, next_states)  # the planner's one call
    assert torch.equal(together[0], rewards) and torch.equal(together[1], terminal)
    # the sample exercises every outcome: blocked moves, goal entries and false-goal penalties
    assert (next_states == all_states).all(1).sum() > 1000
    assert terminal.sum() > 50
    assert (rewards == -101).sum() > 5


def test_the_wall_tables_refuse_walls_their_fast_tests_do_not_cover(monkeypatch):
    """next_states_of tests a band as max(y, y') > lo and min(y, y') < hi, which equals "y or y'
    strictly inside" only for bands taller than a move's step; observation_means needs disjoint
    bands. Walls that break either are refused by name, not simulated wrongly."""
    import voila.envs.floor_positioning as fp

    monkeypatch.setattr(fp, "SHORT_WALLS", ((0.4, 0.0, 0.05), (1.2, 0.5, 0.6)))
    with pytest.raises(ValueError, match="taller than a move's vertical step"):
        fp._walls_by_x()
    monkeypatch.setattr(fp, "SHORT_WALLS", ((0.4, 0.0, 0.2), (1.2, 0.1, 0.3)))
    with pytest.raises(ValueError, match="disjoint y bands"):
        fp._disjoint_bands()


def test_observation_means_equal_scalar_reference(problem):
    from voila.envs.floor_positioning import observation_means

    states = _test_states(seed=1)
    expected = torch.tensor([ref.observation_mean(float(x), float(y)) for x, y in states.tolist()], dtype=torch.float64)
    assert torch.equal(observation_means(states), expected)
    assert torch.equal(problem.true_model.observation_means(states), expected)


def test_observation_noise_is_gaussian_with_std_0_01(problem):
    state = torch.tensor([[1.0, 0.45]], dtype=torch.float64).repeat(20000, 1)
    actions = torch.full((20000,), 4)
    obs = problem.true_model.sample_observations(state, actions, generator=torch.Generator().manual_seed(0))
    noise = obs - torch.tensor([0.6, 0.45, 1.0, 0.05], dtype=torch.float64)
    assert noise.mean(0).abs().max() < 4 * 0.01 / math.sqrt(20000)
    assert (noise.std(0) - 0.01).abs().max() < 0.0003
    corr = torch.corrcoef(noise.T) - torch.eye(4, dtype=torch.float64)
    assert corr.abs().max() < 0.05


def test_log_likelihood_is_the_exact_gaussian(problem):
    g = torch.Generator().manual_seed(3)
    states = _test_states(500, seed=3)[:500]
    obs = torch.rand(500, 4, generator=g, dtype=torch.float64)
    actions = torch.randint(0, 9, (500,), generator=g)
    got = problem.true_model.log_likelihood(states, actions, obs)
    expected = torch.tensor([ref.log_likelihood(x, y, o) for (x, y), o in zip(states.tolist(), obs.tolist())], dtype=torch.float64)
    torch.testing.assert_close(got, expected, rtol=1e-10, atol=1e-8)


def test_initial_distribution(problem):
    s = problem.task.sample_initial_states(40000, generator=torch.Generator().manual_seed(0))
    assert s.shape == (40000, 2) and s.dtype == torch.float32
    assert s[:, 0].min() >= 0.8 and s[:, 0].max() <= 1.2
    lower = s[:, 1] <= 0.5
    assert abs(lower.float().mean() - 0.5) < 0.01
    assert s[lower, 1].min() >= 0.1 and s[lower, 1].max() <= 0.4
    assert s[~lower, 1].min() >= 0.6 and s[~lower, 1].max() <= 0.9
    assert abs(s[:, 0].mean() - 1.0) < 0.005 and abs(s[lower, 1].mean() - 0.25) < 0.005


def test_task_constants_and_heuristic(problem):
    task = problem.task
    assert task.discount == 0.99 and task.max_steps == 200 and task.num_actions == 9
    s = torch.tensor([[1.87, 0.25], [1.0, 0.25], [0.0, 0.75], [2.0, 0.25]])
    h = task.heuristic_value(s)
    assert h[2] == 0 and h[3] == 0  # terminal
    assert h[0] == 100  # one move reaches the goal
    assert h[1] < h[0]


def test_task_variant_changes_reward_not_world():
    variant = voila.make("floor-positioning", true_goals=((1.0, 0.25), (1.0, 0.75)), goal_reward=50.0)
    state = torch.tensor([[0.95, 0.25]])
    nxt = variant.true_model.sample_next_states(state, torch.tensor([5]))
    assert variant.task.is_terminal(nxt).item()
    assert variant.task.reward(state, torch.tensor([5]), nxt).item() == 50.0
    with pytest.raises(TypeError, match="bad task option"):
        voila.make("floor-positioning", goal_rewrd=1.0)


@pytest.mark.filterwarnings("ignore:.*Box observation space")
def test_gymnasium_env_passes_checker_and_follows_spec():
    env = gym.make("voila/FloorPositioning-v0")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=7)
    assert obs.shape == (4,) and obs.dtype == np.float32
    x, y = info["state"]
    assert 0.8 <= x <= 1.2
    obs2, info2 = env.reset(seed=7)
    np.testing.assert_array_equal(obs, obs2)
    for t in range(200):
        obs, reward, terminated, truncated, info = env.step(4)  # STAY until the time limit
        assert reward == -1.0 and not terminated
        assert truncated == (t == 199)
    # walking to the true goal terminates with +100
    env.reset(seed=1)
    state = env.unwrapped._state
    lower = state[0, 1] <= 0.5
    total, terminated = 0.0, False
    while not terminated:
        _, reward, terminated, truncated, info = env.step(5 if lower else 3)
        total += reward
        assert not truncated
    assert reward == 100.0 and info["success"]


def test_bad_input_errors(problem):
    wm, task = problem.true_model, problem.task
    good = torch.zeros(3, 2) + 0.5
    with pytest.raises(ValueError, match=r"shape \[B, 2\]"):
        wm.sample_next_states(torch.zeros(3, 3), torch.zeros(3, dtype=torch.long))
    with pytest.raises(TypeError, match="float tensor"):
        wm.sample_next_states(torch.zeros(3, 2, dtype=torch.long), torch.zeros(3, dtype=torch.long))
    with pytest.raises(TypeError, match="integer"):
        wm.sample_next_states(good, torch.zeros(3))
    with pytest.raises(ValueError, match="shape \\[3\\]"):
        wm.sample_next_states(good, torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match="id 9, outside the valid range 0..8"):
        wm.sample_next_states(good, torch.tensor([0, 9, 1]))
    with pytest.raises(ValueError, match="id -1"):
        task.reward(good, torch.tensor([0, -1, 1]), good)
    with pytest.raises(ValueError, match="NaN"):
        wm.sample_next_states(torch.tensor([[0.5, float("nan")]]), torch.tensor([0]))
    with pytest.raises(ValueError, match="NaN"):
        wm.log_likelihood(good, torch.zeros(3, dtype=torch.long), torch.full((3, 4), float("nan")))
    with pytest.raises(ValueError, match=r"shape \[3, 4\]"):
        wm.log_likelihood(good, torch.zeros(3, dtype=torch.long), torch.zeros(3, 5))
    with pytest.raises(KeyError, match="known problems: floor-positioning"):
        voila.make("floor-positionin")
    with voila.unchecked():  # value checks off inside planners' loops; shape checks stay
        wm.sample_next_states(good, torch.tensor([0, 1, 2]))
        with pytest.raises(ValueError, match="shape"):
            wm.sample_next_states(torch.zeros(3, 3), torch.zeros(3, dtype=torch.long))


def test_heuristic_counts_the_fewest_moves_to_the_goal_disc(problem):
    """Brute force: breadth-first search over move sequences (walls ignored) from grid states."""
    task = problem.task
    deltas = [(0.05 * ((k % 3) - 1), 0.05 * ((k // 3) - 1)) for k in range(9)]
    states = [(1.9, 0.1), (1.8, 0.4), (1.6, 0.0), (0.2, 0.95), (1.75, 0.3), (0.1, 0.55)]
    for x, y in states:
        goal = ref.goals(y)[0]
        frontier, n = {(round(x, 6), round(y, 6))}, 0
        while not any(ref.inside(px, py, goal) for px, py in frontier):
            frontier = {(round(px + dx, 6), round(py + dy, 6)) for px, py in frontier for dx, dy in deltas}
            n += 1
        h = float(task.heuristic_value(torch.tensor([[x, y]], dtype=torch.float64))[0])
        expected = -(1 - 0.99 ** (n - 1)) / 0.01 + 0.99 ** (n - 1) * 100
        assert h == pytest.approx(expected), (x, y, n)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_numpy_and_torch_paths_agree_bit_for_bit(problem, monkeypatch, dtype):
    """On CPU tensors the hot functions compute through numpy; elsewhere (a GPU) through torch,
    the same code: forced onto torch here, every output must be the same, of the same kind."""
    import voila.envs.floor_positioning as fp

    states = _test_states().to(dtype)
    n = states.shape[0]
    states = torch.cat([states.repeat_interleave(NUM_ACTIONS, 0), torch.rand(20_000, 2, dtype=dtype) * torch.tensor([2.0, 1.0], dtype=dtype)])
    actions = torch.cat([torch.arange(NUM_ACTIONS).repeat(n), torch.randint(0, NUM_ACTIONS, (20_000,))])
    world, task = problem.true_model, problem.task
    observations = fp.observation_means(states) + 0.01 * torch.randn(states.shape[0], 4, dtype=dtype)

    def outputs():
        next_states = world.sample_next_states(states, actions)
        return (next_states, world.observation_means(next_states), world.log_likelihood(next_states, actions, observations),
                *task.reward_and_terminal(states, actions, next_states), task.is_terminal(next_states), task.heuristic_value(states))

    assert fp.array_namespace(states, actions) is np
    through_numpy = outputs()
    monkeypatch.setattr(fp, "array_namespace", lambda *tensors: torch)
    through_torch = outputs()
    for a, b in zip(through_numpy, through_torch, strict=True):
        assert isinstance(a, torch.Tensor) and a.dtype == b.dtype and torch.equal(a, b)
    assert [t.dtype for t in through_numpy] == [dtype] * 4 + [torch.bool, torch.bool, dtype]
