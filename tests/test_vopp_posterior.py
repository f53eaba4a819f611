"""VOPP's resampling at an observation branch gives the branch the posterior b(s' | b, a, o).

With one action the tree's shape does not depend on the heuristic (given the seed), and with
``leaf_estimate="mean"`` a branch's leaf estimate is the mean of the heuristic over the states that
arrived at it. Two plans with heuristics s and s^2 therefore give each depth-1 branch the mean and
variance of its arrivals, compared here with the exact posterior given the branch's observation:

- a 1-D linear-Gaussian step (the Kalman update; computed exactly for the particle root belief,
  a mixture over its particles), for a moderately informative and a sharp observation;
- Tiger's belief update after LISTEN (a listen-only variant of ``test_vopp``'s Tiger).

Arrivals at a branch are correlated: joiners of one iteration share the branch's reference state
and the reference moves one step per iteration (``VOPP._resample``), so per-branch tolerances use
an effective count n / F, with F the variance inflation measured over seeds (quoted at each
constant). Pooled statistics over many branches (mean variance ratio, shrinkage toward the prior)
are where a biased sampler shows: the previous resampling (the opening state as a fixed candidate,
group candidates weighted by their share of the group) shrinks toward the prior and overstates the
variance (moderate case) or copies the opening state and understates it (sharp case).
"""

from __future__ import annotations

import math

import pytest
import torch

import voila
from test_vopp import HEAR_CORRECT, TigerTask, TigerWorld, tiger_belief
from voila.belief import ParticleBelief
from voila.planning.tree import ROOT
from voila.pomdp import Task, WorldModel

# --- helpers ----------------------------------------------------------------------------------


def depth_one_branches(planner: voila.VOPP) -> torch.Tensor:
    """The children of the root's only action node (the depth-1 observation branches) that hold an
    observation: those a simulation joined (a branch only its opening simulation reached has none)."""
    tree = planner.tree
    start, count = int(tree["child_start"][ROOT, 0]), int(tree["num_children"][ROOT, 0])
    branches = tree.child_pool[start : start + count].clone()
    assert bool((tree["parent"].index_select(0, branches) == ROOT * planner.num_actions).all())
    observed = tree["observed"].index_select(0, branches)
    assert torch.equal(observed, tree["visits"].index_select(0, branches) > 1)
    return branches[observed]


def plan_branches(task: Task, world: WorldModel, belief: ParticleBelief, config: voila.VOPPConfig):
    """Plan once; per depth-1 branch: arrivals [C], observation [C, *obs_shape], mean leaf value [C]."""
    planner = voila.VOPP(task, world, config)
    planner.plan(belief, time_budget_s=60.0)  # the fixed budget stops it; the time budget is ignored
    branches = depth_one_branches(planner)
    tree = planner.tree
    return (
        tree["visits"].index_select(0, branches).clone(),
        tree["obs"].index_select(0, branches).clone(),
        tree.leaf_estimate(branches).double().clone(),
    )


def depth_one_config(seed: int, batch: int, sims: int, **kw) -> voila.VOPPConfig:
    return voila.VOPPConfig(
        max_depth=1, depth_beta=1, num_parallel_sims=batch, simulations=sims, seed=seed, leaf_estimate="mean", **kw
    )


# --- 1-D linear-Gaussian step -----------------------------------------------------------------
M0, P0, Q = 0.5, 1.0, 0.5  # root belief N(M0, P0^2); s' = s + N(0, Q^2); o = s' + N(0, r^2)
ROOT_PARTICLES = 4096
MIN_ARRIVALS = 200
TYPICAL = 2.0  # per-branch checks for observations within 2 predictive sd of the predictive mean


class LinearGaussianWorld(WorldModel):
    state_dim = 1
    obs_shape = (1,)
    num_actions = 1

    def __init__(self, r: float):
        self.r = r

    def sample_next_states(self, states, actions, generator=None):
        return states + Q * torch.randn(states.shape, generator=generator, dtype=states.dtype)

    def sample_observations(self, next_states, actions, generator=None):
        return next_states + self.r * torch.randn(next_states.shape, generator=generator, dtype=next_states.dtype)

    def log_likelihood(self, next_states, actions, observations):
        return -0.5 * ((observations[:, 0] - next_states[:, 0]) / self.r) ** 2  # unnormalised


