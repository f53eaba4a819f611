"""Any :class:`~voila.problems.Problem` as a Gymnasium environment, stepped with its true model."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from voila.problems import make


class ProblemEnv(gym.Env):
    """One episode of a problem's simulator, one step at a time (B = 1).

    ``reset`` returns an observation of the initial state taken with the problem's null action
    (STAY on FloorPositioning); ``step`` returns the observation of the state after the move.
    ``terminated`` is the task's termination, ``truncated`` the step limit; ``info["state"]`` is
    the true state (for data collection and evaluation, never for the agent).
    """

    metadata = {"render_modes": []}

    def __init__(self, problem: str = "floor-positioning", **task_options):
        self.problem = make(problem, **task_options)
        wm = self.problem.world_model
        self.action_space = gym.spaces.Discrete(wm.num_actions)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=tuple(wm.obs_shape), dtype=np.float32)
        self._generator = torch.Generator()
        self._state: torch.Tensor | None = None
        self._steps = 0

    def _observe(self, action: int) -> np.ndarray:
        actions = torch.tensor([action])
        obs = self.problem.world_model.sample_observations(self._state, actions, generator=self._generator)
        return obs[0].numpy().astype(np.float32)

    def _info(self) -> dict:
        return {"state": self._state[0].numpy().copy(), "steps": self._steps}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._generator.manual_seed(int(self.np_random.integers(2**62)))
        self._state = self.problem.task.sample_initial_states(1, generator=self._generator).double()
        self._steps = 0
        return self._observe(self.problem.null_action), self._info()

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        action = int(action)
        actions = torch.tensor([action])
        task = self.problem.task
        next_state = self.problem.world_model.sample_next_states(self._state, actions, generator=self._generator)
        reward = float(task.reward(self._state, actions, next_state)[0])
        terminated = bool(task.is_terminal(next_state)[0])
        self._state = next_state
        self._steps += 1
        truncated = not terminated and self._steps >= task.max_steps
        info = self._info()
        info["success"] = bool(task.is_success(next_state)[0])
        return self._observe(action), reward, terminated, truncated, info


def register_envs() -> None:
    """Register the Gymnasium ids of every problem (idempotent)."""
    if "voila/FloorPositioning-v0" not in gym.registry:
        gym.register(
            id="voila/FloorPositioning-v0",
            entry_point="voila.envs.gym_env:ProblemEnv",
            kwargs={"problem": "floor-positioning"},
        )
