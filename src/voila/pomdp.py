"""The interfaces every problem, model and planner speaks, and their tensor conventions.

Everything batched has a leading dimension B and lives on the device of its inputs:
states are float tensors ``[B, S]``, actions int64 ``[B]`` (ids ``0 .. num_actions - 1``),
observations ``[B, *obs_shape]`` (float, or uint8 images). No method loops over B in Python.

A :class:`WorldModel` is the part that gets learned (T and Z of the POMDP); a :class:`Task` is
the part that is known (initial belief, reward, termination, discount). The simulator's true
world model and a learned one are interchangeable behind :class:`WorldModel`.

Input checks: the ``check_*`` functions raise a ``ValueError`` / ``TypeError`` that names what is
wrong. Shape and dtype checks are free; value checks (NaN, action range) read the tensor, so the
planner's inner loop switches them off with :func:`unchecked`.
"""

from __future__ import annotations

import abc
import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence

import torch

from voila.ops import astype, exp2

_VALUE_CHECKS = True


@contextlib.contextmanager
def unchecked() -> Iterator[None]:
    """Skip the value checks (NaN, action range) inside the block; shape checks stay on.

    Used by planners around their inner loop, where inputs are produced by trusted code and a
    value check would cost a read of the tensor (a device sync on CUDA) per call.
    """
    global _VALUE_CHECKS
    previous, _VALUE_CHECKS = _VALUE_CHECKS, False
    try:
        yield
    finally:
        _VALUE_CHECKS = previous


