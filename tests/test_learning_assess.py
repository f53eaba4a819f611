"""`voila assess` on FloorPositioning and on a problem whose simulator can only sample; the support,
static-dimension and ranking checks against models known to be wrong."""

import dataclasses
import json
import math

import gymnasium as gym
import pytest
import torch

import voila
from voila.cli import main
from voila.learning import FAST, load_world_model, train_world_model
from voila.learning.assess import (NO_EXACT, assess, fidelity_table, has_exact_likelihood, held_move_leak,
                                   _temperature, likelihood_ranking, nearby_states, transition_support,
                                   twin_calibration)
from voila.learning.data import collect_problem
from voila.pomdp import WorldModel
from voila.problems import REGISTRY, register

import toy_problem

TINY = {
    k: {"width": 32, "num_layers": 2, "steps": 40, "batch_size": 64, "warmup_steps": 5}
    for k in ("transition_diffusion", "transition_distilled", "observation_mean", "observation_diffusion",
              "observation_distilled")
} | {"likelihood": {"width": 32, "num_layers": 2, "steps": 20, "batch_size": 32, "warmup_steps": 5},
     "distill_ode_steps": 3, "distill_targets_per_row": 1}
SMALL = {"conditions": 20, "samples": 8, "steps": (1, 3), "candidates": 8, "observations": 64}


class SamplesOnly(toy_problem.CorridorWorld):
    """The corridor's simulator without an exact likelihood."""

    def log_likelihood(self, next_states, actions, observations):
        raise NotImplementedError("this simulator can only sample")


class Shifted(WorldModel):
    """``world`` with ``shift [S]`` added to every next state (a deliberately wrong f_T)."""

    def __init__(self, world: WorldModel, shift: tuple[float, ...]):
        self.world, self.shift = world, torch.tensor(shift)
        self.state_dim, self.obs_shape, self.num_actions = world.state_dim, world.obs_shape, world.num_actions

    def sample_next_states(self, states, actions, generator=None):
        return self.world.sample_next_states(states, actions, generator) + self.shift.to(states.dtype)

    def sample_observations(self, next_states, actions, generator=None):
        return self.world.sample_observations(next_states, actions, generator)

    def log_likelihood(self, next_states, actions, observations):
        return self.world.log_likelihood(next_states, actions, observations)


class Flat(Shifted):
    """A likelihood that cannot tell states apart."""

    def log_likelihood(self, next_states, actions, observations):
        return torch.zeros(next_states.shape[0])


@pytest.fixture(scope="module")
def samples_only():
    """The corridor registered with a samples-only simulator (removed again afterwards)."""
    spec = dataclasses.replace(toy_problem.SPEC, name="toy-corridor-samples-only",
                               env_id="voila/ToyCorridorSamplesOnly-v0", make_world=SamplesOnly)
    register(spec, replace=True)
    yield spec.name
    REGISTRY.pop(spec.name)
    gym.registry.pop(spec.env_id)


@pytest.fixture(scope="module")
def toy_data(samples_only):
    """Transitions in the corridor (the same world, sampled by the samples-only simulator)."""
    return collect_problem(voila.make(samples_only, split="train"), 800, seed=3)


@pytest.fixture(scope="module")
def fp_data():
    return collect_problem(voila.make("floor-positioning"), 3000, seed=2)


def test_assess_floor_positioning_compares_with_the_exact_likelihood(fp_data, tmp_path):
    problem, data = voila.make("floor-positioning"), fp_data
    cfg = FAST.override(TINY)
    train_world_model(data, tmp_path, cfg)
    _, held = data.split(cfg.holdout_fraction, cfg.seed)
    model = load_world_model(tmp_path, diffusion=True)
    rep = assess(model, problem, held, bf16_model=load_world_model(tmp_path, dtype="bfloat16"), **SMALL)
    json.dumps(rep)  # a plain JSON report
    lik = rep["likelihood"]
    assert set(lik["shuffled"]) == {"learned_float32", "learned_bfloat16", "exact"} and "exact_comparisons" not in lik
    assert lik["shuffled"]["exact"]["auc"] > 0.95 and lik["nearby_0.05"]["exact"]["auc"] > 0.95
    assert set(lik["spearman_learned_float32_vs_exact"]) == {"shuffled", "nearby_0.01", "nearby_0.025", "nearby_0.05"}
    assert -1 <= lik["pearson_learned_bfloat16_vs_exact"]["nearby_0.05"] <= 1
    support = rep["transition_support"]
    assert support["radii"] == list(problem.spec.assess_radii) and support["out_of_support"]["0.05"]["simulator"] == 0.0  # deterministic
    assert 0 <= support["out_of_support"]["0.05"]["learned"] <= 1
    assert set(support["out_of_support_by_action"]["learned"]) <= set(problem.spec.action_names)
    assert support["static_dims"]["dims"] == []
    assert rep["transition"]["simulator_floor"] == 0.0 and "about" in rep["transition"]


