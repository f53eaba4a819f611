"""Planners behind one interface, and a registry for the command line."""

from __future__ import annotations

from collections.abc import Callable

from voila.planning.base import Planner
from voila.planning.greedy import GreedyConfig, GreedyPlanner
from voila.planning.vopp import VOPP, VOPPConfig
from voila.pomdp import Task, WorldModel

PlannerFactory = Callable[[Task, WorldModel, int], Planner]

# name -> factory(task, world_model, seed)
PLANNERS: dict[str, PlannerFactory] = {
    "greedy": lambda task, wm, seed: GreedyPlanner(task, wm, GreedyConfig(seed=seed)),
    "vopp": lambda task, wm, seed: VOPP(task, wm, VOPPConfig(seed=seed)),
}


def make_planner(name: str, task: Task, world_model: WorldModel, seed: int = 0) -> Planner:
    """The planner called ``name`` (see :data:`PLANNERS`); unknown names list the known ones."""
    if name not in PLANNERS:
        raise KeyError(f"unknown planner {name!r}; known planners: {', '.join(sorted(PLANNERS))}")
    return PLANNERS[name](task, world_model, seed)


__all__ = ["PLANNERS", "VOPP", "GreedyConfig", "GreedyPlanner", "Planner", "VOPPConfig", "make_planner"]
