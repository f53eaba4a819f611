"""The online loop: plan -> act in the simulator -> observe -> update the belief -> repeat."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import math
import statistics

import torch

from voila.belief import FilterConfig, ParticleBelief
from voila.planning.base import Planner
from voila.pomdp import WorldModel
from voila.problems import Problem


@dataclass
class StepRecord:
    """One step of an episode (plain Python values, ready for JSON)."""

    t: int  # step index, from 0
    state: list[float]  # true state before the action
    action: int  # the planner's action
    next_state: list[float]  # true state after the action
    observation: list  # what the agent perceived after the action
    reward: float  # R(s, a, s')
    terminal: bool  # whether s' ended the episode
    planner_info: dict = field(default_factory=dict)  # what the planner reported (simulations, depth, time, ...)
    belief: dict = field(default_factory=dict)  # summary of the belief after the update (mean, std, ess, ...)
    particles: list | None = None  # the updated belief's particles, if recorded
    belief_error: list[float] | None = None  # |mean of the belief the action was planned from - state| per dimension (None: an agent without a belief)


@dataclass
class EpisodeResult:
    """A finished episode: its steps and totals."""

    steps: list[StepRecord] = field(default_factory=list)  # one record per step taken
    success: bool = False  # the task was completed within the step limit
    discounted_return: float = 0.0  # sum_t gamma^t r_t
    undiscounted_return: float = 0.0  # sum_t r_t
    initial_particles: list | None = None  # the particles the first plan starts from (after o_0), if recorded
    initial_observation: list | None = None  # o_0, the reading of the start state

    @property
    def num_steps(self) -> int:
        return len(self.steps)

    @property
    def planning_time_per_step(self) -> float:
        times = [s.planner_info.get("time_s", 0.0) for s in self.steps]
        return sum(times) / max(len(times), 1)

    def append(self, record: StepRecord, discount: float, success: bool) -> None:
        """Add a step: its reward enters the returns with gamma^t = ``discount``; ``success``
        marks a terminal step that completed the task."""
        self.steps.append(record)
        self.discounted_return += discount * record.reward
        self.undiscounted_return += record.reward
        self.success = self.success or success

    def totals(self) -> dict:
        """The episode's totals as a dict."""
        return {
            "success": self.success,
            "discounted_return": self.discounted_return,
            "undiscounted_return": self.undiscounted_return,
            "steps": self.num_steps,
            "planning_time_per_step": self.planning_time_per_step,
            # where the last action was planned from, against where the robot was (a collision's cause)
            "last_belief_error": self.steps[-1].belief_error if self.steps else None,
        }


def summarize(episodes: list[dict]) -> dict:
    """Success rate, mean and standard error of the discounted return, steps, planning time, and
    the median over episodes of the last plan's belief error per dimension (None without beliefs)."""
    n = len(episodes)
    returns = [e["discounted_return"] for e in episodes]
    se = statistics.stdev(returns) / math.sqrt(n) if n > 1 else 0.0
    return {
        "episodes": n,
        "success_rate": sum(e["success"] for e in episodes) / n,
        "discounted_return_mean": statistics.fmean(returns),
        "discounted_return_se": se,
        "steps_mean": statistics.fmean(e["steps"] for e in episodes),
        "planning_time_per_step_mean": statistics.fmean(e["planning_time_per_step"] for e in episodes),
        "last_belief_error_median": _median_per_dimension([e.get("last_belief_error") for e in episodes]),
    }


def _median_per_dimension(rows: list[list[float] | None]) -> list[float] | None:
    """The median over the rows that are not None, per dimension (None if every row is)."""
    rows = [r for r in rows if r]
    return [statistics.median(column) for column in zip(*rows)] if rows else None


def episode_start(problem: Problem, seed: int) -> tuple[torch.Tensor, torch.Generator]:
    """The true initial state ``[1, S]`` (float64) of the test episode with ``seed`` (drawn from
    the problem's split) and the simulator's generator that drew it (its later draws are the
    episode's noise)."""
    generator = torch.Generator().manual_seed(seed)
    return problem.sample_start_states(1, generator=generator).double(), generator


