"""LeggedNavigation: hand-placed scenes with known answers, the noise and likelihood models, bad input.

(The conformance suite, tests/test_problems.py, runs the scalar reference's parity check.)
"""

import dataclasses
import math

import pytest
import torch

import voila
from voila.envs import legged_navigation as ln
from voila.learning.data import collect_problem
from voila.pomdp import unchecked
from voila.problems import Problem, Split
from voila.problems import spec as problem_spec

F64 = torch.float64


@pytest.fixture(scope="module")
def problem():
    return voila.make("legged-navigation", split="config1")


def state(x, y, theta=0.0, v=0.0, omega=0.0, config=1):
    return [x, y, math.cos(theta), math.sin(theta), v, omega, *ln.CONFIGURATIONS[config]]


def states(*rows):
    return torch.tensor(rows, dtype=F64)


def nominal(batch, z_drift=0.0):
    """Transition draws of an exact nominal gait (no tracking error), ``[batch, 5]``."""
    return torch.tensor([[0.0, 0.0, 0.0, 0.5, z_drift]] * batch, dtype=F64)


def darkening(distance):
    return ln.DARKENING_FLOOR + (1 - ln.DARKENING_FLOOR) * math.exp(-distance / ln.DARKENING_LENGTH_M)


def column_angle(j):
    return math.atan((16 - (j + 0.5)) / 16)


def travelled(k, v_cmd=1.0):
    """Distance after k sub-steps of an exact nominal straight move from rest."""
    decay = math.exp(-0.1 / 0.3)
    return sum(0.1 * v_cmd * (1 - decay**i) for i in range(1, k + 1))


def test_a_robot_facing_a_wall_sees_its_colour_at_the_pinhole_height():
    # wall A of configuration 1 at x = -2 (solid from y = -10 to 4.5); its face at -2.15, 2 m ahead
    image = ln.observation_means(states(state(-4.15, 0.0)))[0]
    # depth 2 m: the 2 m wall spans v in [16 (0.5 - 2) / 2, 16 * 0.5 / 2] = [-12, 4] px, rows 4 .. 19
    for j in (15, 16):
        wall = torch.tensor(ln.COLOURS[ln.WALL_A], dtype=F64) * darkening(2.0 / math.cos(column_angle(j)))
        torch.testing.assert_close(image[:, 4:20, j], wall[:, None].expand(3, 16), rtol=0, atol=1e-12)
        torch.testing.assert_close(image[:, :4, j], torch.tensor(ln.COLOURS[ln.SKY], dtype=F64)[:, None].expand(3, 4))
        # floor rows: the ground point of row i lies 8 / (i - 15.5) m ahead (depth)
        for i in (20, 31):
            distance = 8 / (i - 15.5) / math.cos(column_angle(j))
            floor = torch.tensor(ln.COLOURS[ln.FLOOR], dtype=F64) * darkening(distance)
            torch.testing.assert_close(image[:, i, j], floor, rtol=0, atol=1e-12)
    # twice as far: rows whose centre is within [-6, 2] px of the horizon (10 .. 17)
    far = ln.observation_means(states(state(-6.15, 0.0)))[0]
    wall_rows = (far[0, :, 16] - far[1, :, 16] > 0.2).nonzero().flatten().tolist()
    assert wall_rows == list(range(10, 18))


def test_the_goal_floor_is_green_when_in_view_and_only_then():
    # from (4.5, -4.5) facing the goal centre (7.5, -7.5): the disc lies 2.24 .. 6.24 m ahead,
    # rows 8 / depth + 15.5 = 17.3 .. 19.1 of the middle columns
    towards, away = ln.observation_means(states(state(4.5, -4.5, -math.pi / 4), state(4.5, -4.5, 3 * math.pi / 4)))
    goal = torch.tensor(ln.COLOURS[ln.GOAL], dtype=F64)
    for i in (18, 19):
        pixel = towards[:, i, 16]
        torch.testing.assert_close(pixel / pixel.sum(), goal / goal.sum())
    for i in (16, 21, 31):  # beyond the disc (the boundary) and in front of it (floor)
        assert not torch.allclose(towards[:, i, 16] / towards[:, i, 16].sum(), goal / goal.sum())
    greenish = lambda image: (image[1] > image[0] + 0.3) & (image[1] > image[2] + 0.3)  # noqa: E731
    assert greenish(towards).sum() > 10 and greenish(away).sum() == 0


