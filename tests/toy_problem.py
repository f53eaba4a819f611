"""A tiny problem written against the problem layer only, to show that registering is all it takes.

Corridor: a robot at x on a line looks for a goal at g (a static state dimension: it never
moves, the robot does not know it). State (x, g); actions 0 left, 1 stay, 2 right move x by
``gain * 0.1`` plus N(0, 0.02^2); observation (x + N(0, 0.05^2), g + N(0, 0.3^2)). Reaching
|x - g| < 0.1 gives +10 and ends the episode; every other step costs 1. b_0: x ~ U[-0.2, 0.2],
g = -0.8 or +0.8 with probability 1/2 each.

World variants: "default" (gain 1) and "slippery" (gain 0.6, the "reality" the models never see).
Splits: "train" (data, g = +0.8 only), "default" (b_0) and "slippery" (in the slippery world,
g = -0.8). The agent's true model is always the default world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from voila.pomdp import Task, WorldModel, check_actions, check_observations, check_states, default_device
from voila.problems import ProblemSpec, Split

NAME = "toy-corridor"
STEP, MOVE_SD, X_SD, G_SD = 0.1, 0.02, 0.05, 0.3


class CorridorWorld(WorldModel):
    state_dim = 2
    obs_shape = (2,)
    num_actions = 3

    def __init__(self, gain: float = 1.0):
        self.gain = gain

    def sample_next_states(self, states, actions, generator=None):
        check_states(states, 2)
        check_actions(actions, 3, states.shape[0])
        noise = torch.randn(states.shape[0], generator=generator, dtype=states.dtype, device=states.device)
        x = states[:, 0] + self.gain * STEP * (actions - 1).to(states.dtype) + MOVE_SD * noise
        return torch.stack([x, states[:, 1]], dim=1)

    def sample_observations(self, next_states, actions, generator=None):
        check_states(next_states, 2, "next_states")
        noise = torch.randn(next_states.shape, generator=generator, dtype=next_states.dtype, device=next_states.device)
        return next_states + noise * torch.tensor([X_SD, G_SD], dtype=next_states.dtype, device=next_states.device)

    def log_likelihood(self, next_states, actions, observations):
        check_states(next_states, 2, "next_states")
        check_observations(observations, self.obs_shape, next_states.shape[0])
        sd = torch.tensor([X_SD, G_SD], dtype=observations.dtype, device=observations.device)
        z = (observations - next_states.to(observations.dtype)) / sd
        return -0.5 * (z**2).sum(dim=1) - torch.log(sd * math.sqrt(2 * math.pi)).sum()


@dataclass(frozen=True)
class CorridorTask(Task):
    goal_reward: float = 10.0
    discount: float = 0.95
    max_steps: int = 30
    num_actions: int = 3

    def sample_initial_states(self, n, generator=None, device=None):
        return sample_start(self, n, generator, device)

    def is_terminal(self, next_states):
        return (next_states[:, 0] - next_states[:, 1]).abs() < 0.1

    def reward(self, states, actions, next_states):
        done = self.is_terminal(next_states)
        return torch.where(done, torch.full_like(states[:, 0], self.goal_reward), -torch.ones_like(states[:, 0]))

    def heuristic_value(self, states):
        steps = ((states[:, 0] - states[:, 1]).abs() / STEP).floor()
        return self.goal_reward * self.discount**steps - (1 - self.discount**steps) / (1 - self.discount)


def sample_start(task, n, generator=None, device=None, goal: float | None = None):
    """x ~ U[-0.2, 0.2]; g = ``goal``, or +-0.8 with probability 1/2 each: ``-> [n, 2]``."""
    device = default_device(generator, device)
    u = torch.rand(n, 2, generator=generator, device=device)
    g = torch.full((n,), goal, device=device) if goal is not None else torch.where(u[:, 1] < 0.5, -0.8, 0.8)
    return torch.stack([-0.2 + 0.4 * u[:, 0], g], dim=1)


SPEC = ProblemSpec(
    name=NAME,
    env_id="voila/ToyCorridor-v0",
    make_world=CorridorWorld,
    make_task=CorridorTask,
    state_kinds=("continuous", "static"),
    null_action=1,
    action_names=("left", "stay", "right"),
    world_variants={"default": {}, "slippery": {"gain": 0.6}},
    sample_start=sample_start,
    splits={
        "train": Split("goal on the right", start_options={"goal": 0.8}),
        "default": Split("b_0"),
        "slippery": Split("a slippery floor the models never saw, goal on the left", world="slippery",
                          start_options={"goal": -0.8}, episodes=1),
    },
    data_split="train",
    eval_splits=("default", "slippery"),
    task_variants={"big reward": {"goal_reward": 20.0}},
    collect_envs=16,
    collect_episode_length=30,
    planner_options={"vopp": {"num_parallel_sims": 128, "max_depth": 6}},
    filter_options={"roughening": 0.1},
    assess_radii=(0.1,),
    paper_columns={"default": {"a paper": {"success_rate": 1.0, "return": "5.0 +- 0.1", "transitions": "1K",
                                           "collection_time_s": None, "training_time_s": None,
                                           "planning_time_s": None}}},
)
