import math

import numpy as np
import pytest
import torch

import voila
from voila.envs import target_finding as tf
from voila.envs.target_finding import (
    ASSET_LOCATIONS,
    BOX_CENTRES,
    REALITY,
    TargetFindingWorld,
    lidar_log_likelihood,
    lidar_ranges,
    overlaps_obstacle,
    reaches_asset,
    sample_start,
    transition,
)

KEEP = math.exp(-0.1 / 0.3)  # velocity tracking per 0.1 s sub-step


@pytest.fixture(scope="module")
def problem():
    return voila.make("target-finding")


def state(x, y, theta, v=0.0, omega=0.0, asset=ASSET_LOCATIONS[0], box1=BOX_CENTRES[0], box2=BOX_CENTRES[1],
          sizes=None):
    """One hand-placed state ``[1, 12]`` (``[1, 16]`` with the reality world's box ``sizes``)."""
    row = [x, y, math.cos(theta), math.sin(theta), v, omega, *asset, *box1, *box2, *(sizes or ())]
    return torch.tensor([row], dtype=torch.float64)


def no_noise(n=1):
    """Tracking-error draws of a step without error (no slip, scale 1, offset 0): ``[n, 4]``."""
    return torch.zeros(n, 4, dtype=torch.float64)


def test_hand_placed_scenes_read_known_ranges(problem):
    half_bin = math.radians(5 / 6)  # the rays of bins 17 and 18 nearest to the heading
    # facing the right wall 1 m away; the bench is not in the rightmost rays' way from x = 1.45
    ranges = lidar_ranges(state(1.45, 0.0, 0.0))[0].tolist()
    assert ranges[17] == pytest.approx(1.0 / math.cos(half_bin), abs=1e-12)
    assert ranges[18] == pytest.approx(1.0 / math.cos(half_bin), abs=1e-12)
    assert ranges[0] == pytest.approx(1.8 / math.cos(half_bin), abs=1e-12)  # the bottom wall
    # from the origin, box 1 moved in front: its face at x = 1 spans y in [-0.3, 0.3]
    scene = state(0.0, 0.0, 0.0, box1=(1.225, 0.0))
    ranges = lidar_ranges(scene)[0].tolist()
    assert ranges[18] == pytest.approx(1.0 / math.cos(half_bin), abs=1e-12)
    # bin 21 (15 to 20 degrees): only its first ray (15.83 degrees) meets the box's face
    assert ranges[21] == pytest.approx(1.0 / math.cos(math.radians(15 + 5 / 6)), abs=1e-12)
    assert ranges[14] == pytest.approx(ranges[21], abs=1e-12)
    assert ranges[22] > 2.0  # past the box's corner: the right wall, beyond max range
    assert ranges[0] == pytest.approx(1.5 / math.cos(half_bin), abs=1e-12)  # the bench's top at y = -1.5
    # bin 35 (85 to 90 degrees): only its first ray (85.83 degrees) meets the pillar's bottom
    assert ranges[35] == pytest.approx(0.75 / math.cos(math.radians(90 - 85 - 5 / 6)), abs=1e-12)
    # the simulator's readings: range / 2 plus N(0, 0.01^2), clipped, or 1 where dropped
    n = 4000
    obs = problem.simulator.sample_observations(scene.repeat(n, 1), torch.zeros(n, dtype=torch.long),
                                                generator=torch.Generator().manual_seed(0))
    assert obs.dtype == torch.float32 and obs.shape == (n, 36)
    kept = obs[:, 18][obs[:, 18] < 1].double()
    assert (kept.mean() - ranges[18] / 2).abs() < 4 * 0.01 / math.sqrt(n)
    assert abs(kept.std() - 0.01) < 0.0006
    assert (obs[:, 22] == 1).all()  # beyond max range: clipped to 1


def test_the_asset_is_seen_but_is_no_obstacle():
    scene = state(0.0, 0.0, 0.0, asset=(1.15, 0.0))  # its face at x = 1, y in [-0.1, 0.1]
    ranges = lidar_ranges(scene)[0].tolist()
    assert ranges[17] == pytest.approx(1.0 / math.cos(math.radians(5 / 6)), abs=1e-12)
    assert ranges[16] > 1.5  # rays at 5.8 degrees and more pass it
    on_asset = state(1.15, 0.0, 0.0, asset=(1.15, 0.0))
    x, y = on_asset[:, 0], on_asset[:, 1]
    assert not overlaps_obstacle(x, y, on_asset) and reaches_asset(x, y, on_asset)