def test_assess_command_without_an_exact_likelihood(samples_only, tmp_path):
    assert main(["collect", samples_only, "--transitions", "1000", "--seed", "1", "--out", str(tmp_path / "d")]) == 0
    assert main(["train", samples_only, "--data", str(tmp_path / "d"), "--out", str(tmp_path / "m"),
                 "--override", json.dumps(TINY)]) == 0
    path = tmp_path / "assess.json"
    assert main(["assess", str(tmp_path / "m"), "--conditions", "10", "--samples", "8", "--ode-steps", "1,3",
                 "--candidates", "8", "--observations", "40", "--moment-conditions", "20", "--moment-samples", "16",
                 "--moment-ode-steps", "2", "--json", str(path)]) == 0
    rep = json.loads(path.read_text())
    assert rep["problem"] == samples_only and rep["split"] == "train"
    # a problem that declares no held moves and no twins: said so, and the table has the rest
    assert "declares no held moves" in rep["held_move_leak"] and "declares no observation twins" in rep["twin_calibration"]
    assert "noise sd" in rep["fidelity_table"] and "held moves" not in rep["fidelity_table"]
    assert rep["observation_moments"]["samples_per_condition"] == 16
    lik = rep["likelihood"]
    assert lik["exact_comparisons"] == NO_EXACT and "NotImplementedError" in NO_EXACT
    assert set(lik["shuffled"]) == set(lik["nearby_0.1"]) == {"learned_float32", "learned_bfloat16"}
    assert not [k for k in lik if "vs_exact" in k]
    assert 0 <= lik["shuffled"]["learned_float32"]["auc"] <= 1
    static = rep["transition_support"]["static_dims"]
    assert static["dims"] == [1] and static["simulator_exactly_preserved"] is True
    assert static["exactly_preserved"] == (static["max_abs_change"] == 0.0)


def test_has_exact_likelihood(toy_data):
    assert has_exact_likelihood(toy_problem.CorridorWorld(), toy_data)
    assert not has_exact_likelihood(SamplesOnly(), toy_data)


def test_out_of_support_flags_a_shifted_model_not_the_simulator(toy_data):
    sim = toy_problem.CorridorWorld()

    def check(model):
        return transition_support(model, sim, toy_data, toy_problem.SPEC.state_kinds, (0.1,), conditions=50,
                                  samples=16, seed=0, action_names=toy_problem.SPEC.action_names)

    itself, shifted, drifting = check(sim), check(Shifted(sim, (0.5, 0.0))), check(Shifted(sim, (0.0, 1e-3)))
    assert itself["out_of_support"]["0.1"] == {"learned": 0.0, "simulator": 0.0}
    assert itself["static_dims"]["exactly_preserved"] and itself["static_dims"]["simulator_exactly_preserved"]
    assert shifted["out_of_support"]["0.1"]["learned"] == 1.0 and shifted["static_dims"]["exactly_preserved"]
    assert set(shifted["out_of_support_by_action"]["learned"].values()) == {1.0}
    assert shifted["nearest_distance_median"]["learned"] > 0.4 > 0.05 > itself["nearest_distance_median"]["learned"]
    # a tiny drift stays within the support, but a static dimension that moves at all is reported
    assert drifting["out_of_support"]["0.1"]["learned"] == 0.0
    assert not drifting["static_dims"]["exactly_preserved"] and drifting["static_dims"]["share_of_samples_changed"] == 1