def check_states(states: torch.Tensor, state_dim: int, name: str = "states") -> None:
    """Check that ``states`` is a finite float tensor ``[B, state_dim]``."""
    if not isinstance(states, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape [B, {state_dim}], got {type(states).__name__}")
    if not states.is_floating_point():
        raise TypeError(f"{name} must be a float tensor, got dtype {states.dtype}")
    if states.ndim != 2 or states.shape[1] != state_dim:
        raise ValueError(f"{name} must have shape [B, {state_dim}], got {list(states.shape)}")
    if _VALUE_CHECKS and not bool(torch.isfinite(states).all()):
        raise ValueError(f"{name} contain NaN or infinite values; every state must be finite")


def check_actions(actions: torch.Tensor, num_actions: int, batch: int, name: str = "actions") -> None:
    """Check that ``actions`` is an integer tensor ``[batch]`` with ids in ``[0, num_actions)``."""
    if not isinstance(actions, torch.Tensor):
        raise TypeError(f"{name} must be an int64 torch.Tensor of shape [{batch}], got {type(actions).__name__}")
    if actions.dtype.is_floating_point or actions.dtype.is_complex or actions.dtype == torch.bool:
        raise TypeError(f"{name} must be an integer (int64) tensor of action ids, got dtype {actions.dtype}")
    if actions.ndim != 1 or actions.shape[0] != batch:
        raise ValueError(f"{name} must have shape [{batch}] (one id per state), got {list(actions.shape)}")
    if _VALUE_CHECKS and batch > 0:
        lo, hi = int(actions.min()), int(actions.max())
        if lo < 0 or hi >= num_actions:
            bad = lo if lo < 0 else hi
            raise ValueError(f"{name} contain id {bad}, outside the valid range 0..{num_actions - 1}")


def check_observations(
    observations: torch.Tensor, obs_shape: Sequence[int], batch: int, name: str = "observations"
) -> None:
    """Check that ``observations`` is ``[batch, *obs_shape]``, float without NaN, or uint8."""
    expected = [batch, *obs_shape]
    if not isinstance(observations, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape {expected}, got {type(observations).__name__}")
    if list(observations.shape) != expected:
        raise ValueError(f"{name} must have shape {expected}, got {list(observations.shape)}")
    if observations.dtype == torch.uint8:
        return
    if not observations.is_floating_point():
        raise TypeError(f"{name} must be a float (or uint8 image) tensor, got dtype {observations.dtype}")
    if _VALUE_CHECKS and bool(torch.isnan(observations).any()):
        raise ValueError(f"{name} contain NaN values")


def linear_view(state_dim: int, *rows: Mapping[int, float]) -> tuple[tuple[float, ...], ...]:
    """The matrix V ``[F, state_dim]`` of a linear view V s of the state, as rows of floats, from
    sparse rows: each a ``{state dimension: coefficient}`` mapping, e.g. ``{0: 1.0}`` for s[0] itself
    and ``{0: 1.0, 6: -1.0}`` for the difference s[0] - s[6]."""
    out = []
    for row in rows:
        bad = [d for d in row if not 0 <= d < state_dim]
        if bad:
            raise ValueError(f"a view row names state dimensions {bad}, outside 0..{state_dim - 1}")
        out.append(tuple(float(row.get(d, 0.0)) for d in range(state_dim)))
    return tuple(out)


def check_view(view: Sequence[Sequence[float]], state_dim: int, name: str = "view") -> None:
    """Check that ``view`` is a matrix ``[F, state_dim]`` (F >= 1 rows) of finite numbers, none of
    its rows all zero."""
    rows = [list(r) for r in view]
    if not rows or any(len(r) != state_dim for r in rows):
        raise ValueError(f"{name} must be F >= 1 rows of {state_dim} coefficients (one per state dimension), "
                         f"got rows of lengths {[len(r) for r in rows]}")
    if not all(isinstance(c, (int, float)) and math.isfinite(c) for r in rows for c in r):
        raise ValueError(f"{name} must hold finite numbers")
    if any(not any(r) for r in rows):
        raise ValueError(f"{name} has a row of zeros (a feature that is always 0)")


class WorldModel(abc.ABC):
    """The POMDP's transition and observation model, T and Z, as batched samplers.

    Implementations: the simulators' true models (``voila.envs``) and the learned models
    (``voila.learning``). A model implements the three abstract methods below.

    Planners and filters work on *latent observations* x (the paper's z for images): the tree
    stores and branches on ``sample_latents``, the filter encodes each real observation once
    with ``encode_observations`` and weighs particles with ``latent_log_likelihood``, so both
    score the same representation with the same function. By default x is o itself
    (``latent_shape = obs_shape``); a model with a smaller latent space (the learned image
    model: a 64-D z instead of a ``[3, 32, 32]`` image) overrides the four latent members,
    keeping ``log_likelihood(s', a, o) == latent_log_likelihood(s', a, encode_observations(o, a))``.
    """

    state_dim: int
    obs_shape: tuple[int, ...]
    num_actions: int

    @abc.abstractmethod
    def sample_next_states(
        self, states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """s' ~ T(s, a, .): ``[B, S], [B] -> [B, S]``."""

    @abc.abstractmethod
    def sample_observations(
        self, next_states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """o ~ Z(s', a, .): ``[B, S], [B] -> [B, *obs_shape]``."""

    @abc.abstractmethod
    def log_likelihood(
        self, next_states: torch.Tensor, actions: torch.Tensor, observations: torch.Tensor
    ) -> torch.Tensor:
        """log Z(s', a, o) up to a constant: ``[B, S], [B], [B, *obs_shape] -> [B]``."""

    @property
    def latent_shape(self) -> tuple[int, ...]:
        """The shape of one latent observation x (default: ``obs_shape``, x = o)."""
        return tuple(self.obs_shape)

    def encode_observations(self, observations: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """x = E(a, o), independent of any hypothesised state: ``[B, *obs_shape], [B] ->
        [B, *latent_shape]`` (default: o unchanged)."""
        return observations

    def sample_latents(
        self, next_states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """x ~ Z(s', a, .) in the latent space: ``[B, S], [B] -> [B, *latent_shape]`` (default:
        ``sample_observations``)."""
        return self.sample_observations(next_states, actions, generator=generator)

    def latent_log_likelihood(
        self, next_states: torch.Tensor, actions: torch.Tensor, latents: torch.Tensor
    ) -> torch.Tensor:
        """log Z(s', a, x) up to a constant: ``[B, S], [B], [B, *latent_shape] -> [B]`` (default:
        ``log_likelihood``)."""
        return self.log_likelihood(next_states, actions, latents)

    def likelihood_context(self, next_states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The part of the likelihood that depends on (s', a) alone, whatever the observation, for
        scoring one state against many latents without recomputing it (the planner keeps one per
        branch): ``[B, S], [B] -> [B, C]`` float32 (default: nothing, C = 0)."""
        return torch.zeros(next_states.shape[0], 0, dtype=torch.float32, device=next_states.device)

    def context_log_likelihood(
        self, next_states: torch.Tensor, actions: torch.Tensor, latents: torch.Tensor, context: torch.Tensor
    ) -> torch.Tensor:
        """``latent_log_likelihood(next_states, actions, latents)`` given ``context =
        likelihood_context(next_states, actions)``: ``[B, S], [B], [B, *latent_shape], [B, C] -> [B]``
        (default: the context is not used)."""
        return self.latent_log_likelihood(next_states, actions, latents)


class Task(abc.ABC):
    """What the agent is asked to do in a world: initial belief, reward, termination, discount.

    The task is known to the agent; one world model serves every task over the same world.
    A task may also define ``heuristic_value(states) -> [B]``, an estimate of the value of a
    state, which planners use at search leaves; tasks without one leave the attribute ``None``.
    """

    discount: float
    max_steps: int
    num_actions: int
    heuristic_value = None

    @abc.abstractmethod
    def sample_initial_states(
        self, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """n states from the initial belief b_0: ``-> [n, S]`` (on ``device``, else the generator's)."""

    @abc.abstractmethod
    def reward(self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        """R(s, a, s'): ``[B, S], [B], [B, S] -> [B]`` float."""

    @abc.abstractmethod
    def is_terminal(self, next_states: torch.Tensor) -> torch.Tensor:
        """Whether the episode ends on entering s': ``[B, S] -> [B]`` bool."""

    def reward_and_terminal(
        self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """R(s, a, s') and whether the episode ends on entering s', in one call: ``[B, S], [B], [B, S]
        -> [B] float, [B] bool``. Default: :meth:`reward` and :meth:`is_terminal`; a task whose
        reward already tests termination overrides it to test once (planners call it every level)."""
        return self.reward(states, actions, next_states), self.is_terminal(next_states)

    def is_success(self, next_states: torch.Tensor) -> torch.Tensor:
        """Whether s' completes the task: ``[B, S] -> [B]`` bool. Default: termination is success."""
        return self.is_terminal(next_states)


def goal_return(n, step_reward: float, goal_reward: float, discount: float):
    """The discounted return of n - 1 step rewards, then the goal reward on the n-th step:
    ``[B] -> [B]``, a tensor or a numpy array (:func:`voila.ops.array_namespace`), the kind given;
    n >= 1, whole or fractional (a heuristic's distance in actions). (gamma^(n-1) as
    2^((n-1) log2 gamma): ``pow`` with a tensor exponent costs several times ``exp2`` on CPU.)"""
    discounted = exp2((n - 1) * math.log2(discount)) if discount > 0 else astype(n == 1, n)
    return step_reward * (1 - discounted) / (1 - discount) + discounted * goal_reward


def default_device(generator: torch.Generator | None, device: torch.device | str | None) -> torch.device:
    """The device to create new tensors on: ``device`` if given, else the generator's, else CPU."""
    if device is not None:
        return torch.device(device)
    if generator is not None:
        return generator.device
    return torch.device("cpu")


class CompositeWorldModel(WorldModel):
    """T from ``transitions``, Z (samplers, likelihood, latents) from ``observations``: e.g. a
    learned f_T with the simulator's sensor, to measure what each learned part costs a planner.

    Both must agree on ``state_dim`` and ``num_actions``; states are passed to each in the dtype
    given (a learned model takes float32, a simulator float64 or float32).
    """

    def __init__(self, transitions: WorldModel, observations: WorldModel):
        if (transitions.state_dim, transitions.num_actions) != (observations.state_dim, observations.num_actions):
            raise ValueError(f"the two models disagree: state_dim {transitions.state_dim} vs {observations.state_dim}, "
                             f"num_actions {transitions.num_actions} vs {observations.num_actions}")
        self.transitions, self.observations = transitions, observations
        self.state_dim, self.num_actions = transitions.state_dim, transitions.num_actions
        self.obs_shape = tuple(observations.obs_shape)

    @property
    def latent_shape(self) -> tuple[int, ...]:
        return self.observations.latent_shape

    def sample_next_states(self, states, actions, generator=None):
        return self.transitions.sample_next_states(states, actions, generator=generator)

    def sample_observations(self, next_states, actions, generator=None):
        return self.observations.sample_observations(next_states, actions, generator=generator)

    def log_likelihood(self, next_states, actions, observations):
        return self.observations.log_likelihood(next_states, actions, observations)

    def encode_observations(self, observations, actions):
        return self.observations.encode_observations(observations, actions)

    def sample_latents(self, next_states, actions, generator=None):
        return self.observations.sample_latents(next_states, actions, generator=generator)

    def latent_log_likelihood(self, next_states, actions, latents):
        return self.observations.latent_log_likelihood(next_states, actions, latents)

    def likelihood_context(self, next_states, actions):
        return self.observations.likelihood_context(next_states, actions)

    def context_log_likelihood(self, next_states, actions, latents, context):
        return self.observations.context_log_likelihood(next_states, actions, latents, context)