def test_the_asset_reached_in_the_sub_step_of_a_collision_counts(problem):
    # heading down the left wall at 0.25 m/s, mostly -y: one 0.1 s sub-step takes the centre past
    # x = -2.2 (the disc overlaps the wall) and within 0.45 m of asset 2 at (-1.80, -1.15)
    start = state(-2.1995, -0.94, math.atan2(-1.0, -0.1), v=0.25, asset=ASSET_LOCATIONS[1])
    task = problem.task
    assert not task.is_terminal(start)
    nxt = transition(start, torch.tensor([0]), no_noise())
    x, y = nxt[:, 0], nxt[:, 1]
    assert overlaps_obstacle(x, y, nxt) and reaches_asset(x, y, nxt)
    assert float(x) == pytest.approx(-2.1995 + 0.025 * math.cos(math.atan2(-1.0, -0.1)), abs=1e-12)  # stopped
    assert task.reward(start, torch.tensor([0]), nxt).item() == 100.0
    assert task.is_terminal(nxt).item() and task.is_success(nxt).item()
    assert task.heuristic_value(nxt).item() == 0.0
    # the same move with the asset behind box 1: a collision, the robot stays at that pose
    start = state(-2.1995, -0.94, math.atan2(-1.0, -0.1), v=0.25)
    nxt = transition(start, torch.tensor([0]), no_noise())
    assert -2.2 - 0.025 < float(nxt[0, 0]) < -2.2
    assert task.reward(start, torch.tensor([0]), nxt).item() == -500.0
    assert task.is_terminal(nxt).item() and not task.is_success(nxt).item()
    torch.testing.assert_close(transition(nxt, torch.tensor([0]), no_noise()), nxt, rtol=0, atol=1e-15)  # it stays


def test_a_free_step_follows_first_order_tracking(problem):
    nxt = transition(state(1.5, 0.0, math.pi), torch.tensor([0]), no_noise())
    expected_v = 0.25 * (1 - KEEP**20)
    expected_dx = -sum(0.25 * (1 - KEEP**i) * 0.1 for i in range(1, 21))
    assert float(nxt[0, 4]) == pytest.approx(expected_v, abs=1e-12)
    assert float(nxt[0, 0]) == pytest.approx(1.5 + expected_dx, abs=1e-12)
    assert problem.task.reward(state(1.5, 0.0, math.pi), torch.tensor([0]), nxt).item() == -1.0


def test_slips_happen_in_a_tenth_of_the_actions(problem):
    n = 20000
    start = state(1.5, 0.0, math.pi).repeat(n, 1)
    g = torch.Generator().manual_seed(0)
    forward = problem.simulator.sample_next_states(start, torch.zeros(n, dtype=torch.long), generator=g)
    scale = forward[:, 4] / (0.25 * (1 - KEEP**20))  # v_t / v_a
    assert scale.min() >= 0.5 - 1e-9
    # below 0.8: a slip's U(0.5, 0.9) three times in four, N(1, 0.08^2) with probability Phi(-2.5)
    phi = 0.5 * math.erfc(2.5 / math.sqrt(2))
    expected = 0.1 * 0.75 + 0.9 * phi
    assert abs(float((scale < 0.8).double().mean()) - expected) < 4 * math.sqrt(expected * (1 - expected) / n)
    left = problem.simulator.sample_next_states(start, torch.full((n,), 2), generator=g)
    offset = left[:, 5] / (1 - KEEP**20) - 0.4  # omega_t - omega_a
    # |offset| > 0.3: 3.75 sd of a tracked action's error, 1.5 of a slip's
    tail = lambda sd: math.erfc(0.3 / sd / math.sqrt(2))  # noqa: E731
    expected = 0.1 * tail(0.2) + 0.9 * tail(0.08)
    assert abs(float((offset.abs() > 0.3).double().mean()) - expected) < 4 * math.sqrt(expected * (1 - expected) / n)