def test_out_of_support_flags_moves_through_walls(fp_data):
    """On FloorPositioning's blocked moves (the state stayed, the action was not STAY): the simulator
    lets none through, a world without walls all of them (half a step: a one-step leak is > 0.025)."""
    from voila.envs.floor_positioning import STAY, FloorPositioningWorld, attempted_moves, columns

    class NoWalls(FloorPositioningWorld):
        def sample_next_states(self, states, actions, generator=None):
            return torch.stack(attempted_moves(*columns(states), actions), dim=1)

    blocked = fp_data.subset(torch.nonzero((fp_data.next_states == fp_data.states).all(dim=1)
                                           & (fp_data.actions != STAY)).squeeze(1))
    sim, kinds = FloorPositioningWorld(), ("continuous", "continuous")
    assert len(blocked) > 20
    for world, share in ((sim, 0.0), (NoWalls(), 1.0)):
        rep = transition_support(world, sim, blocked, kinds, (0.025,), conditions=len(blocked), samples=2, seed=0)
        assert rep["out_of_support"]["0.025"] == {"learned": share, "simulator": 0.0}


def test_likelihood_ranking_tells_a_flat_likelihood_from_the_exact_one(toy_data):
    sim = toy_problem.CorridorWorld()
    rep = likelihood_ranking({"flat": Flat(sim, (0.0, 0.0)), "exact": sim}, toy_data, toy_problem.SPEC.state_kinds,
                             (0.1, 0.5), candidates=16, observations=200, exact="exact", seed=0)
    for k in ("shuffled", "nearby_0.1", "nearby_0.5"):
        assert rep[k]["flat"] == {"top1": 0.0, "auc": 0.5}
    assert rep["shuffled"]["exact"]["auc"] > 0.8
    assert rep["nearby_0.5"]["exact"]["auc"] > rep["nearby_0.1"]["exact"]["auc"]  # farther states: easier to tell
    assert rep["pearson_flat_vs_exact"]["nearby_0.1"] == 0.0


def test_nearby_states_lie_at_the_radius_in_the_movable_dimensions():
    states = torch.tensor([[0.0, 3.1, 2.0, 1.0]], dtype=torch.float64)
    kinds = ("continuous", "angle", "categorical", "static")
    near = nearby_states(states, kinds, 0.2, 500, torch.Generator().manual_seed(0))[0]  # [500, 4]
    diff = near - states
    diff[:, 1] = torch.remainder(diff[:, 1] + torch.pi, 2 * torch.pi) - torch.pi
    assert torch.allclose(diff.norm(dim=1), torch.full((500,), 0.2, dtype=torch.float64))
    assert bool((near[:, 2] == 2.0).all()) and bool((near[:, 1] < torch.pi).all())
    assert bool((near[:, 1] < 0).any())  # some wrapped past pi


def test_held_move_leak_tells_a_world_without_walls_from_the_simulator():
    """FloorPositioning's declared held moves: every one held by the world, none by a world
    without walls; the leak check reports 0 for the simulator and 1 for the wall-less world."""
    from voila.envs.floor_positioning import STAY, FloorPositioningWorld, attempted_moves, columns, held_moves

    class NoWalls(FloorPositioningWorld):
        def sample_next_states(self, states, actions, generator=None):
            return torch.stack(attempted_moves(*columns(states), actions), dim=1)

    sim = FloorPositioningWorld()
    sets = held_moves(sim)
    assert set(sets) == {"short walls", "middle wall"}
    for states, actions in sets.values():
        assert states.shape[0] > 100 and bool((actions != STAY).all())
        assert bool((sim.sample_next_states(states, actions) == states).all())
    rep = held_move_leak(NoWalls(), sim, sets, radius=0.01, samples=2, seed=0)
    assert {k: (v["learned"], v["simulator"]) for k, v in rep.items() if isinstance(v, dict)} == {
        "short walls": (1.0, 0.0), "middle wall": (1.0, 0.0)}
    assert held_move_leak(sim, sim, sets, radius=0.01, samples=2, seed=0)["short walls"]["learned"] == 0.0


