"""Property-based invariants of the particle filter and of VOPP's tree (hypothesis).

The filter: systematic resampling gives every particle floor or ceil of n w_i copies; an update
keeps the log-weights normalised, and finite for finite log-likelihoods, and lets no NaN out
whatever the likelihoods. The tree: simulations are conserved, every root simulation takes an
action, an action node passes on every simulation that does not end there, each belief node
hangs under exactly one action node. Derandomized with small example counts: deterministic and
fast.
"""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

import voila
from voila.belief import FilterConfig, ParticleBelief, systematic_resample
from voila.planning.tree import LEAF_ESTIMATES, ROOT
from voila.pomdp import Task, WorldModel

FAST = settings(max_examples=40, deadline=None, derandomize=True, database=None)

@FAST
@given(
    log_weights=st.lists(st.one_of(st.floats(-50.0, 50.0), st.just(-math.inf)), min_size=1, max_size=40).filter(
        lambda w: any(math.isfinite(x) for x in w)
    ),
    n=st.integers(1, 300),
    seed=st.integers(0, 2**31 - 1),
)
def test_systematic_resampling_copies_each_particle_floor_or_ceil_of_n_w(log_weights, n, seed):
    log_weights = torch.tensor(log_weights, dtype=torch.float64)
    indices = systematic_resample(log_weights, n, torch.Generator().manual_seed(seed))
    assert indices.shape == (n,) and indices.dtype == torch.long
    counts = torch.bincount(indices, minlength=log_weights.numel()).double()
    expected = n * torch.softmax(log_weights, dim=0)
    assert float((counts - expected).abs().max()) <= 1 + 1e-9
    assert counts[torch.isneginf(log_weights)].sum() <= 1  # at most a rounding stray on a zero weight


class ScriptedLikelihood(WorldModel):
    """Identity transitions; ``log_likelihood`` returns the scripted values (one per particle)."""

    state_dim, obs_shape, num_actions = 2, (1,), 2

    def __init__(self, values: torch.Tensor):
        self.values = values

    def sample_next_states(self, states, actions, generator=None):
        return states.clone()

    def sample_observations(self, next_states, actions, generator=None):
        return torch.zeros(next_states.shape[0], 1, dtype=next_states.dtype)

    def log_likelihood(self, next_states, actions, observations):
        return self.values.to(next_states.dtype)


filter_configs = st.builds(
    FilterConfig,
    lam=st.floats(0.05, 10.0),
    resample_threshold=st.floats(0.0, 1.0),
    roughening=st.sampled_from([0.0, 0.2]),
)


def _check_normalised(belief: ParticleBelief) -> None:
    assert not bool(torch.isnan(belief.log_weights).any()) and not bool(torch.isnan(belief.particles).any())
    assert not bool(torch.isposinf(belief.log_weights).any())
    assert float(torch.logsumexp(belief.log_weights, dim=0)) == pytest.approx(0.0, abs=1e-9)
    assert not math.isnan(belief.info["ess"])


@FAST
@given(
    steps=st.lists(st.lists(st.floats(-1e18, 1e18), min_size=12, max_size=12), min_size=1, max_size=3),
    config=filter_configs,
    seed=st.integers(0, 2**31 - 1),
)
def test_updates_keep_log_weights_normalised_and_finite_for_finite_likelihoods(steps, config, seed):
    generator = torch.Generator().manual_seed(seed)
    belief = ParticleBelief(torch.rand(12, 2, generator=generator, dtype=torch.float64))
    for values in steps:
        world = ScriptedLikelihood(torch.tensor(values, dtype=torch.float64))
        belief = belief.update(world, 0, torch.zeros(1, dtype=torch.float64), config, generator)
        _check_normalised(belief)
        assert bool(torch.isfinite(belief.log_weights).all())
        assert 1 - 1e-6 <= belief.info["ess"] <= 12 * (1 + 1e-6)  # 1 <= ESS <= N
        assert not belief.info["recovered"]
        if belief.info["resampled"]:
            assert torch.equal(belief.log_weights, torch.full((12,), -math.log(12), dtype=torch.float64))


@FAST
@given(
    values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=12, max_size=12),
    config=filter_configs,
)
def test_no_nan_leaves_the_filter_whatever_the_likelihoods(values, config):
    prior = torch.linspace(-1.0, 1.0, 12, dtype=torch.float64)
    belief = ParticleBelief(torch.rand(12, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64), prior)
    updated = belief.update(ScriptedLikelihood(torch.tensor(values, dtype=torch.float64)), 1, torch.zeros(1), config)
    _check_normalised(updated)
    if not any(v > -math.inf for v in values if not math.isnan(v)):  # no particle can explain the observation
        assert updated.info["recovered"]
        assert torch.allclose(updated.log_weights, belief.log_weights) or updated.info["resampled"]