def test_the_reality_world_differs_exactly_as_the_spec_says(problem):
    spec = problem.spec
    assert dict(spec.world_variants["reality"]) == REALITY == {
        "gain": 0.85, "latency_s": 0.2, "range_sd": 0.04, "dropout": 0.05, "hidden_box_sizes": True}
    train, reality = spec.world("default"), spec.world("reality")
    assert (train.gain, train.latency_steps, train.range_sd, train.dropout, train.state_dim) == (1.0, 0, 0.02, 0.02, 12)
    assert (reality.gain, reality.latency_steps, reality.range_sd, reality.dropout, reality.state_dim) == (
        0.85, 2, 0.04, 0.05, 16)
    # the agent's "true" model is always the training simulator; the robot lives in reality
    for split, asset in (("reality-1", ASSET_LOCATIONS[0]), ("reality-2", ASSET_LOCATIONS[1])):
        run = voila.make("target-finding", split=split)
        assert run.true_model.state_dim == 12 and run.true_model.gain == 1.0 and run.simulator.gain == 0.85
        assert spec.splits[split].episodes == 5
        assert run.initial_belief(10, generator=torch.Generator().manual_seed(0)).particles.shape == (10, 12)
        starts = run.sample_start_states(4000, generator=torch.Generator().manual_seed(1))
        assert starts.shape == (4000, 16)
        assert torch.allclose(starts[:, 6:8], torch.tensor(asset))
        sizes = starts[:, 12:]
        assert sizes.min() >= 0.4 and sizes.max() <= 0.6 and (sizes.mean(0) - 0.5).abs().max() < 0.005
        assert ((sizes > 0.55).double().mean(0) - 0.25).abs().max() < 0.03  # uniform, per side
    # with nominal box sizes and no gain or latency, the reality world moves as the training one
    g = torch.Generator().manual_seed(2)
    states = problem.task.sample_initial_states(500, generator=g).double()
    nominal = torch.cat([states, torch.tensor([[0.45, 0.6, 0.45, 0.6]], dtype=torch.float64).expand(500, 4)], 1)
    actions, noise = torch.randint(6, (500,), generator=g), tf.tracking_noise(500, g, torch.float64, "cpu")
    assert torch.equal(transition(nominal, actions, noise)[:, :12], transition(states, actions, noise))
    assert torch.equal(lidar_ranges(nominal), lidar_ranges(states))
    # gain and latency: forward from rest, no tracking error: still for 0.2 s, then 0.85 of the command
    rest = state(1.5, 0.0, math.pi, sizes=(0.45, 0.6, 0.45, 0.6))
    moved = transition(rest, torch.tensor([0]), no_noise(), reality.gain, reality.latency_steps)
    assert float(moved[0, 4]) == pytest.approx(0.85 * 0.25 * (1 - KEEP**18), abs=1e-12)
    expected_dx = -sum(0.85 * 0.25 * (1 - KEEP**i) * 0.1 for i in range(1, 19))
    assert float(moved[0, 0]) == pytest.approx(1.5 + expected_dx, abs=1e-12)
    # latency: a turn after moving forward keeps the forward command for 0.2 s
    going = state(1.5, 0.0, math.pi, v=0.25, sizes=(0.45, 0.6, 0.45, 0.6))
    turned = transition(going, torch.tensor([2]), no_noise(), 1.0, reality.latency_steps)
    straight = transition(going[:, :12], torch.tensor([2]), no_noise())
    assert float(turned[0, 0]) < float(straight[0, 0]) - 0.04  # 0.05 m farther along -x
    # box sizes: the hidden sides change what the lidar sees and what collides
    small, large = (state(0.0, 0.0, 0.0, box1=(1.225, 0.0), sizes=(s, s, 0.45, 0.6)) for s in (0.4, 0.6))
    nearer = 0.1 / math.cos(math.radians(5 / 6))  # the 0.6 m box's face is 0.1 m nearer than the 0.4 m one's
    assert float(lidar_ranges(small)[0, 18]) == pytest.approx(float(lidar_ranges(large)[0, 18]) + nearer)
    touching = state(0.7, 0.0, 0.0, box1=(1.225, 0.0))  # 0.05 m from the nominal box's face
    assert not problem.task.is_terminal(touching).item()
    wider = torch.cat([touching, torch.tensor([[0.6, 0.6, 0.45, 0.6]], dtype=torch.float64)], 1)  # face at 0.925
    assert problem.task.is_terminal(wider).item() and problem.task.reward(wider, torch.tensor([0]), wider) == -500
    # lidar noise and dropout, on bins whose range is well below 2 m
    n = 4000
    scene = state(0.0, 0.0, 0.0, box1=(1.225, 0.0))
    for world in (train, reality):
        states = torch.cat([scene, torch.tensor([[0.45, 0.6, 0.45, 0.6]], dtype=torch.float64)], 1) \
            if world.state_dim == 16 else scene
        obs = world.sample_observations(states.repeat(n, 1), torch.zeros(n, dtype=torch.long),
                                        generator=torch.Generator().manual_seed(3))[:, 15:21].double()
        dropped = (obs == 1).double().mean()
        assert abs(dropped - world.dropout) < 4 * math.sqrt(world.dropout / (n * 6))
        noise = (2 * obs - lidar_ranges(states)[:, 15:21])[obs < 1]
        assert abs(noise.std() - world.range_sd) < 0.03 * world.range_sd


