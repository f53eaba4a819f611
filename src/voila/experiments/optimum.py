"""How well can any policy do on FloorPositioning? Exact dynamic programming for three reference values.

Moves are deterministic and 0.05 m long, so the positions reachable from an initial state lie on
the lattice of 0.05 m steps around it. On that lattice, per initial state ``(x, y)`` (``y``
relative to its floor, the floor unknown with probability 1/2 each):

- **fully observed**: the robot knows its state from the start; the value of the known state
  (the spec's "ceiling", 67.8 on b_0).
- **relaxed, first action blind**: an upper bound on the expected return of every policy of the
  POMDP. The first action is taken from b_0, before any observation; afterwards the agent sees
  the noise-free readings. The real agent sees them plus N(0, 0.01^2) noise, which is a garbling
  of them, so it cannot do better in expectation. A relaxed agent knows its relative position
  exactly; it knows its floor as soon as the two floors' readings, positions or terminations
  differ (the short walls' bands).
- **relaxed, observed from t = 0**: the same agent, given its relative position before the first
  action too (so the first action is not blind); an upper bound on an agent that knew (x, y).

Values solve V(s) = max_a R + gamma (1 - terminal) V(s') by value iteration from V = -1 / (1 - gamma),
the value of never finishing. Since every state of the lattice can reach its goal, the iteration
is exact once it has run as many sweeps as the longest optimal path and stops when nothing
changes. The unresolved pair (both floors at the same relative position) has
V_u = max_a sum_floor 1/2 (R_f + gamma (1 - terminal_f) V_f(s'_f)) once the floors differ, and
1/2 (R_L + R_U) + gamma V_u(s') while they do not. The 200-step limit is ignored: the optimal
paths take about 20 steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tqdm import tqdm

from voila.envs.floor_positioning import (
    ARENA_WIDTH,
    MIDDLE_WALL_Y,
    NUM_ACTIONS,
    STEP,
    FloorPositioningTask,
    next_states_of,
    observation_means,
)

# The lattice around an initial state: x offsets -RX..RX steps and y offsets -RY..RY steps cover the
# arena for any initial state of b_0 (x in [0.8, 1.2], y in [0.1, 0.4] relative to its floor).
RX, RY = 40, 10
FLOOR_OFFSETS = (0.0, MIDDLE_WALL_Y)  # y of the lower and the upper floor's bottom


@dataclass
class FloorTables:
    """One floor's dynamics on the lattices of M initial states (n = lattice points, A = 9):
    ``reward, terminal, next_index [M, n, A]`` and noise-free ``readings [M, n, A, 4]``."""

    reward: torch.Tensor
    terminal: torch.Tensor
    next_index: torch.Tensor
    readings: torch.Tensor


def _floor_tables(task: FloorPositioningTask, anchors: torch.Tensor, floor_y: float) -> FloorTables:
    """Tables of one floor for ``anchors [M, 2]`` (x, y relative to the floor) in float64."""
    m = anchors.shape[0]
    i = torch.arange(-RX, RX + 1, dtype=torch.float64)
    j = torch.arange(-RY, RY + 1, dtype=torch.float64)
    grid_i, grid_j = torch.meshgrid(i, j, indexing="ij")
    x = anchors[:, :1] + STEP * grid_i.reshape(1, -1)  # [M, n]
    y = anchors[:, 1:] + STEP * grid_j.reshape(1, -1)
    # lattice points outside the arena are never reached; park them inside so every value stays finite
    x, y = x.clamp(0, ARENA_WIDTH), y.clamp(0, MIDDLE_WALL_Y) + floor_y
    n = x.shape[1]
    states = torch.stack([x, y], dim=2).repeat_interleave(NUM_ACTIONS, dim=1).reshape(-1, 2)
    actions = torch.arange(NUM_ACTIONS).repeat(m * n)
    successors = next_states_of(states, actions)
    reward, terminal = (x.view(m, n, NUM_ACTIONS) for x in task.reward_and_terminal(states, actions, successors))
    offsets = (successors - torch.cat([anchors[:, :1], anchors[:, 1:] + floor_y], 1).repeat_interleave(n * NUM_ACTIONS, 0))
    index_i = torch.round(offsets[:, 0] / STEP).long().clamp(-RX, RX) + RX
    index_j = torch.round(offsets[:, 1] / STEP).long().clamp(-RY, RY) + RY
    next_index = (index_i * (2 * RY + 1) + index_j).view(m, n, NUM_ACTIONS)
    readings = observation_means(successors).view(m, n, NUM_ACTIONS, -1)
    return FloorTables(reward, terminal, next_index, readings)


def _solve(immediate: torch.Tensor, continues: torch.Tensor, next_index: torch.Tensor, gamma: float) -> torch.Tensor:
    """Value iteration V = max_a immediate + gamma continues V[next] to its exact fixed point:
    ``[M, n, A] x 3 -> Q [M, n, A]`` (``continues`` 0/1 float)."""
    m, n, a = immediate.shape
    value = torch.full((m, n), -1.0 / (1.0 - gamma), dtype=torch.float64)
    for _ in range(20 * n):  # far more sweeps than any optimal path has steps
        q = immediate + gamma * continues * value.gather(1, next_index.view(m, -1)).view(m, n, a)
        new = q.amax(dim=2)
        if torch.equal(new, value):
            return q
        value = new
    raise RuntimeError("value iteration did not reach its fixed point")


def optimum_values(task: FloorPositioningTask, initial_states: torch.Tensor) -> dict[str, torch.Tensor]:
    """The three reference values of each initial state ``[M, 2]`` (absolute (x, y); the floor the
    state is on does not matter, the relaxed agent does not know it): ``fully_observed [M]`` (the
    mean over the two floors of the known state's value), ``observed_from_start [M]`` and
    ``first_action [M, A]`` (the relaxed value of each blind first action)."""
    if initial_states.ndim != 2 or initial_states.shape[1] != 2:
        raise ValueError(f"initial_states must be [M, 2], got {tuple(initial_states.shape)}")
    if not torch.isfinite(initial_states).all():
        raise ValueError("initial_states contain NaN or inf")
    states = initial_states.double()
    outside = (states[:, 0] < 0) | (states[:, 0] > ARENA_WIDTH) | (states[:, 1] < 0) | (states[:, 1] > 2 * MIDDLE_WALL_Y)
    if bool(outside.any()):
        raise ValueError(f"initial_states must lie in the arena [0, {ARENA_WIDTH}] x [0, {2 * MIDDLE_WALL_Y}]; "
                         f"{int(outside.sum())} do not, e.g. {states[outside][0].tolist()}")
    anchors = torch.stack([states[:, 0], states[:, 1] - MIDDLE_WALL_Y * (states[:, 1] > MIDDLE_WALL_Y)], 1)
    gamma = task.discount
    lower, upper = (_floor_tables(task, anchors, floor_y) for floor_y in FLOOR_OFFSETS)
    known = []
    for floor in (lower, upper):
        q = _solve(floor.reward, (~floor.terminal).double(), floor.next_index, gamma)
        known.append(q.amax(dim=2))
    m, n, a = lower.reward.shape
    after = [
        f.reward + gamma * (~f.terminal).double() * v.gather(1, f.next_index.view(m, -1)).view(m, n, a)
        for f, v in zip((lower, upper), known)
    ]
    apart = (
        (lower.next_index != upper.next_index)
        | lower.terminal
        | upper.terminal
        | ((lower.readings - upper.readings).abs().amax(dim=3) > 1e-9)
    )
    immediate = torch.where(apart, 0.5 * (after[0] + after[1]), 0.5 * (lower.reward + upper.reward))
    q_unresolved = _solve(immediate, (~apart).double(), lower.next_index, gamma)
    start = RX * (2 * RY + 1) + RY  # the lattice index of the initial position
    return {
        "fully_observed": 0.5 * (known[0][:, start] + known[1][:, start]),
        "observed_from_start": q_unresolved[:, start].amax(dim=1),
        "first_action": q_unresolved[:, start],
    }


def _stats(values: torch.Tensor) -> dict:
    return {"mean": float(values.mean()), "se": float(values.std() / math.sqrt(values.numel())) if values.numel() > 1 else 0.0}


def optimum_report(
    task: FloorPositioningTask, initial_states: torch.Tensor, batch_size: int = 128, progress: bool = True
) -> dict:
    """Means (and standard errors) of the reference values over ``initial_states [M, 2]``; the
    blind first action is one action for all states (the agent cannot tell them apart), the best
    of the A mean values (``first_action_blind``)."""
    parts: dict[str, list[torch.Tensor]] = {}
    chunks = list(torch.split(initial_states, batch_size))
    for chunk in tqdm(chunks, desc="optimum", disable=not progress):
        for key, value in optimum_values(task, chunk).items():
            parts.setdefault(key, []).append(value)
    values = {key: torch.cat(v) for key, v in parts.items()}
    per_action = values["first_action"].mean(dim=0)
    best = int(per_action.argmax())
    return {
        "states": initial_states.shape[0],
        "fully_observed": _stats(values["fully_observed"]),
        "observed_from_start": _stats(values["observed_from_start"]),
        "first_action_blind": {**_stats(values["first_action"][:, best]), "action": best},
        "per_first_action": per_action.tolist(),
    }