def test_a_move_into_a_wall_collides_at_the_first_overlapping_substep_and_is_carried_into_it(problem):
    # wall A's face at x = -2.15: the disc touches it once x > -2.55. Start so that sub-step 8
    # is the first to overlap; the end of the action (1.7 m on) would be past the wall's far side.
    # The collided robot moves on COLLISION_CARRY_SUBSTEPS (4) sub-steps, all inside the wall's band.
    k, carry = 8, ln.COLLISION_CARRY_SUBSTEPS
    x0 = -2.55 - (travelled(k - 1) + travelled(k)) / 2
    assert x0 + travelled(20) - 0.4 > -1.85  # an end-point check alone would miss the wall
    assert carry == 4 and x0 + travelled(k + carry) < -1.85 + 0.4  # still overlapping after the carry
    s = states(state(x0, 0.0), state(x0 - 5, 0.0))
    a = torch.zeros(2, dtype=torch.long)
    nxt = ln.transition(s, a, nominal(2))
    assert math.isclose(float(nxt[0, 0]), x0 + travelled(k + carry), abs_tol=1e-12)
    assert math.isclose(float(nxt[0, 4]), 1 - math.exp(-(k + carry) / 3), abs_tol=1e-12)  # v at that sub-step
    assert math.isclose(float(nxt[1, 0]), x0 - 5 + travelled(20), abs_tol=1e-12)
    assert problem.task.reward(s, a, nxt).tolist() == [-500.0, -1.0]
    assert problem.task.is_terminal(nxt).tolist() == [True, False]
    assert problem.task.is_success(nxt).tolist() == [False, False]
    # a terminal state is absorbing, exactly
    collided = nxt[:1].clone()
    collided[0, 2:4] *= 1.5
    assert torch.equal(ln.transition(collided, a[:1], nominal(1)), collided)


def test_a_grazing_collision_is_carried_only_while_the_robot_still_overlaps(problem):
    # moving along +x at 1 m/s, 0.395 m above the top end of wall A's lower piece (y = 4.5, the
    # wall's x in [-2.15, -1.85]): the disc overlaps it for x in (-2.2132, -1.7868). Sub-step 8
    # reaches x = -2.15 (the first overlap), the carry -2.05, -1.95, -1.85; -1.75 would be free.
    s = states(state(-2.95, 4.895, v=1.0))
    a = torch.zeros(1, dtype=torch.long)
    nxt = ln.transition(s, a, nominal(1))
    assert math.isclose(float(nxt[0, 0]), -1.85, abs_tol=1e-9)
    assert problem.task.reward(s, a, nxt).tolist() == [-500.0]
    assert ln.collided_states(nxt).tolist() == [True]


def test_the_boundary_and_the_obstacles_collide_too(problem):
    # facing the right boundary 1 m away (disc edge at 9.4), and the box at (-5, 4) from 1.5 m below
    s = states(state(9.0, 0.0), state(-5.0, 2.0, math.pi / 2))
    nxt = ln.transition(s, torch.zeros(2, dtype=torch.long), nominal(2))
    assert problem.task.reward(s, torch.zeros(2, dtype=torch.long), nxt).tolist() == [-500.0, -500.0]
    # carried on into the contact band: the boundary's centre stays in the arena (x <= 10)
    assert 9.9 < float(nxt[0, 0]) <= 10.0 and 3.4 < float(nxt[1, 1]) < 3.65


