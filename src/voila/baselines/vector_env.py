"""Many training episodes stepped together, for the recurrent SAC trainer.

Both kinds step N environments with one action each and report, per environment, the
observation after the step, the reward, whether the task terminated and whether the step limit
truncated the episode; ``reset(rows)`` starts new episodes in the given rows. Their state is a
dict of tensors (``state_tensors`` / ``load_state``), so a checkpoint can resume in the middle of
the episodes.

- :class:`ProblemVectorEnv`: a registered problem's simulator on all N states as one batch
  (one ``sample_next_states`` / ``sample_observations`` call a step, whatever N);
- :class:`GymVectorEnv`: N copies of any Gymnasium environment, one after another. Episode j of
  copy i resets with a seed derived from (seed, i, j), and its state is those seeds and the actions
  taken since, replayed on load (a Gymnasium environment is reproducible from its reset seed).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import gymnasium as gym
import numpy as np
import torch

from voila.problems import Problem


class VectorEnv(Protocol):
    """What the trainer steps: N environments, one action each."""

    num_envs: int
    num_actions: int
    obs_dim: int  # readings (or pixels) of a flattened observation
    obs_dtype: torch.dtype  # float32 readings or uint8 pixels

    def reset(self, rows: torch.Tensor) -> torch.Tensor:
        """New episodes in ``rows [K]``: their o_0 ``[K, O]``."""

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``actions [N]`` -> (o ``[N, O]``, r ``[N]`` float32, terminated ``[N]``, truncated ``[N]`` bool)."""

    def state_tensors(self) -> dict[str, torch.Tensor]: ...

    def load_state(self, tensors: dict[str, torch.Tensor]) -> None: ...


def derived_seed(*words: int) -> int:
    """A 32-bit seed determined by ``words`` (numpy's SeedSequence)."""
    return int(np.random.SeedSequence([int(w) for w in words]).generate_state(1)[0])