def test_held_move_leak_with_training_rows_reads_the_data_as_a_model():
    """Training rows that are the held moves themselves: their nearest rows are held (the data's
    leak 0) and every move has held rows nearby; rows only far from the walls: the nearest row of
    each move moved (the data's leak 1) and no held row is nearby. f_T's leaks are binned alike."""
    from voila.envs.floor_positioning import FloorPositioningWorld, attempted_moves, columns, held_moves
    from voila.learning.data import Dataset

    class NoWalls(FloorPositioningWorld):
        def sample_next_states(self, states, actions, generator=None):
            return torch.stack(attempted_moves(*columns(states), actions), dim=1)

    sim = FloorPositioningWorld()
    sets = held_moves(sim)

    def rows(states, actions):
        n = states.shape[0]
        return Dataset(states.float(), actions, sim.sample_next_states(states, actions).float(), torch.zeros(n, 4),
                       torch.zeros(n, dtype=torch.long), torch.arange(n), torch.zeros(n, dtype=torch.bool),
                       {"num_actions": 9})

    s, a = sets["short walls"]
    free = torch.rand(len(a) * 4, 2, generator=torch.Generator().manual_seed(0)) * torch.tensor([0.2, 0.3]) + torch.tensor([0.7, 0.1])
    seen = rows(torch.cat([s, free.double()]), torch.cat([a, torch.randint(0, 9, (free.shape[0],))]))
    rep = held_move_leak(sim, sim, {"short walls": (s, a)}, radius=0.01, samples=2, seed=0, train=seen,
                         coverage_radius=0.05)
    v = rep["short walls"]
    assert v["nearest_neighbour"] == 0.0 and v["learned"] == 0.0 and rep["in_sample"]["learned"] == 0.0
    assert rep["in_sample"]["rows"] == len(a) and v["by_coverage"]["0"]["moves"] == 0
    leaky = held_move_leak(NoWalls(), sim, {"short walls": (s, a)}, 0.01, 2, 0, train=seen, coverage_radius=0.05)
    assert leaky["in_sample"]["learned"] == 1.0 and leaky["short walls"]["learned"] == 1.0
    far = rows(free.double(), torch.arange(free.shape[0]) % 9)
    rep = held_move_leak(sim, sim, {"short walls": (s, a)}, 0.01, 2, 0, train=far, coverage_radius=0.05)
    assert rep["short walls"]["nearest_neighbour"] == 1.0 and rep["in_sample"]["rows"] == 0
    assert rep["short walls"]["by_coverage"]["0"]["moves"] == len(a)


def test_twin_calibration_is_zero_for_the_exact_likelihood_and_not_for_a_floor_biased_one(fp_data):
    """Twins (the same place on the other floor) that no observation tells apart: the exact
    likelihood gives them equal scores; one that adds 1 nat on the lower floor and N(0, 0.5^2)
    noise per state invents evidence of mean +-1 (by the floor of s') and sd > 0.5."""
    from voila.envs.floor_positioning import FloorPositioningWorld, observation_twin

    sim = FloorPositioningWorld()
    twins = observation_twin(fp_data.next_states.double())
    assert torch.equal(observation_twin(twins), fp_data.next_states.double())

    class FloorBiased(FloorPositioningWorld):
        def log_likelihood(self, next_states, actions, observations):
            noise = 0.5 * torch.sin(1e4 * next_states[:, 0] + 7e3 * next_states[:, 1])  # a fixed function of s'
            return super().log_likelihood(next_states, actions, observations) + (next_states[:, 1] < 0.5) + noise

    exact = twin_calibration(sim, sim, fp_data, observation_twin, observations=1000, exact=True, seed=0)
    assert exact["pairs"] > 200 and abs(exact["mean"]) < 1e-5 and exact["sd"] < 1e-5
    biased = twin_calibration(FloorBiased(), sim, fp_data, observation_twin, observations=1000, exact=True, seed=0)
    assert biased["pairs"] == exact["pairs"] and biased["sd"] > 0.9  # +-1 by floor, plus the noise
    assert abs(biased["mean"]) < 0.3  # as many lower-floor as upper-floor s'
    assert exact["expected_sd"] < 1e-5 and exact["expected_abs_p90"] < 1e-5
    assert biased["expected_sd"] > 0.9 and abs(biased["expected_abs_median"] - 1.0) < 0.5  # a bias of each state

    class NoisyOnLowerFloor(FloorPositioningWorld):
        """The exact likelihood plus (o_left - mean_left(s')) / sigma on the lower floor: evidence
        of sd 1 nat per observation between twins that is 0 in expectation."""

        def log_likelihood(self, next_states, actions, observations):
            residual = (observations[:, 0] - self.observation_means(next_states)[:, 0].to(observations.dtype)) / 0.01
            return super().log_likelihood(next_states, actions, observations) + (next_states[:, 1] < 0.5) * residual

    noisy = twin_calibration(NoisyOnLowerFloor(), sim, fp_data, observation_twin, observations=1000, exact=True,
                             seed=0, draws=64)
    assert noisy["sd"] > 0.8  # one observation's evidence
    assert noisy["expected_sd"] < 0.3 and noisy["expected_abs_p90"] < 0.35  # its expectation: ~N(0, 1/64)


