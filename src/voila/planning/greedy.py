"""A one-step look-ahead planner: a simple, clearly limited reference behind :class:`Planner`."""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from voila.belief import ParticleBelief
from voila.options import check_kinds
from voila.planning.base import Planner
from voila.pomdp import Task, WorldModel, unchecked


@dataclass(frozen=True)
class GreedyConfig:
    """Options of :class:`GreedyPlanner`."""

    num_samples: int = 1024  # root states drawn from the belief per action
    seed: int = 0  # seed of the planner's own random generator

    def __post_init__(self):
        check_kinds(self)
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {self.num_samples}")


class GreedyPlanner(Planner):
    """Q(b, a) = E_{s ~ b}[R(s, a, s') + gamma * h(s')], h the task's heuristic (0 if it has none,
    0 at terminal s'); acts argmax_a Q. It never plans to gather information (a QMDP-style
    look-ahead of depth one), so it only does well where the belief already knows enough.
    """

    def __init__(self, task: Task, world_model: WorldModel, config: GreedyConfig = GreedyConfig()):
        self.task, self.world_model, self.config = task, world_model, config
        self._generator: torch.Generator | None = None

    def plan(self, belief: ParticleBelief, time_budget_s: float) -> tuple[int, dict]:
        start = time.perf_counter()
        device = belief.particles.device
        if self._generator is None or self._generator.device != device:
            self._generator = torch.Generator(device).manual_seed(self.config.seed)
        m, num_actions = self.config.num_samples, self.task.num_actions
        states = belief.sample(m, self._generator).repeat(num_actions, 1)
        actions = torch.arange(num_actions, device=device).repeat_interleave(m)
        with unchecked():
            next_states = self.world_model.sample_next_states(states, actions, generator=self._generator)
            returns = self.task.reward(states, actions, next_states)
            if callable(self.task.heuristic_value):
                continuation = self.task.heuristic_value(next_states)
                done = self.task.is_terminal(next_states)
                returns = returns + self.task.discount * torch.where(done, 0.0, continuation)
        q_values = returns.view(num_actions, m).mean(dim=1)
        action = int(q_values.argmax())
        info = {
            "simulations": m * num_actions,
            "sim_steps": m * num_actions,
            "max_depth": 1,
            "tree_nodes": 1 + num_actions,
            "time_s": time.perf_counter() - start,
            "q_values": q_values.tolist(),
        }
        return action, info