def test_entering_the_goal_stops_the_robot_there_with_the_goal_reward(problem):
    k = next(i for i in range(1, 21) if 5.0 + travelled(i) >= 5.5)  # the disc's left edge at x = 5.5
    s = states(state(5.0, -7.5))
    a = torch.zeros(1, dtype=torch.long)
    nxt = ln.transition(s, a, nominal(1))
    assert math.isclose(float(nxt[0, 0]), 5.0 + travelled(k), abs_tol=1e-12)
    assert problem.task.reward(s, a, nxt).tolist() == [500.0]
    assert problem.task.is_success(nxt).tolist() == [True]


def test_the_lateral_drift_moves_the_robot_to_its_left():
    nxt = ln.transition(states(state(-8.0, 0.0)), torch.tensor([0]), nominal(1, z_drift=1.0))
    assert math.isclose(float(nxt[0, 1]), 20 * 0.1 * 0.05, abs_tol=1e-12)  # u = 0.05 m/s for 2 s


@pytest.mark.parametrize("x, share", [(-5.0, 0.15), (0.0, 0.40), (-1.0, 0.40), (1.3, 0.15)])
def test_the_stumble_share_is_higher_on_the_rough_strip(problem, x, share):
    n = 4000
    s = states(*[state(x, 0.0, config=3)] * n)
    nxt = problem.simulator.sample_next_states(s, torch.zeros(n, dtype=torch.long),
                                               generator=torch.Generator().manual_seed(1))
    stumbled = (nxt[:, 4] < 0.75).double().mean()  # nominal v > 0.8 (4 sds), a stumble's < 0.7
    assert abs(float(stumbled) - share) < 5 * math.sqrt(share * (1 - share) / n)


def test_images_have_a_global_brightness_and_pixel_noise_of_the_spec(problem):
    s = states(*[state(-8.0, 0.0)] * 400)
    images = problem.simulator.sample_observations(s, torch.zeros(400, dtype=torch.long),
                                                   generator=torch.Generator().manual_seed(2))
    assert images.dtype == torch.uint8 and images.shape == (400, 3, 32, 32)
    means = 255 * ln.observation_means(s[:1])[0].flatten()
    y = images.reshape(400, -1).double()
    brightness = (y @ means) / (means @ means)  # least squares, per image
    assert 0.895 < float(brightness.min()) < 0.91 and 1.09 < float(brightness.max()) < 1.105
    assert abs(float(brightness.std()) - 0.2 / math.sqrt(12)) < 0.006  # U(0.9, 1.1)
    residual = y - brightness[:, None] * means
    assert abs(float(residual.std()) - math.sqrt(16 + 1 / 12)) < 0.05  # 4 levels and the rounding


def test_the_likelihood_ranks_the_true_state_above_shuffled_ones(problem):
    g = torch.Generator().manual_seed(3)
    wm = problem.simulator
    s = ln.sample_start(problem.task, 64, generator=g).double()
    a = torch.randint(6, (64,), generator=g)
    nxt = wm.sample_next_states(s, a, generator=g)
    obs = wm.sample_observations(nxt, a, generator=g)
    true = wm.log_likelihood(nxt, a, obs)
    for shift in (1, 7, 31):
        shuffled = wm.log_likelihood(nxt.roll(shift, 0), a, obs)
        assert (true > shuffled).all()
    # and above the same pose 0.3 m or 5 degrees off
    moved = nxt.clone()
    moved[:, 0] += 0.3
    turned = nxt.clone()
    heading = torch.atan2(nxt[:, 3], nxt[:, 2]) + math.radians(5)
    turned[:, 2], turned[:, 3] = torch.cos(heading), torch.sin(heading)
    assert (true > wm.log_likelihood(moved, a, obs)).all() and (true > wm.log_likelihood(turned, a, obs)).all()