def test_log_likelihood_is_a_density_with_the_point_masses_at_0_and_1():
    grid = torch.linspace(0, 1, 200001, dtype=torch.float64)[1:-1]
    for range_sd, dropout in ((0.02, 0.02), (0.04, 0.05)):
        for m in (0.004, 0.5, 0.996, 1.7):  # near the clip at 0, inside, near the clip at 1, beyond max range
            means = torch.full((1, grid.numel()), m, dtype=torch.float64)
            density = lidar_log_likelihood(means, grid[None], range_sd, dropout).exp()
            ends = lidar_log_likelihood(torch.full((1, 2), m, dtype=torch.float64),
                                        torch.tensor([[0.0, 1.0]], dtype=torch.float64), range_sd, dropout).exp()
            total = float(density.sum() * (grid[1] - grid[0]) + ends.sum())
            assert total == pytest.approx(1.0, abs=1e-4), (m, range_sd)
    # a dropped-out bin is worth at least log(dropout); a reading of 0 stays finite far away
    far = lidar_log_likelihood(torch.tensor([[0.2, 3.0]]), torch.tensor([[1.0, 0.0]]), 0.02, 0.02)
    assert far[0, 0] >= math.log(0.02) - 1e-6 and torch.isfinite(far).all()
    outside = lidar_log_likelihood(torch.tensor([[0.5, 0.5]]), torch.tensor([[1.01, -0.01]]), 0.02, 0.02)
    assert torch.isinf(outside).all()


def test_log_likelihood_is_finite_on_every_simulated_reading(problem):
    g = torch.Generator().manual_seed(4)
    states = problem.task.sample_initial_states(300, generator=g).double()
    actions = torch.randint(6, (300,), generator=g)
    nxt = problem.simulator.sample_next_states(states, actions, generator=g)
    obs = problem.simulator.sample_observations(nxt, actions, generator=g)
    assert (obs == 1).any() and ((obs > 0) & (obs < 1)).any()
    others = nxt[torch.randperm(300, generator=g)]
    for dtype in (torch.float32, torch.float64):  # the filter's particles may be either
        for candidates in (nxt, others):
            log_lik = problem.simulator.log_likelihood(candidates.to(dtype), actions, obs.to(dtype))
            assert log_lik.dtype == dtype and torch.isfinite(log_lik).all()
    assert (problem.simulator.log_likelihood(nxt, actions, obs) > problem.simulator.log_likelihood(others, actions, obs)
            ).double().mean() > 0.95


def test_initial_belief_and_split_starts(problem):
    s = problem.task.sample_initial_states(20000, generator=torch.Generator().manual_seed(0))
    assert s.shape == (20000, 12) and s.dtype == torch.float32
    assert s[:, 0].min() >= 0.7 and s[:, 0].max() <= 2.2 and s[:, 1].min() >= -0.5 and s[:, 1].max() <= 0.5
    theta = torch.atan2(s[:, 3], s[:, 2]).double().remainder(2 * math.pi)
    assert (theta - math.pi).abs().max() <= math.pi / 8 + 1e-6 and abs(float(theta.mean()) - math.pi) < 0.01
    assert torch.allclose(s[:, 2] ** 2 + s[:, 3] ** 2, torch.ones(20000))
    assert (s[:, 4:6] == 0).all()
    behind_1 = (s[:, 6:8] == torch.tensor(ASSET_LOCATIONS[0])).all(1)
    behind_2 = (s[:, 6:8] == torch.tensor(ASSET_LOCATIONS[1])).all(1)
    assert (behind_1 | behind_2).all() and abs(float(behind_1.double().mean()) - 0.5) < 0.015
    for j, (centre, shift) in enumerate(((-0.7, 0.5), (0.85, 0.25), (-0.85, 0.5), (-1.05, 0.25))):
        column = s[:, 8 + j].double()
        assert (column - centre).abs().max() <= shift + 1e-6 and abs(float(column.mean()) - centre) < 0.01
    assert not problem.task.is_terminal(s).any()  # no start overlaps an obstacle
    assert problem.spec.eval_splits == ("default", "reality-1", "reality-2") and problem.spec.data_split == "default"
    assert problem.spec.state_kinds == ("continuous",) * 6 + ("static",) * 2 + ("parameter",) * 4