def test_the_fidelity_table_reports_every_measure(fp_data, tmp_path):
    problem, data = voila.make("floor-positioning"), fp_data
    cfg = FAST.override(TINY)
    train_world_model(data, tmp_path, cfg)
    train, held = data.split(cfg.holdout_fraction, cfg.seed)
    rep = assess(load_world_model(tmp_path, diffusion=True), problem, held, moment_conditions=30, moment_samples=64,
                 moment_ode_steps=3, train=train, **SMALL)
    om = rep["observation_moments"]
    assert len(om["simulator_sd"]) == 4 and all(abs(v - 0.01) < 0.002 for v in om["simulator_sd"])
    assert all(v < 0.003 for v in om["simulator_floor"])  # 64 samples of sd 0.01: ~0.0008
    assert set(om) >= {"distilled", "diffusion_3_steps"}
    table = fidelity_table(rep, problem.spec.observation_names)
    for text in ("(left, down, right, up)", "short walls", "middle wall", "free moves within 0.01", "l(s') - l(twin)",
                 "E_o[l(s') - l(twin)]", "in sample", "the data's nearest row", "by held training rows within 0.05",
                 "f_T draws (the filter's particles", "among 8 candidates, shuffled", "among 8 candidates, nearby 0.025"):
        assert text in table, text
    # header, f_Z, held moves, in sample, by coverage, free moves, twins (one observation, expected), temperatures
    # (filter, shuffled, 3 radii)
    assert len(table.splitlines()) == 2 + 3 + 2 + 1 + 2 * 2 + 3 + 2 + 1 + 4


def test_terminal_agreement_skips_a_world_with_states_the_model_lacks():
    """TargetFinding's reality splits hold 16-D states (hidden box sizes): the 12-D model is not
    applied there, and the report says why; the training world's split is measured."""
    from voila.learning.assess import terminal_agreement

    problem = voila.make("target-finding")
    report = terminal_agreement(problem.true_model, problem, transitions=4096, seed=0)
    for split in ("reality-1", "reality-2"):
        assert "16-D" in report[split]["skipped"] and "12-D" in report[split]["skipped"]
    assert report["default"]["failures"] + report["default"]["free_moves"] <= 4096
    assert report["default"]["free_moves"] > 0
    # the true model is the simulator: its shares are the floor's, up to sampling error
    d = report["default"]
    assert d["failures"] > 20, d
    for ours, floor in (("failures_let_through", "failures_let_through_simulator"),
                        ("free_moves_ended", "free_moves_ended_simulator")):
        n = d["failures"] if ours.startswith("failures") else d["free_moves"]
        sd = math.sqrt(max(d[floor] * (1 - d[floor]), 0.01) * 2 / n)
        assert abs(d[ours] - d[floor]) < 4 * sd, (ours, d)
    assert 0 < d["failures_let_through_simulator"] < 0.3, d  # slips stop some moves short of the obstacle


class Sharpened(Shifted):
    """The exact likelihood times ``factor`` (a likelihood ``factor`` times too sure of itself)."""

    def __init__(self, world: WorldModel, factor: float):
        super().__init__(world, (0.0,) * world.state_dim)
        self.factor = factor

    def log_likelihood(self, next_states, actions, observations):
        return self.factor * self.world.log_likelihood(next_states, actions, observations)


