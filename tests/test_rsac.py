"""Recurrent SAC: it solves a task that needs memory where a memoryless agent cannot, its
checkpoints round-trip and resume, and its evaluation matches the planners' episodes."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from voila.agent import run_episode
from voila.baselines import EpisodeBuffer, RSACConfig, RSACPolicy, RSACTrainer, run_agent_episode, run_env_episode
from voila.baselines.checkpoint import CorruptCheckpointError, latest_checkpoint, load_checkpoint
from voila.planning.base import Planner
from voila.problems import make


class CueMemoryEnv(gym.Env):
    """A cue shown once (o_0 = [+-1, 0]), then ``delay`` blank steps (o = [0, 0]), then a
    decision step (o = [0, 1]): action 0 pays +1 if the cue was -1, action 1 if it was +1, the
    other -1; the episode ends there. Every earlier action is free and does nothing. At the
    decision step the observation is the same for both cues, so a memoryless policy wins half."""

    def __init__(self, delay: int = 4):
        self.delay = delay
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cue = int(self.np_random.integers(2))
        self.t = 0
        return np.array([2.0 * self.cue - 1.0, 0.0], dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        if self.t <= self.delay:
            obs = np.array([0.0, 1.0 if self.t == self.delay else 0.0], dtype=np.float32)
            return obs, 0.0, False, False, {"success": False}
        win = int(action) == self.cue
        return np.zeros(2, dtype=np.float32), 1.0 if win else -1.0, True, False, {"success": win}


MEMORY_STEPS = 5  # delay 4 + the decision


def _train_memory(tmp_path, recurrent: bool, transitions: int) -> RSACTrainer:
    config = RSACConfig(recurrent=recurrent, seed=0, eval_every=transitions, eval_episodes=100, buffer_episodes=2000)
    trainer = RSACTrainer(CueMemoryEnv, config, tmp_path / ("rnn" if recurrent else "mlp"), "cue", MEMORY_STEPS, progress=False)
    trainer.train(transitions)
    return trainer


def test_recurrent_agent_solves_the_memory_task_and_a_memoryless_one_cannot(tmp_path):
    torch.set_num_threads(1)
    recurrent = _train_memory(tmp_path, True, 2500).curve[-1]
    memoryless = _train_memory(tmp_path, False, 1000).curve[-1]
    assert recurrent["success_rate"] >= 0.95, recurrent
    assert memoryless["success_rate"] <= 0.7, memoryless