def test_heuristic_is_optimistic_against_a_straight_drive(problem):
    task = problem.task
    start = state(-1.65, -0.9, math.pi / 2)  # below asset 1, facing it, nothing in between
    s, ret, discount = start, 0.0, 1.0
    for _ in range(10):
        nxt = transition(s, torch.tensor([0]), no_noise())
        ret += discount * task.reward(s, torch.tensor([0]), nxt).item()
        discount *= task.discount
        s = nxt
        if task.is_terminal(s).item():
            break
    assert task.is_success(s).item()
    assert task.heuristic_value(start).item() >= ret - 1e-9
    # n = distance in actions of 0.62 m, not rounded up: 0.45 + 2.5 * 0.62 m away, 2.5 actions;
    # within one action of reaching, the goal reward itself
    def value_at(distance):
        return task.heuristic_value(state(-1.65, 0.92 - distance, math.pi / 2)).item()

    assert value_at(0.45 + 2.5 * tf.HEURISTIC_STEP) == pytest.approx(-(1 - 0.99**1.5) / 0.01 + 0.99**1.5 * 100)
    assert value_at(0.45 + 0.5 * tf.HEURISTIC_STEP) == pytest.approx(100.0)
    # every move towards the asset beyond one action is worth something (no plateaus to turn on)
    values = [value_at(0.45 + tf.HEURISTIC_STEP + d) for d in (0.0, 0.05, 0.1, 0.3, 0.62, 0.65)]
    assert all(a > b for a, b in zip(values, values[1:])), values


def test_reality_split_runs_in_the_gymnasium_env():
    import gymnasium as gym

    env = gym.make("voila/TargetFinding-v0", split="reality-2")
    obs, info = env.reset(seed=0)
    assert obs.shape == (36,) and obs.dtype == np.float32 and info["state"].shape == (16,)
    assert tuple(info["state"][6:8]) == pytest.approx(ASSET_LOCATIONS[1])
    obs, reward, terminated, truncated, info = env.step(2)
    assert reward in (-1.0, -500.0, 100.0) and info["state"].shape == (16,)


def test_a_planner_may_test_collisions_with_a_margin_the_world_does_not(problem):
    from voila.experiments.evaluate import EvaluationConfig, planning_task

    # box 1 moved left, its right face at x = -0.975: 2 cm from it is free for the world and a
    # collision with a 3 cm margin, 4 cm from it free for both
    box1 = (-1.2, BOX_CENTRES[0][1])
    near = state(-0.975 + tf.ROBOT_RADIUS + 0.02, 0.85, math.pi, box1=box1)
    a = torch.tensor([1])
    assert planning_task(problem, EvaluationConfig(model="some/learned/model")) is problem.task  # no option: the task's own
    wider = planning_task(problem, EvaluationConfig(planning_task_options=(("collision_margin", 0.03),)))
    assert wider.collision_margin == 0.03 and problem.task.collision_margin == 0.0
    assert not problem.task.is_terminal(near) and problem.task.reward(near, a, near).item() == -1.0
    assert wider.is_terminal(near) and wider.reward(near, a, near).item() == -500.0
    assert not wider.is_terminal(state(-0.975 + tf.ROBOT_RADIUS + 0.04, 0.85, math.pi, box1=box1))
    on_asset = state(*ASSET_LOCATIONS[0], 0.0, box1=box1)  # box 1 moved onto the asset: reaching counts first
    assert overlaps_obstacle(on_asset[:, 0], on_asset[:, 1], on_asset, 0.03)
    assert wider.is_success(on_asset) and wider.reward(near, a, on_asset).item() == 100.0
    with pytest.raises(ValueError, match="no field colision_margin; its fields: .*collision_margin"):
        problem.task_with({"colision_margin": 0.03})
    with pytest.raises(TypeError, match="collision_margin must be float, got 'wide'"):
        problem.task_with({"collision_margin": "wide"})
    with pytest.raises(ValueError, match=r"collision_margin must be in \[0, 0.25\)"):
        problem.task_with({"collision_margin": -0.01})


