"""Weighted particle beliefs and the SIR (sequential importance resampling) filter.

``ParticleBelief.update`` is literally predict, reweight, resample:
1. predict: s'_i ~ T(s_i, a) with the world model's transition sampler (f_T when learned);
2. reweight: log w_i <- log w_i + log Z(s'_i, a, o) / lambda (the learned l when learned), o encoded
   once into the model's latent x (``WorldModel.encode_observations``) and scored with
   ``latent_log_likelihood``, as the planner scores its branches;
3. resample (low-variance / systematic) when the effective sample size falls below
   ``resample_threshold * N``, then optionally roughen (Gordon et al. 1993): add Gaussian
   jitter of std ``roughening * E_j * N^(-1/S)`` to dimension j, E_j the particles' range in
   that dimension. Roughening keeps duplicate particles of deterministic models apart, which
   guards against impoverishment (all particles copies of a few, possibly wrong, ones). Only
   ``continuous``, ``angle`` and ``parameter`` dimensions are jittered
   (``voila.problems.STATE_KINDS``); ``static`` and ``categorical`` ones keep their values, and
   angles are wrapped into [-pi, pi). A ``parameter`` dimension (an unknown constant, which the
   transition never moves) also gets N(0, ``parameter_jitter``^2) on top, in its own units: once a
   sharp sensor has collapsed the belief onto one value the range-scaled jitter is zero, and
   without this the belief over the constant could never move again.

Progressive correction (``max_stages > 0``; Musso, Oudjane and Le Gland 2001): where the full
likelihood would leave the effective sample size below ``resample_threshold * N`` (a sensor far
sharper than the spread of the predicted particles, so that one particle, rarely near the truth,
takes all the weight), the likelihood is applied in tempered stages instead. Each stage applies
the largest share delta of the remaining exponent 1/lambda that keeps the ESS at the threshold
(found by bisection), resamples, moves the particles by a Liu-West kernel and scores them
afresh; the particles climb towards the likelihood's peak stage by stage. The kernel (Liu and
West 2001) shrinks each jittered dimension towards its weighted mean and adds Gaussian noise,
x <- a x + (1 - a) mean + h sd eps with a = sqrt(1 - h^2), h = ``stage_bandwidth``: it keeps the
weighted mean and variance, so dimensions the sensor does not see (a box out of view) neither
drift nor widen from stage to stage, as the range-scaled roughening would make them. Whatever
is left after ``max_stages`` stages is applied at once, so the final weights are always the full
posterior weights of the particles the stages arrived at. Each stage costs one likelihood
evaluation of the N particles. The particles are then resampled, and their ``static`` and
``categorical`` dimensions (which no kernel moves) take one Metropolis-Hastings step: each
proposes the values of a random predicted particle (the update's prior over them) and keeps
them with probability min(1, exp((l' - l) / lambda)). Without it, an early stage, scoring
particles whose pose is still off, favours whichever hidden value best excuses the misfit (an
asset where a wall should be), and the other value dies out for good although the full
likelihood does not tell them apart; the step costs one more likelihood evaluation.

Static floor (``static_floor > 0``): a hidden constant whose true value every particle has lost
(an asset location ruled out by a misleading reading) would never come back, since no kernel moves
``static`` dimensions. After each resampling, a random ``static_floor`` share of the particles
proposes the ``static`` values of a random draw of b_0 (``ParticleBelief.prior``) and keeps them
with probability min(1, exp((l' - l) / lambda)) against the reading just filtered: a Metropolis
step whose target, for that share, is b_0 over the static values weighed by this reading alone
(the earlier readings are forgotten there, which is what lets a lost value come back). The floor
brings back values the reading supports and leaves the particles alone where it does not
(redrawing unconditionally would put particles on hypotheses the sensor has just ruled out). It
costs two likelihood evaluations of that share.

Non-termination: after a step that did not end the episode (``update(..., terminal=task.is_terminal)``),
the particles whose successor the task calls terminal (a collision, a goal reached) are impossible:
the exact update conditions on the episode going on as it does on o, and here they score -inf in
every evaluation of the likelihood the update makes. A robot that walked on unharmed is not next to
the wall it walked towards.

Recovery: if after reweighting no particle has a finite weight (every log-likelihood is -inf or
NaN: the observation is impossible under every particle), the filter keeps the predicted
particles with their prior weights (the observation is ignored for this step) and reports
``recovered=True`` in ``belief.info``. NaN log-likelihoods of single particles count as -inf.
No NaN ever leaves the filter.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from voila.options import check_kinds
from voila.pomdp import CompositeWorldModel, WorldModel, check_observations, check_states


@dataclass(frozen=True)
class FilterConfig:
    """Parameters of the SIR update."""

    lam: float = 1.0  # lambda: temperature dividing log-likelihoods (larger -> flatter weights)
    resample_threshold: float = 0.5  # resample when ESS < threshold * N (above 1: at every update)
    roughening: float = 0.2  # K of the post-resampling jitter K * range * N^(-1/S); 0 disables
    parameter_jitter: float = 0.0  # sd added to "parameter" dimensions after resampling, in their units
    max_stages: int = 0  # progressive correction: at most this many tempered stages where the full likelihood would collapse the ESS (0: plain SIR)
    stage_bandwidth: float = 0.3  # h of the Liu-West move after each stage: noise sd h x the weighted sd, in (0, 1)
    static_floor: float = 0.0  # share of particles that propose "static" values of the belief's prior after each resampling, kept by a Metropolis test against the reading, in [0, 1): no hypothesis of b_0 is lost for good

    def __post_init__(self):
        check_kinds(self)
        if self.max_stages < 0:
            raise ValueError(f"max_stages must be >= 0 (0: plain SIR), got {self.max_stages}")
        if not 0 < self.stage_bandwidth < 1:
            raise ValueError(f"stage_bandwidth must be in (0, 1), got {self.stage_bandwidth}")
        if not 0 <= self.static_floor < 1:
            raise ValueError(f"static_floor must be in [0, 1) (a share of the particles), got {self.static_floor}")


class ParticleBelief:
    """A belief as N weighted particles: ``particles [N, S]``, ``log_weights [N]`` (normalised).

    ``info`` holds what the last update did: ``ess`` (before resampling), ``resampled``,
    ``recovered``, ``max_log_likelihood``. ``state_kinds`` (one of ``voila.problems.STATE_KINDS``
    per dimension, default all ``continuous``) says which dimensions the roughening jitters.
    ``prior [M, S]``: draws of b_0 (``Problem.initial_belief`` keeps its particles), whose
    ``static`` values ``FilterConfig.static_floor`` proposes from; carried through every update.
    """

    def __init__(self, particles: torch.Tensor, log_weights: torch.Tensor | None = None, info: dict | None = None,
                 state_kinds: tuple[str, ...] | None = None, prior: torch.Tensor | None = None):
        if not isinstance(particles, torch.Tensor) or particles.ndim != 2:
            shape = list(particles.shape) if isinstance(particles, torch.Tensor) else type(particles).__name__
            raise ValueError(f"particles must be a float tensor of shape [N, S], got {shape}")
        check_states(particles, particles.shape[1], "particles")
        n = particles.shape[0]
        if n == 0:
            raise ValueError("a ParticleBelief needs at least one particle, got 0")
        if log_weights is None:
            log_weights = torch.full((n,), -math.log(n), dtype=particles.dtype, device=particles.device)
        else:
            if not isinstance(log_weights, torch.Tensor) or not log_weights.is_floating_point():
                raise TypeError("log_weights must be a float torch.Tensor of shape [N]")
            if list(log_weights.shape) != [n]:
                raise ValueError(f"log_weights must have shape [{n}] (one per particle), got {list(log_weights.shape)}")
            if log_weights.device != particles.device:
                raise ValueError(f"log_weights are on {log_weights.device} but particles on {particles.device}")
            if bool(torch.isnan(log_weights).any()) or bool(torch.isposinf(log_weights).any()):
                raise ValueError("log_weights contain NaN or +inf")
            total = torch.logsumexp(log_weights, dim=0)
            if not bool(torch.isfinite(total)):
                raise ValueError("every log-weight is -inf: at least one particle needs a positive weight")
            log_weights = log_weights - total
        if state_kinds is not None and len(state_kinds) != particles.shape[1]:
            raise ValueError(f"state_kinds has {len(state_kinds)} entries for {particles.shape[1]} state dimensions")
        if prior is not None and (prior.ndim != 2 or prior.shape[1] != particles.shape[1] or prior.shape[0] == 0):
            raise ValueError(f"prior must be b_0's draws of shape [M, {particles.shape[1]}], got {list(prior.shape)}")
        if prior is not None and not bool(torch.isfinite(prior).all()):
            raise ValueError("prior (b_0's draws) contains NaN or inf")
        self.particles = particles
        self.log_weights = log_weights
        self.info = dict(info or {})
        self.state_kinds = tuple(state_kinds) if state_kinds is not None else None
        self.prior = prior

    @property
    def num_particles(self) -> int:
        return self.particles.shape[0]

    @property
    def weights(self) -> torch.Tensor:
        """Normalised weights ``[N]``."""
        return self.log_weights.exp()

    def effective_sample_size(self) -> float:
        """ESS = 1 / sum_i w_i^2."""
        return float(1.0 / (self.weights**2).sum())

    def mean(self) -> torch.Tensor:
        """Weighted mean state ``[S]``."""
        return (self.weights[:, None] * self.particles).sum(dim=0)

    def std(self) -> torch.Tensor:
        """Weighted standard deviation per state dimension ``[S]``."""
        centred = self.particles - self.mean()
        return ((self.weights[:, None] * centred**2).sum(dim=0)).sqrt()

    def error(self, state: torch.Tensor) -> torch.Tensor:
        """How far the belief's mean is from a true ``state [S]``, per dimension: ``-> [S]``
        (angles: the circular mean, the difference wrapped)."""
        S = self.particles.shape[1]
        if not isinstance(state, torch.Tensor) or state.shape != (S,) or not bool(torch.isfinite(state).all()):
            got = list(state.shape) if isinstance(state, torch.Tensor) else type(state).__name__
            raise ValueError(f"the true state must be a finite tensor [{S}] (one state of this belief's dimensions), got {got}")
        kinds = self.state_kinds or ("continuous",) * S
        mean = weighted_mean(self.particles, self.weights[:, None], kinds)
        diff = mean - state.to(self.particles)
        angles = [j for j, kind in enumerate(kinds) if kind == "angle"]
        if angles:
            diff[angles] = wrap_angle(diff[angles])
        return diff.abs()

    def summary(self) -> dict:
        """Plain-Python summary for logs: mean, std, ESS, number of particles."""
        return {
            "mean": self.mean().tolist(),
            "std": self.std().tolist(),
            "ess": self.effective_sample_size(),
            "num_particles": self.num_particles,
        }

    def sample(self, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """n states drawn with replacement by weight (low-variance): ``-> [n, S]``."""
        return self.particles[systematic_resample(self.log_weights, n, generator)]

    def to(self, device: torch.device | str) -> ParticleBelief:
        prior = None if self.prior is None else self.prior.to(device)
        return ParticleBelief(self.particles.to(device), self.log_weights.to(device), self.info, self.state_kinds, prior)

    def update(
        self,
        world_model: WorldModel,
        action: int,
        observation: torch.Tensor,
        config: FilterConfig = FilterConfig(),
        generator: torch.Generator | None = None,
        terminal: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> ParticleBelief:
        """The SIR update b' = tau(b, a, o) (see the module docstring): returns a new belief.

        ``observation`` is one observation ``[*obs_shape]`` (or ``[1, *obs_shape]``). ``terminal``:
        the task's termination test ``[N, S] -> bool [N]`` (``Task.is_terminal``), given where the
        step did not end the episode: that is evidence as the observation is, and particles whose
        successor would have ended it get weight 0 (module docstring, "Non-termination").
        """
        self._check_action(world_model, action)
        actions = torch.full((self.num_particles,), int(action), dtype=torch.long, device=self.particles.device)
        predicted = world_model.sample_next_states(self.particles, actions, generator=generator)
        if terminal is not None:
            if not callable(terminal):
                raise TypeError(f"terminal must be the task's termination test (Task.is_terminal), got {type(terminal).__name__}")
            world_model = _Ongoing(world_model, terminal)
        return self._correct(world_model, predicted, actions, observation, config, generator)

    def observe(
        self,
        world_model: WorldModel,
        action: int,
        observation: torch.Tensor,
        config: FilterConfig = FilterConfig(),
        generator: torch.Generator | None = None,
    ) -> ParticleBelief:
        """Reweight (and resample) by an observation of the current states, without a
        transition: the update by o_0, the reading the simulator's reset takes with ``action``
        (its null action). Same arguments and result as :meth:`update`."""
        self._check_action(world_model, action)
        actions = torch.full((self.num_particles,), int(action), dtype=torch.long, device=self.particles.device)
        return self._correct(world_model, self.particles, actions, observation, config, generator)

    @staticmethod
    def _check_action(world_model: WorldModel, action: int) -> None:
        if not 0 <= int(action) < world_model.num_actions:
            raise ValueError(f"action {action} is outside the valid range 0..{world_model.num_actions - 1}")

    def _correct(self, world_model, predicted, actions, observation, config, generator) -> ParticleBelief:
        """Reweight ``predicted [N, S]`` by ``observation`` and resample (steps 2 and 3)."""
        n = self.num_particles
        if config.lam <= 0:
            raise ValueError(f"lambda must be > 0, got {config.lam}")
        obs_shape = tuple(world_model.obs_shape)
        if not isinstance(observation, torch.Tensor):
            raise TypeError(f"observation must be a torch.Tensor of shape {list(obs_shape)}")
        if tuple(observation.shape) == obs_shape:
            observation = observation[None]
        check_observations(observation, obs_shape, 1, "observation")
        # encoded once (WorldModel.encode_observations), then scored against every particle
        latent = world_model.encode_observations(observation.to(self.particles.device), actions[:1])
        latents = latent.expand(n, *latent.shape[1:])
        scores = _scores(world_model, predicted, actions, latents, self.log_weights.dtype)
        max_log_likelihood = float(scores.max())
        log_lik = _centred(scores)
        log_weights = _normalised(self.log_weights + log_lik / config.lam)
        recovered = not bool(torch.isfinite(log_weights).any())
        log_weights = self.log_weights if recovered else log_weights
        ess = _ess(log_weights)
        stages, target = 0, config.resample_threshold * n
        if config.max_stages > 0 and not recovered and ess < target:
            staged, log_weights, stages, scores = self._progressive(
                world_model, predicted, actions, latents, scores, config, target, generator)
            ess = _ess(log_weights)
            chosen = systematic_resample(log_weights, n, generator)
            staged = self._static_move(world_model, staged[chosen], scores[chosen], predicted, actions, latents,
                                       config.lam, generator)
            predicted, resampled = self._roughened(staged, config, generator), True
            log_weights = torch.full_like(log_weights, -math.log(n))
        else:
            resampled = ess < target
            if resampled:
                predicted = self._move(predicted, log_weights, config, generator)
                log_weights = torch.full_like(log_weights, -math.log(n))
        if resampled:
            predicted = self._floored(world_model, predicted, actions, latents, config, generator)
        info = {"ess": ess, "resampled": resampled, "recovered": recovered, "max_log_likelihood": max_log_likelihood,
                "stages": stages}
        return ParticleBelief(predicted, log_weights, info, self.state_kinds, self.prior)

    def _floored(self, world_model, particles, actions, latents, config, generator) -> torch.Tensor:
        """``particles [N, S]`` (equally weighted) after a random ``static_floor`` share of them
        proposed the ``static`` values of random rows of the prior, each kept with probability
        min(1, exp((l' - l) / lambda)) against the reading (module docstring): ``-> [N, S]``."""
        static = [j for j, kind in enumerate(self.state_kinds or ()) if kind == "static"]
        count = round(config.static_floor * particles.shape[0])
        if count == 0 or not static or self.prior is None:
            return particles
        chosen = torch.randperm(particles.shape[0], generator=generator, device=particles.device)[:count]
        current = particles[chosen]
        scores = _scores(world_model, current, actions[:count], latents[:count], self.log_weights.dtype)
        particles = particles.clone()
        particles[chosen] = _metropolis(world_model, current, scores, self.prior.to(particles.device, particles.dtype),
                                        static, actions[:count], latents[:count], config.lam, generator)
        return particles

    def _move(self, particles, log_weights, config, generator) -> torch.Tensor:
        """Resample ``particles [N, S]`` by ``log_weights [N]``, then roughen: ``-> [N, S]``."""
        return self._roughened(particles[systematic_resample(log_weights, particles.shape[0], generator)], config,
                               generator)

    def _roughened(self, particles, config, generator) -> torch.Tensor:
        if config.roughening > 0 or config.parameter_jitter > 0:
            particles = roughen(particles, config.roughening, self.state_kinds, generator, config.parameter_jitter)
        return particles

    def _static_move(self, world_model, particles, scores, donors, actions, latents, lam, generator) -> torch.Tensor:
        """One Metropolis-Hastings step on the ``static`` and ``categorical`` dimensions of
        ``particles [N, S]`` (log-likelihoods ``scores [N]``), against the posterior of the update
        (module docstring); the proposals come from ``donors [N, S]``, the update's predicted
        particles, whose static values are the update's prior. ``-> [N, S]``"""
        fixed = [j for j, kind in enumerate(self.state_kinds or ()) if kind in ("static", "categorical")]
        if not fixed:
            return particles
        return _metropolis(world_model, particles, scores, donors, fixed, actions, latents, lam, generator)

    def _progressive(self, world_model, particles, actions, latents, scores, config, target, generator):
        """Progressive correction (module docstring) of ``particles [N, S]`` with log-likelihoods
        ``scores [N]``: ``-> (particles [N, S], normalised log-weights [N], stages run, the
        particles' log-likelihoods [N])``."""
        log_weights, remaining = self.log_weights, 1.0  # share of log_lik / lambda still to apply
        log_lik = _centred(scores)
        for stage in range(config.max_stages):
            step = log_lik / config.lam
            if _ess(_normalised(log_weights + remaining * step)) >= target:
                break
            low, high = 0.0, remaining  # ESS(low) >= target > ESS(high)
            for _ in range(30):
                middle = 0.5 * (low + high)
                low, high = (middle, high) if _ess(_normalised(log_weights + middle * step)) >= target else (low, middle)
            delta = max(low, 1e-3 * remaining)  # at least a little progress where one step drops below target
            moved = liu_west_move(particles, _normalised(log_weights + delta * step), config.stage_bandwidth,
                                  self.state_kinds, generator)
            moved_scores = _scores(world_model, moved, actions, latents, log_weights.dtype)
            if not bool(torch.isfinite(moved_scores).any()):  # every moved particle impossible: stop at the last stage
                break
            particles, scores, log_lik = moved, moved_scores, _centred(moved_scores)
            log_weights = torch.full_like(log_weights, -math.log(particles.shape[0]))
            remaining -= delta
        else:
            stage = config.max_stages
        final = _normalised(log_weights + remaining * log_lik / config.lam)
        return particles, final, stage, scores


class _Ongoing(CompositeWorldModel):
    """``world_model`` with log-likelihood -inf at the successor states ``terminal [N, S] -> bool
    [N]`` calls terminal: the model of a step observed not to end the episode. Every score the
    update takes (the reweighting, progressive correction's stages, the Metropolis steps) sees it."""

    def __init__(self, world_model: WorldModel, terminal: Callable[[torch.Tensor], torch.Tensor]):
        super().__init__(world_model, world_model)
        self.terminal = terminal

    def log_likelihood(self, next_states, actions, observations):
        return self._masked(next_states, super().log_likelihood(next_states, actions, observations))

    def latent_log_likelihood(self, next_states, actions, latents):
        return self._masked(next_states, super().latent_log_likelihood(next_states, actions, latents))

    def context_log_likelihood(self, next_states, actions, latents, context):
        return self._masked(next_states, super().context_log_likelihood(next_states, actions, latents, context))

    def _masked(self, next_states: torch.Tensor, log_lik: torch.Tensor) -> torch.Tensor:
        ended = self.terminal(next_states)
        if not isinstance(ended, torch.Tensor) or ended.dtype != torch.bool or tuple(ended.shape) != tuple(log_lik.shape):
            got = f"{ended.dtype} {list(ended.shape)}" if isinstance(ended, torch.Tensor) else type(ended).__name__
            raise ValueError(f"terminal must map next_states [N, S] to a bool tensor [N] (Task.is_terminal), got {got} "
                             f"for N = {next_states.shape[0]}")
        return log_lik.masked_fill(ended, -math.inf)


def _metropolis(world_model, particles, scores, donors, columns, actions, latents, lam, generator) -> torch.Tensor:
    """One Metropolis-Hastings step of ``particles [K, S]`` (log-likelihoods ``scores [K]``) on
    dimensions ``columns``: each particle proposes those values of a random row of ``donors
    [M, S]`` and keeps them with probability min(1, exp((l' - l) / lambda)), l' the proposal's
    log-likelihood of ``latents``. ``-> [K, S]``"""
    k = particles.shape[0]
    donor = torch.randint(donors.shape[0], (k,), generator=generator, device=particles.device)
    proposed = particles.clone()
    proposed[:, columns] = donors[donor][:, columns]
    proposed_scores = _scores(world_model, proposed, actions, latents, scores.dtype)
    log_u = torch.log(torch.rand(k, generator=generator, device=particles.device, dtype=scores.dtype))
    accept = log_u < torch.nan_to_num((proposed_scores - scores) / lam, nan=-math.inf)
    return torch.where(accept[:, None], proposed, particles)


def _scores(world_model, particles, actions, latents, dtype) -> torch.Tensor:
    """The model's log-likelihoods of ``latents`` under ``particles [N, S]`` in ``dtype``, NaN and
    -inf as -inf: ``-> [N]``."""
    log_lik = world_model.latent_log_likelihood(particles, actions, latents).to(dtype)
    return torch.nan_to_num(log_lik, nan=-math.inf, posinf=torch.finfo(dtype).max, neginf=-math.inf)


def _centred(log_lik: torch.Tensor) -> torch.Tensor:
    """``log_lik [N]`` minus its largest finite entry (weights are shift-invariant; centring keeps
    large log-likelihoods exact)."""
    finite = torch.isfinite(log_lik)
    return log_lik - log_lik[finite].max() if bool(finite.any()) else log_lik


def _normalised(log_weights: torch.Tensor) -> torch.Tensor:
    """``log_weights [N]`` minus their log-sum-exp; all -inf where no weight is positive."""
    total = torch.logsumexp(log_weights, dim=0)
    return log_weights - total if bool(torch.isfinite(total)) else torch.full_like(log_weights, -math.inf)


def _ess(log_weights: torch.Tensor) -> float:
    """Effective sample size 1 / sum_i w_i^2 of normalised ``log_weights [N]`` (0 if all are -inf)."""
    squares = (log_weights.exp() ** 2).sum()
    return float(1.0 / squares) if float(squares) > 0 else 0.0


def roughen(particles: torch.Tensor, k: float, state_kinds: tuple[str, ...] | None = None,
            generator: torch.Generator | None = None, parameter_jitter: float = 0.0) -> torch.Tensor:
    """``particles [N, S]`` plus N(0, (k E_j N^(-1/S))^2) in every jittered dimension j (E_j the
    particles' range there), plus N(0, parameter_jitter^2) in ``parameter`` ones (see the module
    docstring): ``-> [N, S]``."""
    n, dims = particles.shape
    spread = particles.amax(dim=0) - particles.amin(dim=0)
    kinds = state_kinds or ("continuous",) * dims
    jittered = torch.tensor([kind in ("continuous", "angle", "parameter") for kind in kinds], device=particles.device)
    parameter = torch.tensor([kind == "parameter" for kind in kinds], device=particles.device).to(particles.dtype)
    scale = k * spread * jittered.to(particles.dtype) * n ** (-1.0 / max(int(jittered.sum()), 1))
    scale = torch.sqrt(scale**2 + (parameter_jitter * parameter) ** 2)
    noise = torch.randn(particles.shape, generator=generator, dtype=particles.dtype, device=particles.device)
    out = particles + scale * noise
    angles = [j for j, kind in enumerate(kinds) if kind == "angle"]
    if angles:
        out[:, angles] = wrap_angle(out[:, angles])
    return out


def liu_west_move(particles: torch.Tensor, log_weights: torch.Tensor, h: float,
                  state_kinds: tuple[str, ...] | None = None, generator: torch.Generator | None = None) -> torch.Tensor:
    """Resample ``particles [N, S]`` by ``log_weights [N]`` (normalised), then move every jittered
    dimension (``continuous``, ``angle``, ``parameter``) by the Liu-West kernel x <- a x + (1 - a)
    mean + h sd eps, a = sqrt(1 - h^2), mean and sd the weighted ones before resampling (angles:
    no shrinkage, noise h times the sd of the wrapped deviations from the circular mean, wrapped):
    ``-> [N, S]``."""
    n, dims = particles.shape
    kinds = state_kinds or ("continuous",) * dims
    weights = log_weights.exp().to(particles.dtype)[:, None]
    mean = weighted_mean(particles, weights, kinds)
    angles = [j for j, kind in enumerate(kinds) if kind == "angle"]
    deviations = particles - mean
    if angles:  # wrapped: a belief around +-pi is not spread over the circle
        deviations[:, angles] = wrap_angle(deviations[:, angles])
    sd = (weights * deviations**2).sum(dim=0).sqrt()
    moved = torch.tensor([kind in ("continuous", "angle", "parameter") for kind in kinds], device=particles.device)
    shrunk = torch.tensor([kind in ("continuous", "parameter") for kind in kinds], device=particles.device)
    a = torch.where(shrunk, math.sqrt(1 - h * h), 1.0).to(particles.dtype)
    chosen = particles[systematic_resample(log_weights, n, generator)]
    noise = torch.randn(chosen.shape, generator=generator, dtype=chosen.dtype, device=chosen.device)
    out = a * chosen + (1 - a) * mean + (h * sd * moved.to(chosen.dtype)) * noise
    if angles:
        out[:, angles] = wrap_angle(out[:, angles])
    return out


def weighted_mean(particles: torch.Tensor, weights: torch.Tensor, kinds: tuple[str, ...]) -> torch.Tensor:
    """The weighted mean ``[S]`` of ``particles [N, S]`` (``weights [N, 1]``, summing to 1), the
    circular mean on ``angle`` dimensions."""
    mean = (weights * particles).sum(dim=0)
    angles = [j for j, kind in enumerate(kinds) if kind == "angle"]
    if angles:
        mean[angles] = torch.atan2((weights * particles[:, angles].sin()).sum(dim=0),
                                   (weights * particles[:, angles].cos()).sum(dim=0))
    return mean


def wrap_angle(theta: torch.Tensor) -> torch.Tensor:
    """Angles in radians wrapped into [-pi, pi): any shape."""
    return torch.remainder(theta + math.pi, 2 * math.pi) - math.pi


def systematic_resample(log_weights: torch.Tensor, n: int, generator: torch.Generator | None = None) -> torch.Tensor:
    """Low-variance resampling: n indices into ``log_weights [N]`` -> ``[n]`` int64.

    One uniform offset u ~ U[0, 1/n); index i picks the particle whose cumulative weight first
    exceeds u + i / n.
    """
    weights = torch.softmax(log_weights.double(), dim=0)
    cumulative = torch.cumsum(weights, dim=0)
    cumulative[-1] = 1.0
    offset = torch.rand((), generator=generator, device=log_weights.device, dtype=torch.float64)
    positions = (offset + torch.arange(n, device=log_weights.device, dtype=torch.float64)) / n
    return torch.searchsorted(cumulative, positions, right=True).clamp(max=log_weights.shape[0] - 1)
