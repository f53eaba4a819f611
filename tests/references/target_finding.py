"""A plain scalar TargetFinding written from the spec (shared/specs/target_finding.md), one state
at a time in Python floats, to check the batched simulator against.

Choices the spec leaves open, as the batched simulator documents them: the tracking error's raw
draws (u_slip, z_v, u_v, z_omega) with a slip iff u_slip >= 0.9; semi-implicit Euler sub-steps
(velocities, then position along the old heading, then heading); the pose tested after each
sub-step, the asset first; rays at the centres of each bin's thirds; the reality world's latency
tracks the velocities the action starts with, its gain multiplies both targets.
"""

import math

R = 0.25
WALLS = (-2.45, 2.45, -1.8, 1.8)  # x_lo, x_hi, y_lo, y_hi
PILLAR = (0.05, 0.35, 0.75, 1.05)
BENCH = (0.0, 1.0, -1.8, -1.5)
NOMINAL_SIZES = (0.45, 0.6, 0.45, 0.6)  # box 1 x, y, box 2 x, y
ACTIONS = [(0.25, 0.0), (0.12, 0.0), (0.0, 0.4), (0.0, -0.4), (0.2, 0.3), (0.2, -0.3)]
REALITY = {"gain": 0.85, "latency_steps": 2, "range_sd": 0.04, "dropout": 0.05}


def rect(cx, cy, w, h):
    return (cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2)


def sizes_of(state):
    return tuple(state[12:16]) if len(state) == 16 else NOMINAL_SIZES


def obstacles(state):
    sx1, sy1, sx2, sy2 = sizes_of(state)
    return [PILLAR, BENCH, rect(state[8], state[9], sx1, sy1), rect(state[10], state[11], sx2, sy2)]


def reached(x, y, state):
    return math.hypot(x - state[6], y - state[7]) <= 0.45


def collides(x, y, state):
    x_lo, x_hi, y_lo, y_hi = WALLS
    if x - R < x_lo or x + R > x_hi or y - R < y_lo or y + R > y_hi:
        return True
    for lo_x, hi_x, lo_y, hi_y in obstacles(state):
        px, py = min(max(x, lo_x), hi_x), min(max(y, lo_y), hi_y)
        if (x - px) ** 2 + (y - py) ** 2 < R * R:
            return True
    return False


def step(state, action, noise, gain=1.0, latency_steps=0):
    """The next state of ``state`` (a list of 12 or 16 floats) under ``action`` with the raw
    draws ``noise`` = (u_slip, z_v, u_v, z_omega)."""
    x, y, c, s, v, w = state[:6]
    theta = math.atan2(s, c)
    u_slip, z_v, u_v, z_omega = noise
    v_a, w_a = ACTIONS[action]
    if u_slip < 0.9:
        v_t, w_t = v_a * (1 + 0.08 * z_v), w_a + 0.08 * z_omega
    else:
        v_t, w_t = v_a * (0.5 + 0.4 * u_v), w_a + 0.2 * z_omega
    v_t, w_t = gain * v_t, gain * w_t
    v0, w0 = v, w
    keep = math.exp(-0.1 / 0.3)
    if not (reached(x, y, state) or collides(x, y, state)):
        for k in range(20):
            tv, tw = (v0, w0) if k < latency_steps else (v_t, w_t)
            v, w = tv + (v - tv) * keep, tw + (w - tw) * keep
            x, y = x + v * math.cos(theta) * 0.1, y + v * math.sin(theta) * 0.1
            theta += w * 0.1
            if reached(x, y, state) or collides(x, y, state):
                break
    return [x, y, math.cos(theta), math.sin(theta), v, w, *state[6:]]


def reward(next_state):
    """(reward, terminal) on entering ``next_state``."""
    x, y = next_state[0], next_state[1]
    if reached(x, y, next_state):
        return 100.0, True
    if collides(x, y, next_state):
        return -500.0, True
    return -1.0, False


def ray_range(ox, oy, dx, dy, rectangles):
    """Distance along the ray to the room's walls (from inside) and to each rectangle (0 from inside)."""
    x_lo, x_hi, y_lo, y_hi = WALLS
    best = math.inf
    for wall, d, o in ((x_lo, dx, ox), (x_hi, dx, ox), (y_lo, dy, oy), (y_hi, dy, oy)):
        if d != 0 and (wall - o) / d >= 0:
            best = min(best, (wall - o) / d)
    for lo_x, hi_x, lo_y, hi_y in rectangles:
        if lo_x <= ox <= hi_x and lo_y <= oy <= hi_y:
            return 0.0
        for edge in (lo_x, hi_x):
            if dx != 0:
                t = (edge - ox) / dx
                if t >= 0 and lo_y <= oy + t * dy <= hi_y:
                    best = min(best, t)
        for edge in (lo_y, hi_y):
            if dy != 0:
                t = (edge - oy) / dy
                if t >= 0 and lo_x <= ox + t * dx <= hi_x:
                    best = min(best, t)
    return best


def lidar(state):
    """The 36 bins' noise-free ranges in metres (minimum over 3 rays each), bin 0 the rightmost."""
    x, y = state[0], state[1]
    theta = math.atan2(state[3], state[2])
    rectangles = [*obstacles(state), rect(state[6], state[7], 0.3, 0.2)]
    bins = []
    for k in range(36):
        rays = []
        for j in range(3):
            a = theta + math.radians(-90 + 5 * k + (j + 0.5) * 5 / 3)
            rays.append(ray_range(x, y, math.cos(a), math.sin(a), rectangles))
        bins.append(min(rays))
    return bins