def initial_observation(problem: Problem, state: torch.Tensor, seed: int) -> torch.Tensor:
    """o_0 of the episode with ``seed``: the simulator's reading of the start state ``[1, S]``
    with the null action (as the Gymnasium reset returns it): ``-> [1, *obs_shape]``. Drawn from
    its own generator (``seed + 3``), so that the episode's shared noise stream stays aligned
    whoever acts."""
    generator = torch.Generator().manual_seed(seed + 3)
    return problem.simulator.sample_observations(state, torch.tensor([problem.null_action]), generator=generator)


def simulate_step(
    problem: Problem, t: int, state: torch.Tensor, action: int, generator: torch.Generator
) -> tuple[StepRecord, torch.Tensor, torch.Tensor, bool]:
    """Step ``problem``'s simulator (its true model) from ``state [1, S]`` with ``action``.

    Returns the step's record (its planner and belief fields left empty for the caller), s'
    ``[1, S]``, the observation of s' ``[1, *obs_shape]`` and whether s' completed the task.
    Every episode loop goes through here, so the simulator's draws from ``generator`` are the same
    whoever acts.
    """
    task, simulator = problem.task, problem.simulator
    actions = torch.tensor([action])
    next_state = simulator.sample_next_states(state, actions, generator=generator)
    reward, terminal = task.reward_and_terminal(state, actions, next_state)
    reward, terminal = float(reward[0]), bool(terminal[0])
    observation = simulator.sample_observations(next_state, actions, generator=generator)
    record = StepRecord(
        t=t,
        state=state[0].tolist(),
        action=action,
        next_state=next_state[0].tolist(),
        observation=observation[0].tolist(),
        reward=reward,
        terminal=terminal,
    )
    return record, next_state, observation, terminal and bool(task.is_success(next_state)[0])


def run_episode(
    problem: Problem,
    planner: Planner,
    world_model: WorldModel,
    belief: ParticleBelief,
    *,
    planning_time_s: float = 1.0,
    filter_config: FilterConfig = FilterConfig(),
    seed: int = 0,
    initial_state: torch.Tensor | None = None,
    max_steps: int | None = None,
    record_particles: bool = False,
    observe_start: bool = True,
    on_step: Callable[[StepRecord], None] | None = None,
) -> EpisodeResult:
    """Run one episode of ``problem``'s simulator (in float64) with ``planner``.

    ``world_model`` is the agent's model for the belief update (the true one or a learned one);
    ``belief`` the agent's b_0. With ``observe_start`` the belief is first updated by o_0 (see
    :func:`initial_observation`, :meth:`ParticleBelief.observe`), so the first plan knows what
    the reset showed. ``seed`` fixes the true initial state (unless ``initial_state [S]`` is
    given), the simulator's noise and the filter's randomness.
    """
    task = problem.task
    if initial_state is None:
        state, sim_generator = episode_start(problem, seed)
    else:
        state = torch.as_tensor(initial_state, dtype=torch.float64).reshape(1, -1)
        sim_generator = torch.Generator().manual_seed(seed)
    filter_generator = torch.Generator(belief.particles.device).manual_seed(seed + 1)
    result = EpisodeResult()
    if observe_start:
        observation = initial_observation(problem, state, seed)
        belief = belief.observe(world_model, problem.null_action, _for_belief(observation[0], belief),
                                filter_config, generator=filter_generator)
        result.initial_observation = observation[0].tolist()
    result.initial_particles = belief.particles.tolist() if record_particles else None
    discount = 1.0
    for t in range(task.max_steps if max_steps is None else max_steps):
        action, info = planner.plan(belief, planning_time_s)
        record, next_state, observation, success = simulate_step(problem, t, state, action, sim_generator)
        record.belief_error = belief.error(state[0]).tolist()
        if not record.terminal:
            belief = belief.update(world_model, action, _for_belief(observation[0], belief), filter_config,
                                   generator=filter_generator, terminal=task.is_terminal)
        record.planner_info = {k: v for k, v in info.items() if isinstance(v, (int, float, bool, str))}
        record.belief = {**belief.summary(), **belief.info}
        record.particles = belief.particles.tolist() if record_particles else None
        result.append(record, discount, success)
        if on_step is not None:
            on_step(record)
        discount *= task.discount
        state = next_state
        if record.terminal:
            break
    return result


def _for_belief(observation: torch.Tensor, belief: ParticleBelief) -> torch.Tensor:
    """A simulator's observation on the belief's device, float ones in the belief's dtype."""
    observation = observation.to(belief.particles.device)
    return observation.to(belief.particles.dtype) if observation.is_floating_point() else observation
