"""The problem registry: ``voila.make(name)`` and ``voila.problems()``.

A :class:`Problem` bundles a simulator's :class:`~voila.pomdp.Task` with its true
:class:`~voila.pomdp.WorldModel` and the id of its Gymnasium environment.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from voila.belief import ParticleBelief
from voila.pomdp import Task, WorldModel


@dataclass(frozen=True)
class Problem:
    """A benchmark problem: what to do (``task``) in which world (``world_model``, the true one)."""

    name: str  # registry name, e.g. "floor-positioning"
    task: Task  # initial belief, reward, termination, discount
    world_model: WorldModel  # the simulator's true T and Z
    env_id: str  # Gymnasium id of the same simulator
    null_action: int  # the action whose observation the Gymnasium env returns on reset

    def initial_belief(
        self, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> ParticleBelief:
        """b_0 as n equally weighted particles drawn from the task's initial distribution."""
        if n < 1:
            raise ValueError(f"the initial belief needs at least one particle, got n={n}")
        return ParticleBelief(self.task.sample_initial_states(n, generator=generator, device=device))


def _floor_positioning(**task_options) -> Problem:
    from voila.envs import floor_positioning as fp

    return Problem(
        name="floor-positioning",
        task=fp.FloorPositioningTask(**task_options),
        world_model=fp.FloorPositioningWorld(),
        env_id="voila/FloorPositioning-v0",
        null_action=fp.STAY,
    )


_REGISTRY: dict[str, Callable[..., Problem]] = {"floor-positioning": _floor_positioning}


def problems() -> list[str]:
    """The names ``voila.make`` knows."""
    return sorted(_REGISTRY)


def make(name: str, **task_options) -> Problem:
    """The problem called ``name``; ``task_options`` build a task variant (e.g. other goals).

    Raises ``KeyError`` naming the known problems when ``name`` is unknown.
    """
    if name not in _REGISTRY:
        raise KeyError(f"unknown problem {name!r}; known problems: {', '.join(problems())}")
    try:
        return _REGISTRY[name](**task_options)
    except TypeError as error:
        raise TypeError(f"bad task option for {name!r}: {error}") from error
