import math

import pytest
import torch

import voila
from voila import FilterConfig, ParticleBelief, systematic_resample

UP = 7  # action (0, +0.05)


@pytest.fixture(scope="module")
def problem():
    return voila.make("floor-positioning")


def _walk_up(problem, true_state, steps, seed, n=4000, lam=1.0):
    """Walk the true robot up `steps` times, filtering with the true model; returns the belief."""
    g = torch.Generator().manual_seed(seed)
    belief = problem.initial_belief(n, generator=g)
    state = torch.tensor([true_state], dtype=torch.float64)
    for _ in range(steps):
        a = torch.tensor([UP])
        state = problem.true_model.sample_next_states(state, a)
        obs = problem.true_model.sample_observations(state, a, generator=g)[0].float()
        belief = belief.update(problem.true_model, UP, obs, FilterConfig(lam=lam), generator=g)
    return belief, state


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("start", [(1.0, 0.25), (0.9, 0.3), (1.1, 0.75), (0.85, 0.7)])
def test_filter_finds_the_floor_after_the_short_wall_band(problem, start, seed):
    belief, state = _walk_up(problem, start, steps=5, seed=seed)
    true_lower = bool(state[0, 1] <= 0.5)
    assert 0.4 < state[0, 1] < 0.5 or 0.9 < state[0, 1] < 1.0  # the robot is in a short-wall band
    lower = belief.particles[:, 1] <= 0.5
    weight_on_true_floor = float(belief.weights[lower == true_lower].sum())
    assert weight_on_true_floor >= 0.99
    assert not belief.info["recovered"]
    # and the particles sit near the true state
    assert torch.linalg.norm(belief.mean() - state[0].float()) < 0.05


def test_before_the_band_the_floor_stays_uncertain(problem):
    belief, _ = _walk_up(problem, (1.0, 0.2), steps=1, seed=0)
    p_lower = float(belief.weights[belief.particles[:, 1] <= 0.5].sum())
    assert 0.3 < p_lower < 0.7  # readings in the middle of a floor look the same on both floors


def test_impossible_observation_triggers_recovery_not_nan(problem):
    belief = problem.initial_belief(1000, generator=torch.Generator().manual_seed(0))
    impossible = torch.full((4,), float("inf"))
    new = belief.update(problem.true_model, UP, impossible)
    assert new.info["recovered"]
    assert torch.isfinite(new.log_weights).all() and torch.isfinite(new.particles).all()
    torch.testing.assert_close(new.weights.sum(), torch.tensor(1.0))
    # the predicted particles are kept: every one moved up by 0.05
    torch.testing.assert_close(new.particles[:, 1], belief.particles[:, 1] + 0.05)


def test_nan_likelihoods_of_some_particles_count_as_zero_weight(problem):
    class HalfNaN(type(problem.true_model)):
        def log_likelihood(self, next_states, actions, observations):
            ll = super().log_likelihood(next_states, actions, observations)
            return torch.where(next_states[:, 1] > 0.5, float("nan"), ll)

    belief = problem.initial_belief(1000, generator=torch.Generator().manual_seed(0))
    obs = torch.tensor([1.0, 0.3, 1.0, 0.2])
    new = belief.update(HalfNaN(), 4, obs, FilterConfig(resample_threshold=0.0))
    assert not new.info["recovered"]
    assert torch.isfinite(new.log_weights[new.particles[:, 1] <= 0.5]).all()
    assert new.weights[new.particles[:, 1] > 0.5].sum() == 0


def test_larger_lambda_flattens_weights(problem):
    g = torch.Generator().manual_seed(0)
    belief = problem.initial_belief(2000, generator=g)
    obs = torch.tensor([0.2, 0.3, 1.8, 0.2])
    sharp = belief.update(problem.true_model, 4, obs, FilterConfig(lam=1.0, resample_threshold=0.0))
    flat = belief.update(problem.true_model, 4, obs, FilterConfig(lam=100.0, resample_threshold=0.0))
    assert flat.info["ess"] > 5 * sharp.info["ess"]