def _brute_force_log_likelihood(s, o, grid=200_001):
    """log of the mean over a fine grid of b in [0.9, 1.1] of the per-pixel model of the docstring."""
    m = 255 * ln.observation_means(s[None])[0].flatten()
    y = o.flatten().double()
    b = torch.linspace(0.9, 1.1, grid, dtype=F64)
    sd, sd_e = 4.0, math.sqrt(16 + 1 / 12)
    interior = (y > 0) & (y < 255)
    mi, yi = m[interior], y[interior]
    A, C, D = (mi * mi).sum(), (mi * yi).sum(), (yi * yi).sum()
    log_p = -0.5 * (D - 2 * C * b + A * b * b) / sd_e**2 - int(interior.sum()) * math.log(sd_e * math.sqrt(2 * math.pi))
    for value, sign, edge in ((0, -1.0, 0.5), (255, 1.0, 254.5)):
        for mean in m[y == value]:
            log_p = log_p + torch.special.log_ndtr(sign * (b * mean - edge) / sd)
    return float(torch.logsumexp(log_p, 0) - math.log(grid))


def test_the_brightness_quadrature_matches_a_fine_grid_with_and_without_clipped_pixels(problem):
    g = torch.Generator().manual_seed(4)
    s = states(state(-8.0, 0.5, 0.3), state(-4.15, 0.0), state(4.5, -4.5, -math.pi / 4))
    a = torch.zeros(3, dtype=torch.long)
    obs = problem.simulator.sample_observations(s, a, generator=g)
    clipped = obs.clone()
    clipped[:, 0, :3, :] = 255  # a saturated band and a black one
    clipped[:, 2, 30:, :] = 0
    for images in (obs, clipped):
        fast = problem.simulator.log_likelihood(s, a, images)
        for i in range(3):
            assert math.isclose(float(fast[i]), _brute_force_log_likelihood(s[i], images[i]), abs_tol=1e-4)
    # a wrong state: the least-squares brightness (0.14) falls far below 0.9 and the integrand
    # falls from b = 0.9 within 1e-6; closed form: the Gaussian in b's tail mass over [0.9, 1.1]
    dark = torch.full_like(obs[:1], 20)
    m, y = 255 * ln.observation_means(s[:1]).flatten(), dark.flatten().double()
    A, sd_e = (m * m).sum(), math.sqrt(16 + 1 / 12)
    b_hat = (m * y).sum() / A
    precision = A / sd_e**2
    exact = (-0.5 * ((y - b_hat * m) ** 2).sum() / sd_e**2 - 3072 * math.log(sd_e * math.sqrt(2 * math.pi))
             + 0.5 * math.log(2 * math.pi / precision) - math.log(0.2)
             + torch.special.log_ndtr(-(0.9 - b_hat) * precision.sqrt()))
    assert math.isclose(float(problem.simulator.log_likelihood(s[:1], a[:1], dark)), float(exact), rel_tol=1e-12)


def test_the_likelihood_is_finite_and_chunked_for_many_particles(problem):
    g = torch.Generator().manual_seed(5)
    n = 2 * ln.CHUNK + 3
    particles = problem.task.sample_initial_states(n, generator=g).double()
    a = torch.zeros(n, dtype=torch.long)
    obs = problem.simulator.sample_observations(particles[:1], a[:1], generator=g).expand(n, -1, -1, -1)
    log_lik = problem.simulator.log_likelihood(particles, a, obs)
    assert log_lik.shape == (n,) and torch.isfinite(log_lik).all()
    single = torch.cat([problem.simulator.log_likelihood(particles[i:i + 1], a[:1], obs[:1]) for i in (0, n - 1)])
    torch.testing.assert_close(log_lik[[0, n - 1]], single)
    extreme = torch.stack([torch.zeros(3, 32, 32, dtype=torch.uint8), torch.full((3, 32, 32), 255, dtype=torch.uint8)])
    assert torch.isfinite(problem.simulator.log_likelihood(particles[:2], a[:2], extreme)).all()