class ProblemVectorEnv:
    """N episodes of ``problem``'s simulator as one batch: states ``[N, S]`` in float64, start
    states from the problem's split, o_0 taken with its null action, all noise from one generator
    seeded by ``seed``. Observations are flat ``[N, O]``: float32 readings or uint8 pixels."""

    def __init__(self, problem: Problem, num_envs: int, seed: int):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.problem, self.num_envs = problem, num_envs
        simulator = problem.simulator
        self.num_actions = simulator.num_actions
        self.obs_dim = int(np.prod(simulator.obs_shape))
        self.obs_dtype = torch.uint8 if problem.spec.image else torch.float32
        self.max_steps = problem.task.max_steps
        self.generator = torch.Generator().manual_seed(seed)
        self.states = torch.zeros(num_envs, len(problem.state_kinds), dtype=torch.float64)
        self.steps = torch.zeros(num_envs, dtype=torch.int64)

    def _flat(self, observations: torch.Tensor) -> torch.Tensor:
        return observations.reshape(observations.shape[0], -1).to(self.obs_dtype)

    def reset(self, rows: torch.Tensor) -> torch.Tensor:
        """New episodes in ``rows [K]`` (int64): their o_0 ``[K, O]``."""
        k = rows.numel()
        states = self.problem.sample_start_states(k, generator=self.generator).double()
        self.states[rows], self.steps[rows] = states, 0
        null = torch.full((k,), self.problem.null_action, dtype=torch.int64)
        return self._flat(self.problem.simulator.sample_observations(states, null, generator=self.generator))

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``actions [N]`` -> (o ``[N, O]``, r ``[N]`` float32, terminated ``[N]``, truncated ``[N]`` bool)."""
        task, simulator = self.problem.task, self.problem.simulator
        next_states = simulator.sample_next_states(self.states, actions, generator=self.generator)
        rewards, terminated = task.reward_and_terminal(self.states, actions, next_states)
        rewards, terminated = rewards.to(torch.float32), terminated.to(torch.bool)
        observations = simulator.sample_observations(next_states, actions, generator=self.generator)
        self.states, self.steps = next_states.double(), self.steps + 1
        truncated = ~terminated & (self.steps >= self.max_steps)
        return self._flat(observations), rewards, terminated, truncated

    def state_tensors(self) -> dict[str, torch.Tensor]:
        return {"states": self.states, "steps": self.steps, "generator": self.generator.get_state()}

    def load_state(self, tensors: dict[str, torch.Tensor]) -> None:
        if tensors["states"].shape != self.states.shape:
            raise ValueError(f"environment state {list(tensors['states'].shape)} does not match {list(self.states.shape)}")
        self.states, self.steps = tensors["states"].clone(), tensors["steps"].clone()
        self.generator.set_state(tensors["generator"])


class GymVectorEnv:
    """N copies of ``make_env()``'s Gymnasium environment (Discrete actions, Box observations),
    stepped one after another; episodes end at termination, truncation or ``max_steps``."""

    def __init__(self, make_env: Callable[[], gym.Env], num_envs: int, seed: int, max_steps: int):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.envs = [make_env() for _ in range(num_envs)]
        env = self.envs[0]
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError(f"recurrent SAC here needs Discrete actions, got {env.action_space}")
        self.num_envs, self.seed, self.max_steps = num_envs, seed, max_steps
        self.num_actions = int(env.action_space.n)
        self.obs_dim = int(np.prod(env.observation_space.shape))
        self.obs_dtype = torch.uint8 if env.observation_space.dtype == np.uint8 else torch.float32
        self.episodes = torch.zeros(num_envs, dtype=torch.int64)  # episodes started per copy
        self.steps = torch.zeros(num_envs, dtype=torch.int64)
        self.actions = torch.zeros(num_envs, max_steps, dtype=torch.int64)  # this episode's actions so far

    def _flat(self, observation) -> torch.Tensor:
        dtype = np.uint8 if self.obs_dtype == torch.uint8 else np.float32
        return torch.from_numpy(np.asarray(observation, dtype=dtype).reshape(-1).copy())

    def _reset_copy(self, i: int) -> torch.Tensor:
        observation, _ = self.envs[i].reset(seed=derived_seed(self.seed, i, int(self.episodes[i])))
        return self._flat(observation)

    def reset(self, rows: torch.Tensor) -> torch.Tensor:
        out = []
        for i in rows.tolist():
            self.episodes[i] += 1
            self.steps[i] = 0
            out.append(self._reset_copy(i))
        return torch.stack(out)

    def step(self, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        observations, rewards, terminated, truncated = [], [], [], []
        for i, env in enumerate(self.envs):
            a = int(actions[i])
            observation, reward, term, trunc, _ = env.step(a)
            self.actions[i, self.steps[i]] = a
            self.steps[i] += 1
            observations.append(self._flat(observation))
            rewards.append(float(reward))
            terminated.append(bool(term))
            truncated.append(not term and (bool(trunc) or int(self.steps[i]) >= self.max_steps))
        return (torch.stack(observations), torch.tensor(rewards, dtype=torch.float32), torch.tensor(terminated),
                torch.tensor(truncated))

    def state_tensors(self) -> dict[str, torch.Tensor]:
        return {"episodes": self.episodes, "steps": self.steps, "actions": self.actions}

    def load_state(self, tensors: dict[str, torch.Tensor]) -> None:
        if tensors["actions"].shape != self.actions.shape:
            raise ValueError(f"environment state {list(tensors['actions'].shape)} does not match "
                             f"{list(self.actions.shape)}")
        self.episodes, self.steps = tensors["episodes"].clone(), tensors["steps"].clone()
        self.actions = tensors["actions"].clone()
        for i, env in enumerate(self.envs):  # replay each copy's episode in progress
            if int(self.episodes[i]) == 0:
                continue
            self._reset_copy(i)
            for t in range(int(self.steps[i])):
                env.step(int(self.actions[i, t]))
