"""A plain scalar LeggedNavigation written from the spec (shared/specs/legged_navigation.md), one
state at a time in Python floats and ``math``, to check the batched simulator against.

Only the choices the spec leaves open are read from the module: the colours, the darkening law,
how far a collided robot is carried on into the obstacle and the order of the transition's noise
draws (its docstring). The geometry is built here as
line segments (the batched renderer uses slabs of boxes) and the projection divides by depth
(the batched one compares depths against a per-row table).
"""

import math

from voila.envs.legged_navigation import COLLISION_CARRY_SUBSTEPS, COLOURS, DARKENING_FLOOR, DARKENING_LENGTH_M

CONFIGS = {1: (-2.0, 6.0, 3.0, -6.0), 2: (-2.0, -6.0, 3.0, 6.0), 3: (-2.0, 0.0, 3.0, 0.0),
           4: (-3.0, 4.5, 2.0, -4.5), 5: (-2.0, -5.0, 3.5, 7.0)}
OBSTACLES = [(-5.0, 4.0), (0.5, -2.5), (5.5, 2.5), (6.0, -2.5)]
COMMANDS = [(1.0, 0.0), (0.5, 0.0), (0.0, 0.8), (0.0, -0.8), (0.8, 0.4), (0.8, -0.4)]
RADIUS = 0.4
GOAL = (7.5, -7.5)
SKY, FLOOR, GOAL_FLOOR, BOUNDARY, WALL_A, WALL_B, OBSTACLE = range(7)


def rectangles(walls):
    """(lo_x, hi_x, lo_y, hi_y, surface id, height) of every solid rectangle."""
    xa, ga, xb, gb = walls
    out = []
    for x, g, surface in ((xa, ga, WALL_A), (xb, gb, WALL_B)):
        out.append((x - 0.15, x + 0.15, -10.0, g - 1.5, surface, 2.0))
        out.append((x - 0.15, x + 0.15, g + 1.5, 10.0, surface, 2.0))
    for cx, cy in OBSTACLES:
        out.append((cx - 0.5, cx + 0.5, cy - 0.5, cy + 0.5, OBSTACLE, 1.0))
    return out


def collided(x, y, walls):
    if abs(x) > 10 - RADIUS or abs(y) > 10 - RADIUS:
        return True
    for lo_x, hi_x, lo_y, hi_y, _, _ in rectangles(walls):
        nx, ny = min(max(x, lo_x), hi_x), min(max(y, lo_y), hi_y)  # nearest point of the rectangle
        if (x - nx) ** 2 + (y - ny) ** 2 < RADIUS**2:
            return True
    return False


def in_goal(x, y):
    return (x - GOAL[0]) ** 2 + (y - GOAL[1]) ** 2 <= 4.0


def step(state, action, noise):
    """(next state, reward, terminal) of ``state`` (10 floats) under ``action`` with the draws
    ``noise`` = (u_gait, z_v, z_omega, u_stumble, z_drift)."""
    x, y, c, s, v, w = state[:6]
    walls = state[6:]
    u_gait, z_v, z_w, u_stumble, z_drift = noise
    v_cmd, w_cmd = COMMANDS[action]
    p_nominal = 0.6 if -1.0 <= x <= 1.0 else 0.85
    if u_gait < p_nominal:
        v_star, w_star = v_cmd * (1 + 0.05 * z_v), w_cmd + 0.05 * z_w
    else:
        v_star, w_star = v_cmd * (0.3 + 0.4 * u_stumble), w_cmd + 0.3 * z_w
    drift = 0.05 * z_drift
    theta = math.atan2(s, c)
    def substep(x, y, theta, v, w):
        v = v_star + (v - v_star) * math.exp(-0.1 / 0.3)
        w = w_star + (w - w_star) * math.exp(-0.1 / 0.3)
        return (x + 0.1 * (v * math.cos(theta) - drift * math.sin(theta)),
                y + 0.1 * (v * math.sin(theta) + drift * math.cos(theta)), theta + 0.1 * w, v, w)

    done = collided(x, y, walls) or in_goal(x, y)
    for _ in range(20):
        if done:
            break
        x, y, theta, v, w = substep(x, y, theta, v, w)
        done = collided(x, y, walls) or in_goal(x, y)
    if collided(x, y, walls) and not collided(*state[:2], walls):
        for _ in range(COLLISION_CARRY_SUBSTEPS):  # carried on while the next pose still overlaps
            nxt = substep(x, y, theta, v, w)
            if not collided(nxt[0], nxt[1], walls) or abs(nxt[0]) > 10 or abs(nxt[1]) > 10:
                break
            x, y, theta, v, w = nxt
    nxt = [x, y, math.cos(theta), math.sin(theta), v, w, *walls]
    if collided(x, y, walls):
        return nxt, -500.0, True
    if in_goal(x, y):
        return nxt, 500.0, True
    return nxt, -1.0, False


def ray_segment(ox, oy, dx, dy, ax, ay, bx, by):
    """Distance along the ray (o, d) to the segment a-b, or None."""
    ex, ey = bx - ax, by - ay
    denom = dx * ey - dy * ex
    if denom == 0:
        return None
    t = ((ax - ox) * ey - (ay - oy) * ex) / denom
    u = ((ax - ox) * dy - (ay - oy) * dx) / denom
    return t if t >= 0 and 0 <= u <= 1 else None