class LinearGaussianContextWorld(LinearGaussianWorld):
    """The same model with its likelihood read from a context (s' itself), never from the states
    passed to it: a context that did not travel with its state would score the wrong one."""

    def likelihood_context(self, next_states, actions):
        return next_states.to(torch.float32)

    def context_log_likelihood(self, next_states, actions, latents, context):
        return -0.5 * ((latents[:, 0] - context[:, 0].double()) / self.r) ** 2


class PowerTask(Task):
    """No reward, no terminal states; the heuristic is s^power (leaf means: raw moments)."""

    discount = 0.95
    max_steps = 10
    num_actions = 1

    def __init__(self, power: int):
        self.power = power

    def sample_initial_states(self, n, generator=None, device=None):
        return torch.full((n, 1), M0)

    def reward(self, states, actions, next_states):
        return torch.zeros(states.shape[0], dtype=states.dtype)

    def is_terminal(self, next_states):
        return torch.zeros(next_states.shape[0], dtype=torch.bool)

    def heuristic_value(self, states):
        return states[:, 0] ** self.power


def root_particles() -> torch.Tensor:
    g = torch.Generator().manual_seed(12345)
    return M0 + P0 * torch.randn(ROOT_PARTICLES, 1, generator=g, dtype=torch.float64)


def exact_posterior(particles: torch.Tensor, o: float, r: float) -> tuple[float, float]:
    """Mean and variance of b(s' | b, a, o) for the particle belief b: a mixture over the particles
    s_i weighted by N(o; s_i, Q^2 + r^2), each component N(s_i + G (o - s_i), G r^2), G = Q^2 / (Q^2 + r^2)."""
    s = particles[:, 0]
    w = torch.softmax(-0.5 * (o - s) ** 2 / (Q**2 + r**2), dim=0)
    gain = Q**2 / (Q**2 + r**2)
    mu = s + gain * (o - s)
    mean = float((w * mu).sum())
    return mean, float((w * (mu - mean) ** 2).sum()) + gain * r**2


def kalman_posterior(o: float, r: float) -> tuple[float, float]:
    prior_var = P0**2 + Q**2
    gain = prior_var / (prior_var + r**2)
    return M0 + gain * (o - M0), (1 - gain) * prior_var


def gaussian_branches(r: float, seeds, batch: int, sims: int, num_candidates: int = 4,
                      world=LinearGaussianWorld) -> list[dict]:
    """Every depth-1 branch with >= MIN_ARRIVALS arrivals, over ``seeds``: arrivals, observation,
    the exact posterior's mean and variance, the arrivals' mean and variance."""
    particles = root_particles()
    belief = ParticleBelief(particles)
    rows = []
    for seed in seeds:
        config = depth_one_config(seed, batch, sims, num_candidates=num_candidates, dtype=torch.float64)
        visits, obs, mean = plan_branches(PowerTask(1), world(r), belief, config)
        visits2, obs2, second = plan_branches(PowerTask(2), world(r), belief, config)
        assert torch.equal(visits, visits2) and torch.equal(obs, obs2), "the tree depends on the heuristic"
        for n, o, m, m2 in zip(visits.tolist(), obs[:, 0].tolist(), mean.tolist(), second.tolist()):
            if n < MIN_ARRIVALS:
                continue
            post_mean, post_var = exact_posterior(particles, o, r)
            kalman_mean, kalman_var = kalman_posterior(o, r)
            # The particle root is N(M0, P0^2) up to sampling: its posterior is Kalman's, nearly.
            assert abs(post_mean - kalman_mean) < 0.1 * math.sqrt(kalman_var) and abs(post_var / kalman_var - 1) < 0.1
            rows.append(dict(n=n, o=o, post_mean=post_mean, post_var=post_var, mean=m, var=m2 - m * m))
    return rows


def summarise(rows: list[dict], r: float) -> dict:
    """Per-branch normalised errors and the pooled statistics of the typical branches."""
    predictive_sd = math.sqrt(P0**2 + Q**2 + r**2)
    typical = [x for x in rows if abs(x["o"] - M0) <= TYPICAL * predictive_sd]
    for x in rows:
        x["err"] = (x["mean"] - x["post_mean"]) / math.sqrt(x["post_var"])  # in posterior sd
        x["var_ratio"] = x["var"] / x["post_var"]
        # > 0: the arrivals' mean lies beyond the posterior's, away from the prior; < 0: shrunk toward it
        x["toward_obs"] = x["err"] * math.copysign(1.0, x["o"] - M0)
    return dict(
        typical=typical,
        mean_var_ratio=sum(x["var_ratio"] for x in typical) / len(typical),
        mean_toward_obs=sum(x["toward_obs"] for x in typical) / len(typical),
        rms_err=math.sqrt(sum(x["err"] ** 2 for x in typical) / len(typical)),
    )


