"""Planners behind one interface, and a registry for the command line."""

from __future__ import annotations

from collections.abc import Callable

from voila.planning.base import Planner
from voila.planning.greedy import GreedyConfig, GreedyPlanner
from voila.planning.vopp import VOPP, VOPPConfig
from voila.pomdp import Task, WorldModel

PlannerFactory = Callable[[Task, WorldModel, int, float, int], Planner]

# name -> factory(task, world_model, seed, lam, workers); lam: the likelihood temperature lambda
# (planners that weigh states by the likelihood use it, the others ignore it); workers: processes
# planning in parallel (planners without parallelism are built with 1 only)
PLANNERS: dict[str, PlannerFactory] = {
    "greedy": lambda task, wm, seed, lam, workers: GreedyPlanner(task, wm, GreedyConfig(seed=seed)),
    "vopp": lambda task, wm, seed, lam, workers: VOPP(task, wm, VOPPConfig(seed=seed, lam=lam, num_workers=workers)),
}
PARALLEL_PLANNERS = ("vopp",)  # planners that take workers > 1


def make_planner(
    name: str, task: Task, world_model: WorldModel, seed: int = 0, lam: float = 1.0, workers: int = 1
) -> Planner:
    """The planner called ``name`` (see :data:`PLANNERS`) with likelihood temperature ``lam`` and
    ``workers`` processes; unknown names list the known ones."""
    if name not in PLANNERS:
        raise KeyError(f"unknown planner {name!r}; known planners: {', '.join(sorted(PLANNERS))}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers > 1 and name not in PARALLEL_PLANNERS:
        parallel = ", ".join(PARALLEL_PLANNERS)
        raise ValueError(f"the {name!r} planner runs in one process; workers > 1 applies to {parallel}")
    return PLANNERS[name](task, world_model, seed, lam, workers)


__all__ = ["PLANNERS", "VOPP", "GreedyConfig", "GreedyPlanner", "Planner", "VOPPConfig", "make_planner"]