def log_phi(z):
    """log of the standard normal CDF (an asymptotic series far in the lower tail)."""
    if z > -30:
        return math.log(0.5 * math.erfc(-z / math.sqrt(2)))
    return -z * z / 2 - math.log(-z) - 0.5 * math.log(2 * math.pi) + math.log(1 - 1 / z**2 + 3 / z**4)


def log_likelihood(state, observation, range_sd=0.02, dropout=0.02):
    """Sum over bins: density (1 - p) N(o; m, s^2) inside (0, 1), masses at 1 and 0."""
    s, p = range_sd / 2, dropout
    total = 0.0
    for m, o in zip((r / 2 for r in lidar(state)), observation):
        if o >= 1:
            total += math.log(p + (1 - p) * math.exp(log_phi((m - 1) / s)))
        elif o <= 0:
            total += math.log(1 - p) + log_phi(-m / s)
        else:
            total += math.log(1 - p) - 0.5 * ((o - m) / s) ** 2 - math.log(s * math.sqrt(2 * math.pi))
    return total


def _states(problem, n, generator, hidden):
    """n states of b_0, n anywhere in the room (any heading and velocity, some inside
    obstacles) and n within 1 m of an asset (in the room), with b_0's static dimensions: ``[3n, 12 or 16]``."""
    import torch

    from voila.envs.target_finding import sample_start

    base = sample_start(problem.task, 3 * n, generator, hidden_box_sizes=hidden).double()
    u = torch.rand(2 * n, 5, generator=generator, dtype=torch.float64)
    theta = 2 * math.pi * u[:, 2]
    anywhere = torch.stack([-2.25 + 4.5 * u[:n, 0], -1.6 + 3.2 * u[:n, 1]], 1)
    near_asset = base[2 * n:, 6:8] + 2 * (u[n:, :2] - 0.5)
    near_asset = near_asset.clamp(min=torch.tensor([-2.4, -1.75], dtype=torch.float64),
                                  max=torch.tensor([2.4, 1.75], dtype=torch.float64))  # inside the room
    moving = base[n:].clone()
    moving[:, :2] = torch.cat([anywhere, near_asset])
    moving[:, 2], moving[:, 3] = torch.cos(theta), torch.sin(theta)
    moving[:, 4], moving[:, 5] = 0.3 * u[:, 3], 1.0 * (u[:, 4] - 0.5)
    return torch.cat([base[:n], moving])


def check_parity(problem, seed: int = 0, n: int = 100) -> None:
    """The conformance suite's check: the batched true model and task against this scalar
    reference, in the training world and the reality world, on b_0, states anywhere in the room
    and states near the asset, with every action: next states from the same noise draws (also
    through sample_next_states), rewards and termination, noise-free lidar ranges and the
    log-likelihood of sampled observations, all equal up to float rounding."""
    import torch

    from voila.envs.target_finding import lidar_ranges, tracking_noise, transition

    worlds = [(problem.true_model, {"gain": 1.0, "latency_steps": 0, "range_sd": 0.02, "dropout": 0.02}),
              (problem.spec.world("reality"), REALITY)]
    for world, options in worlds:
        g = torch.Generator().manual_seed(seed)
        states = _states(problem, n, g, hidden=world.state_dim == 16)
        rows = states.repeat_interleave(6, 0)
        actions = torch.arange(6).repeat(states.shape[0])
        noise = tracking_noise(rows.shape[0], g, torch.float64, rows.device)
        nxt = transition(rows, actions, noise, options["gain"], options["latency_steps"])
        rewards, terminal = problem.task.reward(rows, actions, nxt), problem.task.is_terminal(nxt)
        outcomes = []
        for i, (state, a, draws) in enumerate(zip(rows.tolist(), actions.tolist(), noise.tolist())):
            expected = step(state, a, draws, options["gain"], options["latency_steps"])
            assert all(math.isclose(e, b, rel_tol=1e-9, abs_tol=1e-9) for e, b in zip(expected, nxt[i].tolist())), \
                (i, state, a, expected, nxt[i].tolist())
            r, done = reward(expected)
            assert (r, done) == (float(rewards[i]), bool(terminal[i])), (i, state, a)
            outcomes.append(r)
        assert {100.0, -500.0, -1.0} <= set(outcomes)  # the sample exercises every outcome
        # sample_next_states is transition() with tracking_noise()'s draws from its generator
        wrapped = world.sample_next_states(rows, actions, generator=torch.Generator().manual_seed(seed + 1))
        draws = tracking_noise(rows.shape[0], torch.Generator().manual_seed(seed + 1), torch.float64, rows.device)
        assert torch.equal(wrapped, transition(rows, actions, draws, options["gain"], options["latency_steps"]))
        ranges = lidar_ranges(states)
        for i, state in enumerate(states.tolist()):
            assert all(math.isclose(e, b, rel_tol=1e-9, abs_tol=1e-9) for e, b in zip(lidar(state), ranges[i].tolist()))
        obs = world.sample_observations(states, torch.zeros(states.shape[0], dtype=torch.long), generator=g)
        shuffled = states[torch.randperm(states.shape[0], generator=g)]  # far tails: other states' readings
        for test_states in (states, shuffled):
            log_lik = world.log_likelihood(test_states, torch.zeros(states.shape[0], dtype=torch.long), obs)
            for state, o, got in zip(test_states.tolist(), obs.double().tolist(), log_lik.tolist()):
                expected = log_likelihood(state, o, options["range_sd"], options["dropout"])
                assert math.isclose(expected, got, rel_tol=1e-9, abs_tol=1e-6), (state, expected, got)