def check_branches(stats: dict, inflation: float) -> None:
    """Each typical branch: mean within 5 effective sd of the posterior mean (sd_post sqrt(F / n)),
    variance ratio within 5 effective sd of 1 (sqrt(2 F / n), the spread of a sample variance)."""
    for x in stats["typical"]:
        n_eff = x["n"] / inflation
        assert abs(x["err"]) <= 5 / math.sqrt(n_eff), x
        assert abs(x["var_ratio"] - 1) <= 5 * math.sqrt(2 / n_eff), x


# 6 seeds x 4096 simulations in batches of 16 (256 iterations: the reference moves once per
# iteration): about 7 branches a seed with >= 200 arrivals (~520 each), ~40 typical branches.
GAUSS_SEEDS, GAUSS_BATCH, GAUSS_SIMS = range(6), 16, 4096


def test_moderate_observation_branches_hold_the_kalman_posterior():
    """r = 1, prior predictive sd 1.12: K = 0.56, posterior sd 0.75.

    Measured over 20 seeds (150 typical branches, same batch and budget): the arrivals' variance
    inflation F (mean squared z of the mean, n / F the effective count) is 2.1 for |o - M0| < 1
    predictive sd and 4.5 between 1 and 2 sd; the variance ratio 1.015 on average (0.81 - 1.37),
    mean shrinkage -0.004 posterior sd. Over ten other windows of 6 seeds (100 - 159): worst
    branch at 0.67 of its tolerance, mean variance ratio 0.99 - 1.02, shrinkage -0.04 - +0.01, rms
    error 0.065 - 0.105. The previous resampling: F 24, per-window worst branch at 0.66 - 1.67 of
    its tolerance, mean variance ratio 1.10 - 1.19, shrinkage -0.09 - -0.16, rms error 0.15 - 0.28.
    """
    r = 1.0
    stats = summarise(gaussian_branches(r, GAUSS_SEEDS, GAUSS_BATCH, GAUSS_SIMS), r)
    assert len(stats["typical"]) >= 30
    check_branches(stats, inflation=8.0)
    assert abs(stats["mean_var_ratio"] - 1) < 0.06, stats["mean_var_ratio"]
    assert abs(stats["mean_toward_obs"]) < 0.06, stats["mean_toward_obs"]
    assert stats["rms_err"] < 0.13, stats["rms_err"]


def test_a_likelihood_context_travels_with_its_state():
    """The moderate case's checks with the likelihood read from contexts only (the branch
    reference's kept in the tree and moved with it, the successors' computed per level)."""
    r = 1.0
    stats = summarise(gaussian_branches(r, GAUSS_SEEDS, GAUSS_BATCH, GAUSS_SIMS, world=LinearGaussianContextWorld), r)
    assert len(stats["typical"]) >= 30
    check_branches(stats, inflation=8.0)
    assert abs(stats["mean_var_ratio"] - 1) < 0.06, stats["mean_var_ratio"]
    assert abs(stats["mean_toward_obs"]) < 0.06, stats["mean_toward_obs"]
    assert stats["rms_err"] < 0.13, stats["rms_err"]


def test_sharp_observation_branches_hold_the_posterior_on_average():
    """r = 0.05 against a predictive sd of 1.12: posterior sd 0.05.

    A K = 4 candidate set rarely holds a predictive draw as likely as the reference (about 6% each),
    so the reference moves rarely and a branch's arrivals are strongly correlated: measured over
    20 seeds, F = 45 (an effective count of about 10 per branch), rms error 0.32 posterior sd,
    variance ratio 0.98 on average but 0.02 - 3.6 per branch; over ten windows of 6 seeds
    (100 - 159) the mean variance ratio is 0.78 - 1.00 (0.9 typical: a sample variance of ~10
    effective draws runs low), rms error 0.27 - 0.39, shrinkage -0.06 - +0.06. What holds: no
    shrinkage and nearly the right spread on average; a single branch is not the posterior to
    better than about a third of its sd. The previous resampling copies the opening state: F 300,
    mean variance ratio 0.34 - 0.52, rms error 0.66 - 0.89 posterior sd.
    """
    r = 0.05
    stats = summarise(gaussian_branches(r, GAUSS_SEEDS, GAUSS_BATCH, GAUSS_SIMS), r)
    assert len(stats["typical"]) >= 30
    for x in stats["typical"]:  # loose: the effective count is about 10
        assert abs(x["err"]) <= 5 / math.sqrt(x["n"] / 100.0), x
    assert 0.65 < stats["mean_var_ratio"] < 1.35, stats["mean_var_ratio"]
    assert abs(stats["mean_toward_obs"]) < 0.12, stats["mean_toward_obs"]
    assert stats["rms_err"] < 0.5, stats["rms_err"]


