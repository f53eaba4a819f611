"""A plain scalar FloorPositioning written from the spec (shared/specs/floor_positioning.md),
one state at a time in Python floats, to check the batched simulator against."""

import math

WALLS = [(0.4, 0.0, 0.1), (0.4, 0.4, 0.5), (1.2, 0.5, 0.6), (1.2, 0.9, 1.0)]


def goals(y):
    """(true goal, false goal) of the floor of a state with height y."""
    if y <= 0.5:
        return (2.0, 0.25), (0.0, 0.25)
    return (0.0, 0.75), (2.0, 0.75)


def inside(px, py, goal):
    return (px - goal[0]) ** 2 + (py - goal[1]) ** 2 + 1e-6 <= 0.01


def move(action):
    return 0.05 * ((action % 3) - 1), 0.05 * ((action // 3) - 1)


def step(x, y, action):
    """(next x, next y, reward, terminal)."""
    dx, dy = move(action)
    nx, ny = x + dx, y + dy
    true_goal, false_goal = goals(y)
    blocked = nx < 0 or nx > 2 or ny < 0 or ny > 1
    if (y <= 0.5 and ny > 0.5) or (y >= 0.5 and ny < 0.5):
        blocked = True
    for wx, lo, hi in WALLS:
        crosses = (x <= wx < nx) or (nx < wx <= x)
        if crosses and (lo < y < hi or lo < ny < hi):
            blocked = True
    if inside(nx, ny, true_goal):
        blocked = False
    if blocked:
        nx, ny = x, y
    terminal = inside(nx, ny, goals(ny)[0])
    if terminal:
        reward = 100.0
    else:
        reward = -1.0
        if not inside(x, y, false_goal) and inside(x + dx, y + dy, false_goal):
            reward -= 100.0
    return nx, ny, reward, terminal


def observation_mean(x, y):
    left, down, right, up = x, y, 2 - x, 1 - y
    for wx, lo, hi in WALLS:
        if lo < y < hi:
            if x > wx:
                left = min(left, x - wx)
            if x < wx:
                right = min(right, wx - x)
    if 0 < x < 2:
        if y > 0.5:
            down = min(down, y - 0.5)
        if y < 0.5:
            up = min(up, 0.5 - y)
    return [left, down, right, up]


def log_likelihood(x, y, obs):
    mean = observation_mean(x, y)
    return sum(-0.5 * ((o - m) / 0.01) ** 2 - math.log(0.01 * math.sqrt(2 * math.pi)) for o, m in zip(obs, mean))


def check_parity(problem, seed: int = 0) -> None:
    """The conformance suite's check: the batched true model and task against this scalar
    reference on random states of the arena and every action (next state, reward, termination,
    observation mean and log-likelihood)."""
    import torch

    g = torch.Generator().manual_seed(seed)
    states = torch.rand(200, 2, generator=g, dtype=torch.float64) * torch.tensor([2.0, 1.0], dtype=torch.float64)
    all_states, actions = states.repeat_interleave(9, 0), torch.arange(9).repeat(200)
    nxt = problem.true_model.sample_next_states(all_states, actions)
    rewards, terminal = problem.task.reward(all_states, actions, nxt), problem.task.is_terminal(nxt)
    obs = problem.true_model.sample_observations(nxt, actions, generator=g)
    log_lik = problem.true_model.log_likelihood(nxt, actions, obs)
    for i, ((x, y), a) in enumerate(zip(all_states.tolist(), actions.tolist())):
        nx, ny, reward, done = step(x, y, a)
        assert (nx, ny) == tuple(nxt[i].tolist()) and reward == float(rewards[i]) and done == bool(terminal[i])
        assert math.isclose(log_likelihood(nx, ny, obs[i].tolist()), float(log_lik[i]), rel_tol=1e-9, abs_tol=1e-9)
