"""Planners behind one interface, and a registry for the command line."""

from __future__ import annotations

from collections.abc import Callable

from voila.planning.base import Planner
from voila.planning.greedy import GreedyConfig, GreedyPlanner
from voila.planning.vopp import VOPP, VOPPConfig
from voila.pomdp import Task, WorldModel

PlannerFactory = Callable[[Task, WorldModel, int, float], Planner]

# name -> factory(task, world_model, seed, lam); lam: the likelihood temperature lambda (planners
# that weigh states by the likelihood use it, the others ignore it)
PLANNERS: dict[str, PlannerFactory] = {
    "greedy": lambda task, wm, seed, lam: GreedyPlanner(task, wm, GreedyConfig(seed=seed)),
    "vopp": lambda task, wm, seed, lam: VOPP(task, wm, VOPPConfig(seed=seed, lam=lam)),
}


def make_planner(name: str, task: Task, world_model: WorldModel, seed: int = 0, lam: float = 1.0) -> Planner:
    """The planner called ``name`` (see :data:`PLANNERS`) with likelihood temperature ``lam``;
    unknown names list the known ones."""
    if name not in PLANNERS:
        raise KeyError(f"unknown planner {name!r}; known planners: {', '.join(sorted(PLANNERS))}")
    return PLANNERS[name](task, world_model, seed, lam)


__all__ = ["PLANNERS", "VOPP", "GreedyConfig", "GreedyPlanner", "Planner", "VOPPConfig", "make_planner"]