# --- Tiger: the belief update after LISTEN ---------------------------------------------------
class ListenOnlyTiger(TigerWorld):
    num_actions = 1  # action 0 is LISTEN


class ListenOnlyTigerTask(TigerTask):
    num_actions = 1

    def heuristic_value(self, states):
        return states[:, 0]  # 1 where the tiger is right: a branch's leaf mean is its tiger-right share


def tiger_right_posterior(p_left: float, heard_right: bool) -> float:
    """P(tiger right | heard) after LISTEN from P(tiger left) = p_left."""
    like_right = HEAR_CORRECT if heard_right else 1 - HEAR_CORRECT
    right = (1 - p_left) * like_right
    return right / (right + p_left * (1 - like_right))


def tiger_branches(p_left: float, seeds) -> list[tuple[float, bool, float]]:
    """(arrivals, heard right, tiger-right share of the arrivals) per depth-1 branch over seeds."""
    rows = []
    for seed in seeds:
        config = depth_one_config(seed, batch=64, sims=8192)
        visits, obs, share = plan_branches(ListenOnlyTigerTask(), ListenOnlyTiger(), tiger_belief(p_left), config)
        rows += [(n, o == 1.0, f) for n, o, f in zip(visits.tolist(), obs[:, 0].tolist(), share.tolist())]
    return rows


TIGER_SEEDS = range(4)


@pytest.mark.parametrize("p_left", [0.5, 0.3])
def test_tiger_listen_branches_hold_the_belief_update(p_left):
    """Each branch's tiger-right share within 5 effective binomial sd of the exact update.

    Measured over 20 seeds (180 branches with >= 200 arrivals, ~900 each): z of the share has rms
    2.0 (p 0.5, before the root states were shuffled) and 1.4 (p 0.3), max 6.8; with
    F = 3 the worst branch of each of ten windows of 4 seeds (100 - 139) sits at 0.26 - 0.81 of its
    tolerance. The previous resampling: z rms 7.7 and 6.2, worst branch at 1.19 - 1.69 of the
    tolerance in every window (pooled p 0.5: 0.762 for 0.850 after "right", 0.258 for 0.150 after
    "left"; p 0.3: 0.475 for 0.292 after "left").
    """
    rows = [x for x in tiger_branches(p_left, TIGER_SEEDS) if x[0] >= MIN_ARRIVALS]
    assert len(rows) >= 30
    assert any(not heard_right for _, heard_right, _ in rows), "no branch heard 'left'"
    inflation = 3.0
    for n, heard_right, share in rows:
        exact = tiger_right_posterior(p_left, heard_right)
        assert abs(share - exact) <= 5 * math.sqrt(inflation * exact * (1 - exact) / n), (n, heard_right, share, exact)


def test_tiger_listen_branches_pooled_hold_the_belief_update():
    """All arrivals after one observation, pooled over branches and seeds, within 4 effective sd."""
    p_left = 0.5
    rows = tiger_branches(p_left, range(8))
    for heard in (False, True):
        n = sum(x[0] for x in rows if x[1] == heard)
        share = sum(x[0] * x[2] for x in rows if x[1] == heard) / n
        exact = tiger_right_posterior(p_left, heard)
        assert abs(share - exact) <= 4 * math.sqrt(2.0 * exact * (1 - exact) / n), (heard, n, share, exact)


def test_tiger_branch_observations_follow_the_predictive():
    """At P(tiger left) = 0.5 half the LISTEN branches should have heard 'right'."""
    rows = tiger_branches(0.5, range(5))
    heard_right = sum(x[1] for x in rows) / len(rows)
    assert abs(heard_right - 0.5) < 0.2, (heard_right, len(rows))
