"""The planner interface."""

from __future__ import annotations

import abc

from voila.belief import ParticleBelief


class Planner(abc.ABC):
    """Chooses an action for a belief within a time budget."""

    @abc.abstractmethod
    def plan(self, belief: ParticleBelief, time_budget_s: float) -> tuple[int, dict]:
        """Returns ``(action, info)``: a plain int, and numbers for users and benchmarks
        (at least ``simulations``, ``sim_steps``, ``max_depth``, ``tree_nodes``, ``time_s``)."""
