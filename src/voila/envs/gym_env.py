"""Any registered problem as a Gymnasium environment, stepped with its simulator."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from voila.agent import episode_start, initial_observation, simulate_step
from voila.problems import Problem, ProblemSpec, make, problems, spec


class ProblemEnv(gym.Env):
    """One episode of a problem's simulator, one step at a time (B = 1).

    ``reset(seed=k)`` starts episode k exactly as ``voila evaluate`` does (the same true start
    state, o_0 and simulator noise: :func:`voila.agent.episode_start`,
    :func:`~voila.agent.initial_observation`, :func:`~voila.agent.simulate_step`), so an agent
    acting through this env and a planner see the same episode for the same seed; without a seed
    one is drawn from the env's ``np_random``. ``step`` returns the observation of the state after
    the move. ``terminated`` is the task's termination, ``truncated`` the step limit;
    ``info["state"]`` is the true state (for data collection and evaluation, never for the
    agent). Observations are float32 vectors or uint8 images ``[C, H, W]``, as the spec says.
    ``problem`` is a registered name or a :class:`~voila.problems.Problem`.
    """

    metadata = {"render_modes": []}

    def __init__(self, problem: str | Problem, split: str | None = None, world: str | None = None, **task_options):
        self.problem = problem if isinstance(problem, Problem) else make(problem, split=split, world=world,
                                                                         **task_options)
        wm = self.problem.simulator
        self.action_space = gym.spaces.Discrete(wm.num_actions)
        if self.problem.spec.image:
            self.observation_space = gym.spaces.Box(0, 255, shape=tuple(wm.obs_shape), dtype=np.uint8)
        else:
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=tuple(wm.obs_shape), dtype=np.float32)
        self._generator: torch.Generator | None = None
        self._state: torch.Tensor | None = None
        self._steps = 0

    def _numpy(self, observation: torch.Tensor) -> np.ndarray:
        return observation[0].numpy().astype(self.observation_space.dtype)

    def _info(self) -> dict:
        return {"state": self._state[0].numpy().copy(), "steps": self._steps}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        episode_seed = int(self.np_random.integers(2**31)) if seed is None else int(seed)
        self._state, self._generator = episode_start(self.problem, episode_seed)
        self._steps = 0
        return self._numpy(initial_observation(self.problem, self._state, episode_seed)), self._info()

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        record, self._state, observation, success = simulate_step(self.problem, self._steps, self._state,
                                                                  int(action), self._generator)
        self._steps += 1
        truncated = not record.terminal and self._steps >= self.problem.task.max_steps
        info = {**self._info(), "success": success}
        return self._numpy(observation), record.reward, record.terminal, truncated, info


def variant_env_ids(problem_spec: ProblemSpec) -> dict[str, tuple[str, str | None]]:
    """``world -> (Gymnasium id, split)`` for each world variant other than the reference world:
    the variant's name joined to the problem's id (``voila/TargetFinding-v0`` ->
    ``voila/TargetFindingReality-v0``), started as the first split set in that world starts
    (its start options: the reality world's hidden box sizes), or as the task starts if none is."""
    base, _, version = problem_spec.env_id.rpartition("-")
    words = lambda name: "".join(part.capitalize() for part in name.replace("_", "-").split("-"))  # noqa: E731
    ids = {}
    for world in problem_spec.world_variants:
        if world != problem_spec.reference_world:
            split = next((name for name, s in problem_spec.splits.items() if s.world == world), None)
            ids[world] = (f"{base}{words(world)}-{version}", split)
    return ids


def register_env(problem_spec: ProblemSpec) -> None:
    """Register ``problem_spec``'s Gymnasium id, and one per world variant other than the
    reference world (:func:`variant_env_ids`), again if registered (a replaced spec)."""
    gym.register(id=problem_spec.env_id, entry_point="voila.envs.gym_env:ProblemEnv",
                 kwargs={"problem": problem_spec.name})
    for world, (env_id, split) in variant_env_ids(problem_spec).items():
        gym.register(id=env_id, entry_point="voila.envs.gym_env:ProblemEnv",
                     kwargs={"problem": problem_spec.name, "world": world, "split": split})


def register_envs() -> None:
    """Register the Gymnasium ids of every registered problem (idempotent)."""
    for name in problems():
        problem_spec = spec(name)
        if problem_spec.env_id not in gym.registry:
            register_env(problem_spec)