def test_float32_states_give_float32_results_close_to_float64(problem):
    s = problem.task.sample_initial_states(16, generator=torch.Generator().manual_seed(6))
    a = torch.arange(16) % 6
    noise = ln.draw_transition_noise(16, torch.Generator().manual_seed(7), torch.float32, torch.device("cpu"))
    single, double = ln.transition(s, a, noise), ln.transition(s.double(), a, noise.double())
    assert single.dtype == torch.float32
    torch.testing.assert_close(single.double(), double, atol=1e-4, rtol=0)
    assert ln.observation_means(single).dtype == torch.float32


def test_the_initial_belief_and_the_splits_draw_the_spec_start_region(problem):
    g = torch.Generator().manual_seed(8)
    b0 = problem.task.sample_initial_states(5000, generator=g)
    assert b0.shape == (5000, 10)
    assert ((b0[:, 0] >= -9.0) & (b0[:, 0] <= -6.7)).all() and ((b0[:, 1] >= -2.625) & (b0[:, 1] <= 2.625)).all()
    assert torch.equal(b0[:, 2:6], torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(5000, 4))
    configs = torch.tensor([list(ln.CONFIGURATIONS.values()).index(tuple(row)) for row in b0[:, 6:].tolist()])
    assert (torch.bincount(configs, minlength=5).double() / 5000 - 0.2).abs().max() < 0.025
    assert not ln.collided_states(b0.double()).any()
    for split, allowed in (("train", {(-2.0, 6.0, 3.0, -6.0), (-2.0, -6.0, 3.0, 6.0)}),
                           ("config5", {(-2.0, -5.0, 3.5, 7.0)})):
        starts = voila.make("legged-navigation", split=split).sample_start_states(200, generator=g)
        assert {tuple(row) for row in starts[:, 6:].tolist()} == allowed


