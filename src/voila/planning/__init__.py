"""Planners behind one interface, and a registry for the command line."""

from __future__ import annotations

from collections.abc import Callable, Mapping

from voila.options import parse_options
from voila.planning.base import Planner
from voila.planning.greedy import GreedyConfig, GreedyPlanner
from voila.planning.vopp import VOPP, VOPPConfig
from voila.pomdp import Task, WorldModel

PlannerFactory = Callable[[Task, WorldModel, int, float, int, dict], Planner]

# name -> factory(task, world_model, seed, lam, workers, options); lam: the likelihood temperature
# lambda (planners that weigh states by the likelihood use it, the others ignore it); workers:
# processes planning in parallel (planners without parallelism are built with 1 only); options:
# further fields of the planner's config dataclass (PLANNER_CONFIGS)
PLANNERS: dict[str, PlannerFactory] = {
    "greedy": lambda task, wm, seed, lam, workers, options: GreedyPlanner(task, wm, GreedyConfig(seed=seed, **options)),
    "vopp": lambda task, wm, seed, lam, workers, options: VOPP(
        task, wm, VOPPConfig(seed=seed, lam=lam, num_workers=workers, **options)
    ),
}
PLANNER_CONFIGS = {"greedy": GreedyConfig, "vopp": VOPPConfig}  # the config dataclass of each planner
PARALLEL_PLANNERS = ("vopp",)  # planners that take workers > 1
_SET_ELSEWHERE = ("seed", "lam", "num_workers")  # config fields given by make_planner's own arguments


def parse_planner_options(name: str, pairs: list[str]) -> dict:
    """``["key=value", ...]`` -> ``{key: value}`` for planner ``name``'s config, values read as
    JSON (numbers, true/false, null) or else kept as strings; unknown keys list the known ones."""
    if name not in PLANNER_CONFIGS:
        if pairs:
            raise ValueError(f"the {name!r} planner takes no --planner-option")
        return {}
    return parse_options(PLANNER_CONFIGS[name], pairs, "--planner-option", _SET_ELSEWHERE)


def make_planner(
    name: str,
    task: Task,
    world_model: WorldModel,
    seed: int = 0,
    lam: float = 1.0,
    workers: int = 1,
    options: Mapping | None = None,
) -> Planner:
    """The planner called ``name`` (see :data:`PLANNERS`) with likelihood temperature ``lam``,
    ``workers`` processes and further config ``options``; unknown names list the known ones."""
    if name not in PLANNERS:
        raise KeyError(f"unknown planner {name!r}; known planners: {', '.join(sorted(PLANNERS))}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers > 1 and name not in PARALLEL_PLANNERS:
        parallel = ", ".join(PARALLEL_PLANNERS)
        raise ValueError(f"the {name!r} planner runs in one process; workers > 1 applies to {parallel}")
    return PLANNERS[name](task, world_model, seed, lam, workers, dict(options or {}))


__all__ = [
    "PLANNERS", "PLANNER_CONFIGS", "VOPP", "GreedyConfig", "GreedyPlanner", "Planner", "VOPPConfig", "make_planner",
    "parse_planner_options",
]