# --- the tree ------------------------------------------------------------------------------------
class NoisyLine(WorldModel):
    """x' = x + 0.1 (a - 1) + N(0, 0.05^2); o = x' + N(0, 0.1^2): continuous observations, so
    progressive widening opens many branches."""

    state_dim, obs_shape, num_actions = 1, (1,), 3

    def sample_next_states(self, states, actions, generator=None):
        noise = torch.randn(states.shape, generator=generator, dtype=states.dtype)
        return states + 0.1 * (actions - 1).to(states.dtype)[:, None] + 0.05 * noise

    def sample_observations(self, next_states, actions, generator=None):
        return next_states + 0.1 * torch.randn(next_states.shape, generator=generator, dtype=next_states.dtype)

    def log_likelihood(self, next_states, actions, observations):
        return -0.5 * (((observations - next_states) / 0.1) ** 2).sum(dim=1)


class LineTask(Task):
    """Reward -|x'|; the episode ends beyond ``bound`` (never with ``bound=inf``)."""

    discount, max_steps, num_actions = 0.95, 20, 3

    def __init__(self, bound: float):
        self.bound = bound

    def sample_initial_states(self, n, generator=None, device=None):
        return 0.2 * torch.randn(n, 1, generator=generator)

    def reward(self, states, actions, next_states):
        return -next_states[:, 0].abs()

    def is_terminal(self, next_states):
        return next_states[:, 0].abs() > self.bound

    def heuristic_value(self, states):
        return -states[:, 0].abs() / (1 - self.discount)


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(
    sims=st.integers(1, 48),
    iterations=st.integers(1, 5),
    depth=st.integers(1, 4),
    k_o=st.floats(0.5, 3.0),
    alpha_o=st.floats(0.1, 0.9),
    k_a=st.floats(0.5, 4.0),
    alpha_a=st.floats(0.0, 1.0),
    leaf_estimate=st.sampled_from(LEAF_ESTIMATES),
    partial_value=st.sampled_from(["leaf", "soft"]),
    bound=st.sampled_from([math.inf, 0.3]),
    seed=st.integers(0, 2**31 - 1),
)
def test_tree_visits_are_conserved(sims, iterations, depth, k_o, alpha_o, k_a, alpha_a, leaf_estimate, partial_value,
                                   bound, seed):
    config = voila.VOPPConfig(
        num_parallel_sims=sims, max_depth=depth, depth_beta=depth, simulations=sims * iterations, k_o=k_o,
        alpha_o=alpha_o, k_a=k_a, alpha_a=alpha_a, leaf_estimate=leaf_estimate, partial_value=partial_value,
        seed=seed, dtype=torch.float64,
    )
    task = LineTask(bound)
    planner = voila.VOPP(task, NoisyLine(), config)
    belief = ParticleBelief(task.sample_initial_states(16, torch.Generator().manual_seed(seed)).double())
    _, info = planner.plan(belief, 60.0)
    tree = planner.tree
    rows = slice(ROOT, tree.num_nodes)
    visits, action_visits = tree["visits"][rows], tree["action_visits"][rows]
    simulations = sims * iterations
    assert info["simulations"] == simulations and info["tree_nodes"] == tree.num_nodes - 1
    assert info["action_nodes"] == int((action_visits > 0).sum())

    # Every root simulation takes an action; no node passes on more simulations than reached it.
    assert float(visits[0]) == simulations and float(action_visits[0].sum()) == simulations
    taken = action_visits.sum(dim=1)
    assert bool((taken <= visits).all())
    assert torch.equal(visits, visits.round()) and torch.equal(action_visits, action_visits.round())

    # Each belief node below the root is the child of exactly one action node, its parent.
    flat_ids, children = [], []
    in_use = tree.num_nodes * tree.num_actions  # rows past num_nodes hold stale (or no) values
    for flat_id in torch.nonzero(tree.flat("num_children")[:in_use]).squeeze(1).tolist():
        start, count = int(tree.flat("child_start")[flat_id]), int(tree.flat("num_children")[flat_id])
        block = tree.child_pool[start : start + count].tolist()
        children += block
        flat_ids += [flat_id] * count
    assert sorted(children) == list(range(ROOT + 1, tree.num_nodes))
    assert tree["parent"][children].tolist() == flat_ids

    # An action node passes every simulation on to its children but those that end there; a
    # simulation ends once, at its last node, where no episode ends.
    arrived = torch.zeros(in_use, dtype=torch.float64)
    arrived.index_add_(0, torch.tensor(flat_ids, dtype=torch.long), tree["visits"][children])
    through = tree.flat("action_visits")[:in_use]
    assert bool((arrived <= through).all())
    if bound == math.inf:
        assert torch.equal(arrived, through)
        assert float((visits - taken).sum()) == simulations