def test_resampling_happens_below_the_ess_threshold(problem):
    belief = problem.initial_belief(1000, generator=torch.Generator().manual_seed(0))
    obs = torch.tensor([0.2, 0.3, 1.8, 0.2])
    new = belief.update(problem.true_model, 4, obs, FilterConfig(resample_threshold=0.5))
    assert new.info["resampled"] and new.info["ess"] < 500
    torch.testing.assert_close(new.weights, torch.full((1000,), 1e-3))


@pytest.mark.parametrize("n", [7, 100, 1000])
def test_systematic_resampling_counts_are_floor_or_ceil_of_n_w(n):
    g = torch.Generator().manual_seed(n)
    log_w = torch.randn(50, generator=g) * 2
    w = torch.softmax(log_w, 0)
    for _ in range(20):
        counts = torch.bincount(systematic_resample(log_w, n, g), minlength=50).double()
        expected = w.double() * n
        assert ((counts >= torch.floor(expected) - 1e-9) & (counts <= torch.ceil(expected) + 1e-9)).all()
        assert counts.sum() == n


def test_belief_statistics_and_sampling():
    particles = torch.tensor([[0.0, 0.0], [1.0, 2.0]])
    b = ParticleBelief(particles, torch.log(torch.tensor([0.25, 0.75])))
    torch.testing.assert_close(b.mean(), torch.tensor([0.75, 1.5]))
    torch.testing.assert_close(b.std(), torch.tensor([math.sqrt(0.1875), 2 * math.sqrt(0.1875)]))
    assert abs(b.effective_sample_size() - 1 / (0.25**2 + 0.75**2)) < 1e-5
    draws = b.sample(10000, torch.Generator().manual_seed(0))
    assert abs((draws[:, 0] == 1).float().mean() - 0.75) < 1e-3  # low-variance: exact to 1/n