def test_bad_input_errors(problem):
    wm, task = problem.simulator, problem.task
    good, actions = problem.sample_start_states(3, generator=torch.Generator().manual_seed(0)), torch.zeros(3).long()
    with pytest.raises(ValueError, match=r"shape \[B, 12\]"):
        wm.sample_next_states(torch.zeros(3, 13), actions)
    with pytest.raises(ValueError, match="hidden_box_sizes=True"):
        problem.spec.world("reality").sample_next_states(good, actions)
    with pytest.raises(ValueError, match=r"id 6, outside the valid range 0..5"):
        wm.sample_next_states(good, torch.tensor([0, 6, 1]))
    with pytest.raises(TypeError, match="integer"):
        wm.sample_observations(good, torch.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        task.reward(good, actions, good.masked_fill(torch.eye(3, 12, dtype=torch.bool), math.nan))
    with pytest.raises(ValueError, match=r"shape \[3, 36\]"):
        wm.log_likelihood(good, actions, torch.zeros(3, 35))
    with pytest.raises(ValueError, match="asset must be 1"):
        sample_start(task, 3, asset=0)
    with pytest.raises(ValueError, match="multiple of the 0.1 s sub-step"):
        TargetFindingWorld(latency_s=0.15)
    with pytest.raises(ValueError, match="dropout must lie in"):
        TargetFindingWorld(dropout=0.0)
    with pytest.raises(KeyError, match="splits: default, reality, reality-1, reality-2"):
        voila.make("target-finding", split="physical")


class StandingStill(voila.WorldModel):
    """TargetFinding's true lidar model with a robot that does not move (s' = s)."""

    def __init__(self, model):
        self.model, self.state_dim, self.obs_shape, self.num_actions = model, model.state_dim, model.obs_shape, model.num_actions

    def sample_next_states(self, states, actions, generator=None):
        return states.clone()

    def sample_observations(self, next_states, actions, generator=None):
        return self.model.sample_observations(next_states, actions, generator=generator)

    def log_likelihood(self, next_states, actions, observations):
        return self.model.log_likelihood(next_states, actions, observations)


@pytest.mark.parametrize("static_floor", [0.002, 0.0])
def test_a_static_floor_finds_the_asset_every_particle_had_lost(problem, static_floor):
    """The robot stands behind box 1 facing the asset; every particle of its belief holds the asset
    behind box 2. With the problem's filter settings and a static floor of 0.002 (10 of 5,000
    particles propose an asset location of b_0 after each resampling, kept where the scan supports
    it better) five scans put most of the weight on the right location; without the floor no scan
    can."""
    config = voila.FilterConfig(**{**problem.spec.filter_options, "static_floor": static_floor})
    g = torch.Generator().manual_seed(0)
    truth = state(-1.65, 0.2, math.pi / 2).float()  # the asset (behind box 1) 0.6 m ahead
    b0 = problem.initial_belief(5000, generator=g)
    particles = truth.repeat(5000, 1)
    particles[:, :2] += 0.02 * torch.randn(5000, 2, generator=g)
    particles[:, 6:8] = torch.tensor(ASSET_LOCATIONS[1])  # every particle: behind box 2
    belief = voila.ParticleBelief(particles, state_kinds=problem.state_kinds, prior=b0.prior)
    world = StandingStill(problem.true_model)
    for _ in range(5):
        o = world.sample_observations(truth, torch.zeros(1, dtype=torch.long), generator=g)[0]
        belief = belief.update(world, 0, o, config, generator=g)
    behind_box_1 = belief.particles[:, 7] > 0
    on_truth = float(belief.weights[behind_box_1].sum())
    assert on_truth > 0.9 if static_floor > 0 else on_truth == 0.0