def test_the_free_region_spreads_the_robot_uniformly_over_the_arena_where_it_fits(problem):
    g = torch.Generator().manual_seed(3)
    n = 40000
    s = ln.sample_start(problem.task, n, generator=g, configs=(1,), region="free").double()
    assert s.shape == (n, 10) and not ln.collided_states(s).any()
    assert (s[:, 4:6] == 0).all() and torch.equal(s[:, 6:], torch.tensor([[-2.0, 6.0, 3.0, -6.0]]).double().expand(n, 4))
    # the share in each of 16 cells of the arena is the cell's free area over the whole free area
    # (a 0.05 m lattice of configuration-1 positions, collision-tested)
    grid = torch.arange(-9.975, 10.0, 0.05, dtype=F64)
    gx, gy = torch.meshgrid(grid, grid, indexing="ij")
    lattice = states(state(0.0, 0.0)).expand(gx.numel(), 10).clone()
    lattice[:, 0], lattice[:, 1] = gx.reshape(-1), gy.reshape(-1)
    free = ~ln.collided_states(lattice)
    cell = lambda x, y: (((x + 10) // 5).clamp(0, 3) * 4 + ((y + 10) // 5).clamp(0, 3)).long()  # noqa: E731
    expected = torch.bincount(cell(lattice[free, 0], lattice[free, 1]), minlength=16).double() / free.sum()
    share = torch.bincount(cell(s[:, 0], s[:, 1]), minlength=16).double() / n
    assert (share - expected).abs().max() < 4 * (0.08 / n) ** 0.5 + 0.003  # 4 binomial sds, the lattice's edge error
    theta = torch.atan2(s[:, 3], s[:, 2])
    assert torch.allclose(s[:, 2] ** 2 + s[:, 3] ** 2, torch.ones(n, dtype=F64))
    octant = torch.bincount(((theta + math.pi) / (math.pi / 4)).long().clamp(max=7), minlength=8).double() / n
    assert (octant - 0.125).abs().max() < 4 * (0.11 / n) ** 0.5
    assert ln.sample_start(problem.task, 0, region="free").shape == (0, 10)


def test_the_training_data_crosses_both_walls_and_reaches_the_goal():
    data = collect_problem(voila.make("legged-navigation", split="train"), 5000, seed=1)
    x, y = data.next_states[:, 0].double(), data.next_states[:, 1].double()
    assert (x > 3.0).double().mean() > 0.15  # past wall B (from b_0's region no row gets there)
    assert bool(ln.in_goal(x, y).any())
    walls = {tuple(row) for row in data.states[:, 6:].tolist()}
    assert walls == {(-2.0, 6.0, 3.0, -6.0), (-2.0, -6.0, 3.0, 6.0)}


def test_the_heuristic_is_the_discounted_route_bound_with_the_turn_to_it(problem):
    # past both walls the route is straight down to the goal disc's top edge (y = -5.5): at 1.25 m/s
    # and 1 rad/s, 2.45 m facing it is 1.96 s (1 action), facing +x 1.96 s + pi/2 s (2 actions), 2.6 m 2 actions
    down = -math.pi / 2
    s = states(state(7.5, -3.05, down), state(7.5, -3.05), state(7.5, -2.9, down), state(7.5, -7.5), state(9.7, 0.0))
    h = problem.task.heuristic_value(s)
    assert h.tolist() == pytest.approx([500.0, -1 + 0.99 * 500, -1 + 0.99 * 500, 0.0, 0.0], abs=1e-9)
    # the heading ignored, and the route counted in fractional actions
    turnless = dataclasses.replace(problem.task, heuristic_turn_rate=math.inf, heuristic_whole_actions=False)
    fractional = -(1 - 0.99**0.04) / 0.01 + 0.99**0.04 * 500  # 2.08 s: 1.04 actions
    assert turnless.heuristic_value(s[:3]).tolist() == pytest.approx([500.0, 500.0, fractional], rel=1e-6)


def test_the_route_is_the_shortest_path_the_robot_fits_along_with_a_margin():
    margin = ln.ROBOT_RADIUS + ln.ROUTE_CLEARANCE
    straight = math.hypot(1.5, 7.5) - 2.0  # (9, 0), past both walls, in sight of the goal disc
    # configuration 3 (gaps centred at y = 0), from (-8, 0): through A's gap, then round the lower
    # corner of B's gap at the margin (a polyline through the corner's points at 0 and 45 degrees)
    corner = (3.15 + margin * math.sqrt(0.5), -1.5 + margin * math.sqrt(0.5))
    through_gaps = (math.hypot(10.85, 1.5 - margin) + 0.3 + math.hypot(corner[0] - 3.15, corner[1] + 1.5 - margin)
                    + math.hypot(7.5 - corner[0], -7.5 - corner[1]) - 2.0)
    # configuration 1, from (5.5, 4.0) above the box at (5.5, 2.5): down its right side at best
    box_side = math.hypot(0.5 + margin, 1.5) + math.hypot(1.5 - margin, 10.0) - 2.0
    s = states(state(9.0, 0.0), state(-8.0, 0.0, config=3), state(5.5, 4.0))
    length, bearing = ln.route_length(s, with_bearing=True)
    assert straight <= float(length[0]) <= 1.03 * straight + 0.1  # the grid's moves: at most 2.7% longer
    assert through_gaps - 0.05 <= float(length[1]) <= 1.03 * through_gaps + 0.1
    assert float(length[2]) >= box_side > math.hypot(2.0, 11.5) - 2.0
    assert float(bearing[0]) == pytest.approx(math.atan2(-7.5, -1.5), abs=0.1)  # towards the goal's centre
    # configuration 4: between the box at (-5, 4) and wall A the robot has 0.28 m to spare a side,
    # less than the margin, so from below the box the route leaves to the left, round the box
    length, bearing = ln.route_length(states(state(-5.0, 2.6, config=4)), with_bearing=True)
    assert math.pi / 2 < float(bearing[0]) <= math.pi
    assert float(ln.route_length(states(state(-5.0, 2.6, config=1)))[0]) < float(length[0]) - 0.5
    # configuration 1, 0.65 m from wall B's face above its gap (inside the margin): valued from the
    # free floor beside it, not through the wall from the floor beyond it (2.8 m from the goal disc)
    near, free = ln.route_length(states(state(2.2, -2.3), state(2.0, -2.3)))
    assert float(near) >= float(free) > 6.0


def test_bad_input_is_refused_with_what_to_fix(problem):
    with pytest.raises(ValueError, match="unknown LeggedNavigation configuration 6; configurations: 1, 2, 3, 4, 5"):
        ln.sample_start(problem.task, 4, configs=(1, 6))
    with pytest.raises(ValueError, match="at least one configuration"):
        ln.sample_start(problem.task, 4, configs=())
    with pytest.raises(ValueError, match="unknown start region 'anywhere'; regions: start, free"):
        ln.sample_start(problem.task, 4, region="anywhere")
    spec = problem_spec("legged-navigation")
    spec = dataclasses.replace(spec, splits={**spec.splits, "config9": Split("none", start_options={"configs": (9,)})})
    bad = Problem(spec=spec, task=problem.task, simulator=problem.simulator,
                                 true_model=problem.true_model, split="config9")
    with pytest.raises(ValueError, match="configuration 9"):
        bad.sample_start_states(3)
    s = problem.task.sample_initial_states(2).double()
    a = torch.zeros(2, dtype=torch.long)
    with pytest.raises(ValueError, match=r"shape \[2, 3, 32, 32\]"):
        problem.simulator.log_likelihood(s, a, torch.zeros(2, 32, 32, 3, dtype=torch.uint8))
    with pytest.raises(TypeError, match="must be uint8 images"):
        problem.simulator.log_likelihood(s, a, torch.zeros(2, 3, 32, 32))
    with pytest.raises(ValueError, match=r"shape \[B, 10\]"):
        problem.simulator.sample_next_states(s[:, :6], a)
    with pytest.raises(ValueError, match=r"shape \[B, 10\]"):
        problem.task.heuristic_value(s[:, :9])
    lost = s.clone()
    lost[1, 0] = math.nan
    with pytest.raises(ValueError, match="NaN or infinite"):
        problem.task.heuristic_value(lost)
    with unchecked():  # the planner's hot path: a NaN position gives a NaN value, not an index error
        h = problem.task.heuristic_value(lost)
    assert bool(torch.isfinite(h[0])) and bool(torch.isnan(h[1]))


def test_an_empty_batch_gives_empty_results(problem):
    s, a = torch.zeros(0, 10, dtype=F64), torch.zeros(0, dtype=torch.long)
    wm, task = problem.simulator, problem.task
    assert wm.sample_next_states(s, a).shape == (0, 10)
    assert wm.sample_observations(s, a).shape == (0, 3, 32, 32)
    assert wm.log_likelihood(s, a, torch.zeros(0, 3, 32, 32, dtype=torch.uint8)).shape == (0,)
    assert task.reward(s, a, s).shape == task.heuristic_value(s).shape == task.is_terminal(s).shape == (0,)


def test_stumble_shares_read_the_spec_s_mixture_from_the_simulator(problem):
    g = torch.Generator().manual_seed(0)
    n = 20000
    s = problem.sample_start_states(n, generator=g)
    s[: n // 2, 0] = 0.0  # on the rough strip, in the gap-free middle of the arena
    a = torch.randint(ln.NUM_ACTIONS, (n,), generator=g)
    shares = ln.stumble_shares(s, a, problem.simulator.sample_next_states(s, a, g))
    # stumbles (v scaled by U(0.3, 0.7)) with probability 0.40 on the strip, 0.15 off it; about 1% of nominal
    # steps also fall below 85% of the command (1 + N(0, 0.05^2) < 0.85 after tracking from rest)
    assert shares["slow steps on the rough strip"] == pytest.approx(0.40, abs=0.025)
    assert shares["slow steps off it"] == pytest.approx(0.15, abs=0.02)