def test_belief_input_errors(problem):
    with pytest.raises(ValueError, match=r"shape \[N, S\]"):
        ParticleBelief(torch.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        ParticleBelief(torch.tensor([[0.0, float("nan")]]))
    with pytest.raises(ValueError, match=r"log_weights must have shape \[2\]"):
        ParticleBelief(torch.zeros(2, 2), torch.zeros(3))
    with pytest.raises(ValueError, match="every log-weight is -inf"):
        ParticleBelief(torch.zeros(2, 2), torch.full((2,), -float("inf")))
    with pytest.raises(ValueError, match="at least one particle"):
        problem.initial_belief(0)
    belief = problem.initial_belief(10)
    with pytest.raises(ValueError, match="action 9 is outside"):
        belief.update(problem.true_model, 9, torch.zeros(4))
    with pytest.raises(ValueError, match=r"observation must have shape \[1, 4\]"):
        belief.update(problem.true_model, 0, torch.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        belief.update(problem.true_model, 0, torch.tensor([0.1, float("nan"), 0.1, 0.1]))
    with pytest.raises(ValueError, match="lambda must be > 0"):
        belief.update(problem.true_model, 0, torch.zeros(4), FilterConfig(lam=0.0))
    with pytest.raises(ValueError, match=r"shape \[B, 2\]"):
        ParticleBelief(torch.zeros(10, 3)).update(problem.true_model, 0, torch.zeros(4))


def test_parameter_dimensions_move_after_a_collapse_and_static_ones_never():
    """A "parameter" dimension (an unknown constant) gets N(0, parameter_jitter^2) after
    resampling even when every particle holds the same value (the range-scaled roughening is
    then zero); "static" and "categorical" ones keep their values; the jitter's sd is as set."""
    from voila.belief import roughen

    n = 20_000
    particles = torch.tensor([[0.0, 1.0, 2.0, 3.0]]).repeat(n, 1)  # a total collapse: no spread at all
    kinds = ("continuous", "static", "parameter", "categorical")
    out = roughen(particles, 0.2, kinds, torch.Generator().manual_seed(0), parameter_jitter=0.05)
    assert torch.equal(out[:, [0, 1, 3]], particles[:, [0, 1, 3]])  # nothing to scale, or never jittered
    sd = float(out[:, 2].std())
    assert abs(sd - 0.05) < 4 * 0.05 / (2 * n) ** 0.5 and abs(float(out[:, 2].mean()) - 2.0) < 4 * 0.05 / n**0.5
    assert torch.equal(roughen(particles, 0.2, kinds, torch.Generator().manual_seed(0)), particles)  # no floor: stuck


def test_a_composite_model_takes_transitions_from_one_model_and_observations_from_the_other():
    from voila.pomdp import CompositeWorldModel

    fp = voila.make("floor-positioning").true_model

    class Frozen(type(fp)):
        """FloorPositioning whose moves do nothing and whose sensor reads a constant."""

        def sample_next_states(self, states, actions, generator=None):
            return states.clone()

        def sample_observations(self, next_states, actions, generator=None):
            return torch.zeros(next_states.shape[0], *self.obs_shape, dtype=next_states.dtype)

        def log_likelihood(self, next_states, actions, observations):
            return torch.zeros(next_states.shape[0], dtype=next_states.dtype)

    frozen = Frozen()
    s = voila.make("floor-positioning").task.sample_initial_states(64, generator=torch.Generator().manual_seed(0))
    a = torch.full((64,), 1)
    moves_frozen = CompositeWorldModel(frozen, fp)
    assert torch.equal(moves_frozen.sample_next_states(s, a), s)
    o = fp.sample_observations(s, a, torch.Generator().manual_seed(1))
    assert torch.equal(moves_frozen.log_likelihood(s, a, o), fp.log_likelihood(s, a, o))
    assert moves_frozen.latent_shape == fp.obs_shape
    sensor_frozen = CompositeWorldModel(fp, frozen)
    assert not torch.equal(sensor_frozen.sample_next_states(s, a, torch.Generator().manual_seed(2)), s)
    assert bool((sensor_frozen.sample_observations(s, a) == 0).all())
    belief = ParticleBelief(s).update(sensor_frozen, 1, o[0])  # a flat likelihood: weights stay uniform
    assert belief.info["ess"] == pytest.approx(64.0)
    with pytest.raises(ValueError, match="disagree"):
        CompositeWorldModel(fp, voila.make("legged-navigation").true_model)


class SharpSensorWorld(voila.WorldModel):
    """A 2-D state the actions do not move, read with N(0, r^2) noise: with a prior of sd 1 the
    posterior of one reading o is N(o / (1 + r^2), r^2 / (1 + r^2)) per dimension."""

    state_dim, obs_shape, num_actions = 2, (2,), 1

    def __init__(self, r: float):
        self.r = r

    def sample_next_states(self, states, actions, generator=None):
        return states.clone()

    def sample_observations(self, next_states, actions, generator=None):
        return next_states + self.r * torch.randn(next_states.shape, generator=generator, dtype=next_states.dtype)

    def log_likelihood(self, next_states, actions, observations):
        return -0.5 * (((observations - next_states) / self.r) ** 2).sum(dim=1)


def _sharp_posterior(seed: int, max_stages: int, r: float = 0.01):
    """Prior N(0, I) over 2,000 particles, one reading of a state drawn from it: the belief's mean
    error and sd, both in units of r, and its info."""
    g = torch.Generator().manual_seed(seed)
    world = SharpSensorWorld(r)
    truth = 0.5 * torch.randn(1, 2, generator=g, dtype=torch.float64)
    o = world.sample_observations(truth, None, generator=g)[0]
    prior = ParticleBelief(torch.randn(2000, 2, generator=g, dtype=torch.float64))
    belief = prior.observe(world, 0, o, FilterConfig(max_stages=max_stages, roughening=0.0), generator=g)
    w = belief.weights[:, None]
    mean = (w * belief.particles).sum(dim=0)
    sd = (w * (belief.particles - mean) ** 2).sum(dim=0).sqrt()
    return float(((mean - o / (1 + r * r)) / r).abs().max()), sd / r, belief.info


def test_progressive_correction_finds_a_sensor_posterior_that_plain_sir_misses():
    """A sensor 100x sharper than the prior: plain SIR keeps the one or two particles nearest the
    reading (mean errors of several r, sd anywhere in 0-4 r over these seeds); tempered stages
    with Liu-West moves put the mean within 0.3 r and the sd within 15% of the exact posterior's."""
    plain = [_sharp_posterior(seed, 0) for seed in range(8)]
    staged = [_sharp_posterior(seed, 40) for seed in range(8)]
    assert max(error for error, _, _ in plain) > 2.0
    assert all(info["stages"] == 0 and info["ess"] < 20 for _, _, info in plain)
    for error, sd, info in staged:
        assert error < 0.3
        assert bool(((sd > 0.85) & (sd < 1.15)).all()), sd
        assert 1 <= info["stages"] < 40 and info["ess"] > 1000


def test_progressive_correction_leaves_a_mild_update_alone(problem):
    """Where the full likelihood keeps the ESS above the threshold, no stage runs and the update is
    the plain SIR one, draw for draw."""
    belief = problem.initial_belief(2000, generator=torch.Generator().manual_seed(0))
    obs = problem.true_model.sample_observations(belief.particles[:1], torch.tensor([4]),
                                                 generator=torch.Generator().manual_seed(1))[0]
    mild = FilterConfig(lam=1e4)  # a flat likelihood: ESS near N
    plain = belief.update(problem.true_model, 4, obs, mild, generator=torch.Generator().manual_seed(2))
    staged = belief.update(problem.true_model, 4, obs, FilterConfig(lam=1e4, max_stages=10),
                           generator=torch.Generator().manual_seed(2))
    assert staged.info["stages"] == 0
    assert torch.equal(plain.particles, staged.particles) and torch.equal(plain.log_weights, staged.log_weights)


def test_liu_west_move_keeps_mean_and_variance_and_static_dimensions():
    from voila.belief import liu_west_move

    g = torch.Generator().manual_seed(0)
    particles = torch.cat([torch.randn(20000, 2, generator=g, dtype=torch.float64) * torch.tensor([1.0, 3.0]),
                           torch.randint(0, 2, (20000, 1), generator=g).double()], dim=1)
    uniform = torch.full((20000,), -math.log(20000), dtype=torch.float64)
    moved = liu_west_move(particles, uniform, 0.5, ("continuous", "parameter", "static"), g)
    assert set(moved[:, 2].tolist()) <= {0.0, 1.0}  # a static dimension is only resampled
    torch.testing.assert_close(moved[:, :2].mean(dim=0), torch.zeros(2, dtype=torch.float64), atol=0.06, rtol=0)
    torch.testing.assert_close(moved[:, :2].std(dim=0), torch.tensor([1.0, 3.0], dtype=torch.float64), atol=0, rtol=0.03)
    assert float((moved[:, 0] - particles[:, 0]).abs().mean()) > 0.1  # and the particles did move


@pytest.mark.parametrize("field, value, message", [("max_stages", -1, "max_stages"),
                                                   ("stage_bandwidth", 1.0, "stage_bandwidth"),
                                                   ("stage_bandwidth", 0.0, "stage_bandwidth")])
def test_filter_config_rejects_bad_progressive_settings(field, value, message):
    with pytest.raises(ValueError, match=message):
        FilterConfig(**{field: value})


class FlaggedSharpSensorWorld(SharpSensorWorld):
    """SharpSensorWorld with a third, static dimension (a 0/1 flag) that nothing observes."""

    state_dim = 3

    def sample_observations(self, next_states, actions, generator=None):
        return super().sample_observations(next_states[:, :2], actions, generator)

    def log_likelihood(self, next_states, actions, observations):
        return super().log_likelihood(next_states[:, :2], actions, observations)


def test_progressive_correction_keeps_the_prior_of_an_unobserved_static_dimension():
    """A flag the sensor never sees keeps its prior share through the stages (the exact posterior):
    the stages' resampling alone leaves it 0.06-0.22 off the prior's for half of these seeds
    (descendants of a few particles); the Metropolis-Hastings step on static dimensions brings
    every seed within 0.04 (3.6 sd of a resampling of 2,000 particles)."""
    world = FlaggedSharpSensorWorld(0.01)
    for seed in range(8):
        g = torch.Generator().manual_seed(seed)
        flags = (torch.rand(2000, 1, generator=g) < 0.5).double()
        prior = ParticleBelief(torch.cat([torch.randn(2000, 2, generator=g, dtype=torch.float64), flags], dim=1),
                               state_kinds=("continuous", "continuous", "static"))
        o = world.sample_observations(0.5 * torch.randn(1, 3, generator=g, dtype=torch.float64), None, generator=g)[0]
        belief = prior.observe(world, 0, o, FilterConfig(max_stages=40, roughening=0.0), generator=g)
        assert belief.info["stages"] >= 1
        assert set(belief.particles[:, 2].tolist()) <= {0.0, 1.0}
        assert abs(float(belief.weights[belief.particles[:, 2] > 0.5].sum()) - float(flags.mean())) < 0.04


class LatticeWorld(SharpSensorWorld):
    """Only lattice states (multiples of 1/4) are possible: any move off the lattice has
    likelihood 0, so every particle a stage moves is impossible."""

    def log_likelihood(self, next_states, actions, observations):
        on_lattice = ((next_states * 4).round() == next_states * 4).all(dim=1)
        return super().log_likelihood(next_states, actions, observations).masked_fill(~on_lattice, -math.inf)


def test_progressive_correction_stops_where_every_moved_particle_is_impossible():
    g = torch.Generator().manual_seed(0)
    lattice = torch.randint(-8, 9, (2000, 2), generator=g).double() / 4
    belief = ParticleBelief(lattice).observe(LatticeWorld(0.01), 0, torch.tensor([0.3, -0.2], dtype=torch.float64),
                                             FilterConfig(max_stages=10, roughening=0.0), generator=g)
    assert belief.info["stages"] == 0 and not belief.info["recovered"]
    assert torch.isfinite(belief.particles).all() and torch.isfinite(belief.log_weights).all()
    assert bool(((belief.particles * 4).round() == belief.particles * 4).all())  # still lattice states
    torch.testing.assert_close(belief.mean(), torch.tensor([0.25, -0.25], dtype=torch.float64))  # the nearest


def test_liu_west_move_spreads_angles_by_their_circular_sd():
    """Headings around +-pi (sd 0.05 rad): the jitter is 0.5 x their circular sd, so every moved
    heading stays near pi; their linear sd (about 3.1) would scatter them over the circle."""
    from voila.belief import liu_west_move, wrap_angle

    g = torch.Generator().manual_seed(0)
    theta = wrap_angle(math.pi + 0.05 * torch.randn(20000, 1, generator=g, dtype=torch.float64))
    uniform = torch.full((20000,), -math.log(20000), dtype=torch.float64)
    moved = liu_west_move(theta, uniform, 0.5, ("angle",), g)
    off = wrap_angle(moved - math.pi).abs()
    assert float(off.max()) < 0.35 and float(off.max()) > float(wrap_angle(theta - math.pi).abs().max()) - 0.1
    assert bool(((moved >= -math.pi) & (moved < math.pi)).all())
    assert 0.9 < float(wrap_angle(moved - math.pi).std() / wrap_angle(theta - math.pi).std()) < 1.25


class FlagSensorWorld(voila.WorldModel):
    """One static 0/1 flag that nothing moves, read with N(0, noise^2) noise."""

    state_dim, obs_shape, num_actions = 1, (1,), 1

    def __init__(self, noise: float = 0.5):
        self.noise = noise

    def sample_next_states(self, states, actions, generator=None):
        return states.clone()

    def sample_observations(self, next_states, actions, generator=None):
        return next_states + self.noise * torch.randn(next_states.shape, generator=generator, dtype=next_states.dtype)

    def log_likelihood(self, next_states, actions, observations):
        return -0.5 * (((observations - next_states) / self.noise) ** 2).sum(dim=1)


@pytest.mark.parametrize("static_floor", [0.0, 0.02])
def test_a_static_floor_brings_back_a_hypothesis_every_particle_lost(static_floor):
    """Every particle holds flag 0, the truth is 1, b_0 holds either: without the floor no reading
    can bring 1 back (its weight stays 0); with 2% of the particles proposing b_0's flag after each
    resampling, 20 readings put more than 90% of the weight on 1. A floor of 0 leaves the update
    draw for draw as it was."""
    world, g = FlagSensorWorld(), torch.Generator().manual_seed(0)
    prior = (torch.rand(1000, 1, generator=g) < 0.5).double()
    belief = ParticleBelief(torch.zeros(1000, 1, dtype=torch.float64), state_kinds=("static",), prior=prior)
    config = FilterConfig(static_floor=static_floor, resample_threshold=2.0)  # resample every step
    plain = FilterConfig(resample_threshold=2.0)
    for _ in range(20):
        o = world.sample_observations(torch.ones(1, 1, dtype=torch.float64), None, generator=g)[0]
        state = g.get_state()
        updated = belief.update(world, 0, o, config, generator=g)
        if static_floor == 0:
            g_plain = torch.Generator().manual_seed(0)
            g_plain.set_state(state)
            assert torch.equal(updated.particles, belief.update(world, 0, o, plain, generator=g_plain).particles)
        belief = updated
        assert set(belief.particles[:, 0].tolist()) <= {0.0, 1.0} and belief.prior is prior
    on_truth = float(belief.weights[belief.particles[:, 0] > 0.5].sum())
    assert on_truth == 0.0 if static_floor == 0 else on_truth > 0.9


def test_a_static_floor_keeps_off_a_hypothesis_the_reading_rules_out():
    """Every particle holds the true flag 1 and the sensor (sd 0.1) rules 0 out at every reading:
    the floor's proposals of 0 (half of b_0) fail their Metropolis test, so after 10 updates no
    particle holds 0, where redrawing 2% of them unconditionally would leave about 1% there. When
    the readings then turn to 0, the same floor brings 0 in: the test rejects, it does not freeze."""
    world, g = FlagSensorWorld(noise=0.1), torch.Generator().manual_seed(0)
    prior = (torch.rand(1000, 1, generator=g) < 0.5).double()
    belief = ParticleBelief(torch.ones(1000, 1, dtype=torch.float64), state_kinds=("static",), prior=prior)
    config = FilterConfig(static_floor=0.02, resample_threshold=2.0, roughening=0.0)  # resample every step
    for _ in range(10):
        o = world.sample_observations(torch.ones(1, 1, dtype=torch.float64), None, generator=g)[0]
        belief = belief.update(world, 0, o, config, generator=g)
        assert belief.info["resampled"]
    assert bool((belief.particles == 1.0).all())
    # the same belief, read as 0 (the flag it holds is now the ruled-out one): the floor brings 0 in
    for _ in range(3):
        o = world.sample_observations(torch.zeros(1, 1, dtype=torch.float64), None, generator=g)[0]
        belief = belief.update(world, 0, o, config, generator=g)
    assert float(belief.weights[belief.particles[:, 0] < 0.5].sum()) > 0.9


def test_a_belief_refuses_a_prior_of_another_shape():
    with pytest.raises(ValueError, match=r"prior must be b_0's draws of shape \[M, 2\], got \[5, 3\]"):
        ParticleBelief(torch.zeros(4, 2), prior=torch.zeros(5, 3))
    with pytest.raises(ValueError, match="prior .* contains NaN or inf"):
        ParticleBelief(torch.zeros(4, 2), prior=torch.tensor([[0.0, float("nan")]]))
    with pytest.raises(ValueError, match="static_floor must be in"):
        FilterConfig(static_floor=1.0)


def test_the_initial_belief_keeps_its_draws_as_the_prior(problem):
    belief = problem.initial_belief(100, generator=torch.Generator().manual_seed(0))
    assert belief.prior is belief.particles
    moved = belief.update(problem.true_model, 0, problem.true_model.sample_observations(
        belief.particles[:1], torch.tensor([0]), generator=torch.Generator().manual_seed(1))[0])
    assert moved.prior is belief.prior and moved.to("cpu").prior.shape == (100, 2)


class RandomWalkWorld(voila.WorldModel):
    """A 1-D state that moves by N(0, 1) each step, read by a sensor that says nothing (a constant
    likelihood): what a step tells is only whether the episode ended."""

    state_dim, obs_shape, num_actions = 1, (1,), 1

    def sample_next_states(self, states, actions, generator=None):
        return states + torch.randn(states.shape, generator=generator, dtype=states.dtype)

    def sample_observations(self, next_states, actions, generator=None):
        return torch.zeros_like(next_states)

    def log_likelihood(self, next_states, actions, observations):
        return torch.zeros(next_states.shape[0], dtype=next_states.dtype)


def _past_zero(next_states):
    return next_states[:, 0] > 0


def test_a_step_that_did_not_end_the_episode_rules_out_the_particles_it_would_have_ended():
    """From s = 0, s' ~ N(0, 1) and the episode ends where s' > 0: the exact update after a step that
    did not end it is the half-normal below 0 (mean -sqrt(2/pi), variance 1 - 2/pi); without the
    termination test half the weight stays on states that would have ended the episode."""
    g = torch.Generator().manual_seed(0)
    world, n = RandomWalkWorld(), 20000
    belief = ParticleBelief(torch.zeros(n, 1, dtype=torch.float64))
    config = FilterConfig(resample_threshold=0.0, roughening=0.0)
    blind = belief.update(world, 0, torch.zeros(1), config, generator=torch.Generator().manual_seed(1))
    assert abs(float(blind.weights[_past_zero(blind.particles)].sum()) - 0.5) < 0.02
    conditioned = belief.update(world, 0, torch.zeros(1), config, generator=g, terminal=_past_zero)
    w, s = conditioned.weights, conditioned.particles[:, 0]
    assert float(w[s > 0].sum()) == 0.0
    mean = float((w * s).sum())
    variance = float((w * (s - mean) ** 2).sum())
    se = math.sqrt((1 - 2 / math.pi) / (n / 2))
    assert abs(mean + math.sqrt(2 / math.pi)) < 4 * se
    assert abs(variance - (1 - 2 / math.pi)) < 0.02


def test_progressive_correction_keeps_to_the_states_the_episode_did_not_end_in():
    """A sharp reading o (r = 0.01) of a state that ends the episode where its first coordinate
    exceeds o's: every stage scores its moved particles with the termination test, so the belief
    ends up below o in that coordinate, near the truncated posterior's mean o - r sqrt(2/pi) (within
    0.5 r: the stages' Liu-West moves smooth the belief across the edge, where the test then cuts
    it, which moves the mean off the edge by about 0.4 r; without the test the mean sits at o, 0.8 r
    off)."""
    r = 0.01
    world = SharpSensorWorld(r)
    errors = []
    for seed in range(4):
        g = torch.Generator().manual_seed(seed)
        o = (0.5 * torch.randn(2, generator=g, dtype=torch.float64))
        prior = ParticleBelief(torch.randn(2000, 2, generator=g, dtype=torch.float64))
        belief = prior.update(world, 0, o, FilterConfig(max_stages=40, roughening=0.0), generator=g,
                              terminal=lambda s, edge=float(o[0]): s[:, 0] > edge)
        assert bool((belief.particles[:, 0] <= o[0]).all())
        mean = float((belief.weights * belief.particles[:, 0]).sum())
        errors.append((mean - (float(o[0]) - r * math.sqrt(2 / math.pi))) / r)
    assert max(abs(e) for e in errors) < 0.5, errors


@pytest.mark.parametrize("terminal, error, message", [
    ("is_terminal", TypeError, "terminal must be the task's termination test"),
    (lambda s: s[:, :1] > 0, ValueError, r"bool tensor \[N\].*torch.bool \[20, 1\] for N = 20"),
    (lambda s: s[:, 0], ValueError, r"bool tensor \[N\].*torch.float64 \[20\]"),
])
def test_a_bad_termination_test_is_refused_by_name(terminal, error, message):
    belief = ParticleBelief(torch.zeros(20, 1, dtype=torch.float64))
    with pytest.raises(error, match=message):
        belief.update(RandomWalkWorld(), 0, torch.zeros(1), generator=torch.Generator().manual_seed(0), terminal=terminal)