def test_likelihood_temperature_recovers_how_much_too_sharp_a_likelihood_is(toy_data):
    """The calibrating lambda is ~1 for the exact likelihood, ~3 for the exact one times 3, and
    undefined for one that tells no candidates apart; it enters the fidelity table."""
    sim = toy_problem.CorridorWorld()
    rep = likelihood_ranking({"flat": Flat(sim, (0.0, 0.0)), "sharp": Sharpened(sim, 3.0), "exact": sim}, toy_data,
                             toy_problem.SPEC.state_kinds, (0.1, 0.5), candidates=16, observations=400, exact="exact",
                             seed=0)
    for k in ("nearby_0.1", "nearby_0.5"):
        t = rep["temperature"][k]
        assert 0.7 < t["exact"]["lam"] < 1.4, t
        assert 2.2 < t["sharp"]["lam"] < 4.0, t
        assert t["flat"]["lam"] is None and t["flat"]["cross_entropy"] == pytest.approx(math.log(16))
        assert t["sharp"]["cross_entropy_at_1"] > t["sharp"]["cross_entropy"]
    with pytest.raises(ValueError, match="1 of the 4 log-likelihoods are NaN: the likelihood is broken"):
        _temperature(torch.tensor([[0.0, float("nan")], [1.0, 0.0]]))


def test_filter_temperature_is_one_for_the_exact_model_and_k_for_a_k_times_sharper_likelihood(toy_data):
    """Candidates drawn from the exact f_T: the exact l is calibrated at lambda ~1, the exact l times
    2 at ~2 (within the sampling error of 400 rows)."""
    from voila.learning.assess import filter_temperature

    sim = toy_problem.CorridorWorld()
    rep = filter_temperature(sim, {"exact": sim, "sharp": Sharpened(sim, 2.0)}, toy_data, toy_problem.SPEC.make_task(),
                             candidates=16, observations=400, exact="exact", seed=0)
    assert rep["observations"] == 400 and rep["candidates"] == 16
    assert 0.7 < rep["exact"]["lam"] < 1.4, rep
    assert 1.4 < rep["sharp"]["lam"] < 2.8, rep
    assert not rep["exact"]["at_grid_edge"]


class WallBlind(Shifted):
    """LeggedNavigation's exact likelihood scored as if the walls were configuration 1's, plus
    ``bonus`` for a candidate whose walls are configuration 1's (a likelihood that ignores the
    walls it is given and prefers the training ones)."""

    def __init__(self, world: WorldModel, bonus: float):
        super().__init__(world, (0.0,) * world.state_dim)
        self.bonus = bonus

    def log_likelihood(self, next_states, actions, observations):
        from voila.envs.legged_navigation import CONFIGURATIONS
        first = torch.tensor(CONFIGURATIONS[1], dtype=next_states.dtype)
        is_first = (next_states[:, 6:] == first).all(dim=1).to(next_states.dtype)
        blind = next_states.clone()
        blind[:, 6:] = first
        return self.world.log_likelihood(blind, actions, observations) + self.bonus * is_first


def test_static_posterior_tells_the_exact_likelihood_from_one_blind_to_the_walls():
    """The simulator scored as the model at lambda 1 matches the exact column (in float32), and tells
    the configurations apart; one that ignores the walls ties all five (mass 1/5, never strictly
    first); one that also prefers configuration 1 is always right there and never elsewhere.
    FloorPositioning has no static dimensions: the reason is reported."""
    from voila.learning.assess import static_posterior

    problem = voila.make("legged-navigation", split="config1")
    exact = static_posterior(problem.simulator, problem, transitions=200, seed=3, lam=1.0)
    assert exact["values"] == 5
    for split in problem.spec.eval_splits:
        row = exact[split]
        assert row["rows"] > 100 and row["learned"]["true_first"] == row["exact"]["true_first"], (split, row)
        assert row["learned"]["true_mass"] == pytest.approx(row["exact"]["true_mass"], abs=1e-5), (split, row)
        assert row["exact"]["true_mass"] > 0.4 and row["exact"]["true_first"] > 0.2, (split, row)
    blind = static_posterior(WallBlind(problem.simulator, 0.0), problem, transitions=200, seed=3, lam=1.0)
    preferring = static_posterior(WallBlind(problem.simulator, 10.0), problem, transitions=200, seed=3, lam=1.0)
    for split in problem.spec.eval_splits:
        assert blind[split]["learned"]["true_first"] == 0.0
        assert blind[split]["learned"]["true_mass"] == pytest.approx(0.2, abs=1e-9)
        expected = 1.0 if split == "config1" else 0.0
        assert preferring[split]["learned"]["true_first"] == expected, split
        assert preferring[split]["learned"]["true_mass"] == pytest.approx(expected, abs=1e-3), split
    fp = voila.make("floor-positioning")
    assert "no static state dimensions" in static_posterior(fp.simulator, fp, transitions=10, seed=0, lam=1.0)