def render(state):
    """The noise-free image (brightness 1) as [3][32][32] floats in [0, 1]."""
    x, y, c, s = state[:4]
    theta = math.atan2(s, c)
    surfaces = []  # (segments, surface id, height)
    for lo_x, hi_x, lo_y, hi_y, surface, height in rectangles(state[6:]):
        corners = [(lo_x, lo_y), (hi_x, lo_y), (hi_x, hi_y), (lo_x, hi_y)]
        surfaces.append(([(corners[k], corners[(k + 1) % 4]) for k in range(4)], surface, height))
    square = [(-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)]
    surfaces.append(([(square[k], square[(k + 1) % 4]) for k in range(4)], BOUNDARY, 3.0))
    f = 16 / math.tan(math.pi / 4)
    image = [[[0.0] * 32 for _ in range(32)] for _ in range(3)]
    for j in range(32):
        alpha = math.atan((16 - (j + 0.5)) / f)
        dx, dy = math.cos(theta + alpha), math.sin(theta + alpha)
        hits = []  # (ray length, surface id, height)
        for segments, surface, height in surfaces:
            ts = [ray_segment(x, y, dx, dy, *a, *b) for a, b in segments]
            ts = [t for t in ts if t is not None]
            if ts:
                hits.append((min(ts), surface, height))
        for i in range(32):
            v = i + 0.5 - 16  # below the horizon when positive
            best, surface = math.inf, SKY
            if v > 0:
                best = 0.5 * f / v / math.cos(alpha)  # horizontal distance to the ground point
                gx, gy = x + best * dx, y + best * dy
                surface = GOAL_FLOOR if in_goal(gx, gy) else FLOOR
            for length, hit_surface, height in hits:
                z = length * math.cos(alpha)
                top, bottom = f * (0.5 - height) / z, f * 0.5 / z
                if top <= v <= bottom and length < best:
                    best, surface = length, hit_surface
            darkening = DARKENING_FLOOR + (1 - DARKENING_FLOOR) * math.exp(-best / DARKENING_LENGTH_M)
            factor = 1.0 if surface == SKY else darkening
            for k in range(3):
                image[k][i][j] = COLOURS[surface][k] * factor
    return image


def _states(rng, n, config=None):
    """Random states over the arena (not inside a rectangle) of ``config`` (default: a random
    one each), any heading and velocities."""
    out = []
    while len(out) < n:
        walls = CONFIGS[config or rng.choice(list(CONFIGS))]
        x, y = rng.uniform(-9.8, 9.8), rng.uniform(-9.8, 9.8)
        if not any(lo_x < x < hi_x and lo_y < y < hi_y for lo_x, hi_x, lo_y, hi_y, _, _ in rectangles(walls)):
            theta = rng.uniform(-math.pi, math.pi)
            out.append([x, y, math.cos(theta), math.sin(theta), rng.uniform(0, 1), rng.uniform(-0.8, 0.8), *walls])
    return out


def check_parity(problem, seed: int = 0) -> None:
    """The conformance suite's check: the batched transition (with the same explicit draws),
    reward and termination against :func:`step` on random states, every action and stumbles,
    and the noise-free images of :func:`render` (up to float rounding) in every configuration."""
    import random

    import torch

    from voila.envs.legged_navigation import transition

    rng = random.Random(seed)
    states = _states(rng, 300)
    actions = [rng.randrange(6) for _ in states]
    noise = [[rng.random(), rng.gauss(0, 1), rng.gauss(0, 1), rng.random(), rng.gauss(0, 1)] for _ in states]
    s = torch.tensor(states, dtype=torch.float64)
    a = torch.tensor(actions)
    nxt = transition(s, a, torch.tensor(noise, dtype=torch.float64))
    rewards, terminal = problem.task.reward(s, a, nxt), problem.task.is_terminal(nxt)
    outcomes = set()
    for i, (state, action, draws) in enumerate(zip(states, actions, noise)):
        expected, reward, done = step(state, action, draws)
        assert max(abs(p - q) for p, q in zip(expected, nxt[i].tolist())) < 1e-9, (state, action, draws)
        assert reward == float(rewards[i]) and done == bool(terminal[i]), (state, action, draws)
        outcomes.add(reward)
    assert outcomes == {-1.0, -500.0, 500.0}  # the sample holds steps, collisions and goal entries
    facing_goal = [4.5, -4.5, math.cos(-math.pi / 4), math.sin(-math.pi / 4), 0.0, 0.0]
    views = [st for config in CONFIGS for st in [*_states(rng, 2, config), facing_goal + list(CONFIGS[config])]]
    means = problem.true_model.observation_means(torch.tensor(views, dtype=torch.float64))
    for i, state in enumerate(views):
        expected = torch.tensor(render(state), dtype=torch.float64)
        levels = (255 * (means[i] - expected)).abs().max()  # in grey levels
        assert levels < 1e-6, (state, float(levels))
    assert ((means[2::3, 1] > means[2::3, 0] + 0.3).flatten(1).sum(1) > 10).all()  # the goal-facing views see it
