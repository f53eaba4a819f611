"""A replay buffer of whole episodes, stored in fixed slots and sampled as padded batches."""

from __future__ import annotations

import torch

from voila.baselines.rsac import Batch


class EpisodeBuffer:
    """A ring of ``capacity`` episode slots, each up to ``max_steps`` steps (FIFO when full).

    Slot tensors: observations ``[C, max_steps + 1, O]`` in ``obs_dtype`` (float32 readings, or
    uint8 for image pixels: a quarter of the memory, 1.2 GB instead of 5 GB for 5,000 episodes
    of 81 images of 3 x 32 x 32), actions / rewards / terminated ``[C, max_steps]``, lengths
    ``[C]``. ``sample`` draws episodes uniformly, cuts the batch to its longest episode (so short
    episodes cost short LSTM passes) and converts its observations to float32 (same values).
    """

    def __init__(self, capacity: int, max_steps: int, obs_dim: int, obs_dtype: torch.dtype = torch.float32):
        if capacity < 1 or max_steps < 1:
            raise ValueError(f"capacity and max_steps must be >= 1, got {capacity}, {max_steps}")
        if obs_dtype not in (torch.float32, torch.uint8):
            raise ValueError(f"observations are stored as float32 or uint8, not {obs_dtype}")
        self.capacity, self.max_steps, self.obs_dim = capacity, max_steps, obs_dim
        self.observations = torch.zeros(capacity, max_steps + 1, obs_dim, dtype=obs_dtype)
        self.actions = torch.zeros(capacity, max_steps, dtype=torch.int64)
        self.rewards = torch.zeros(capacity, max_steps)
        self.terminated = torch.zeros(capacity, max_steps)
        self.lengths = torch.zeros(capacity, dtype=torch.int64)
        self.size = 0  # filled slots
        self.next = 0  # slot the next episode goes to

    def add(
        self, observations: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, terminated: torch.Tensor
    ) -> None:
        """One episode: observations ``[L + 1, O]`` in the buffer's dtype, ``[L], [L], [L]`` (L >= 1 steps)."""
        length = actions.shape[0]
        if not 1 <= length <= self.max_steps:
            raise ValueError(f"episode length {length} is outside 1..{self.max_steps}")
        if observations.shape != (length + 1, self.obs_dim):
            raise ValueError(f"observations must be [{length + 1}, {self.obs_dim}], got {list(observations.shape)}")
        if observations.dtype != self.observations.dtype:
            raise TypeError(f"this buffer stores {self.observations.dtype} observations, got {observations.dtype}")
        i = self.next
        self.observations[i].zero_()
        self.actions[i].zero_()
        self.rewards[i].zero_()
        self.terminated[i].zero_()
        self.observations[i, : length + 1] = observations
        self.actions[i, :length] = actions
        self.rewards[i, :length] = rewards
        self.terminated[i, :length] = terminated
        self.lengths[i] = length
        self.next = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def __len__(self) -> int:
        return self.size

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        """``batch_size`` episodes drawn uniformly with replacement, padded to the longest (float32 observations)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        idx = torch.randint(self.size, (batch_size,), generator=generator)
        lengths = self.lengths[idx]
        t = int(lengths.max())
        mask = (torch.arange(t)[None, :] < lengths[:, None]).to(torch.float32)
        return Batch(
            observations=self.observations[idx, : t + 1].to(torch.float32),
            actions=self.actions[idx, :t],
            rewards=self.rewards[idx, :t],
            terminated=self.terminated[idx, :t],
            mask=mask,
            lengths=lengths,
        )

    def state_tensors(self) -> dict[str, torch.Tensor]:
        """The filled slots as tensors (for a checkpoint)."""
        n = self.size
        return {
            "observations": self.observations[:n],
            "actions": self.actions[:n],
            "rewards": self.rewards[:n],
            "terminated": self.terminated[:n],
            "lengths": self.lengths[:n],
        }

    def load_state(self, tensors: dict[str, torch.Tensor], size: int, next_slot: int) -> None:
        """Restore what :meth:`state_tensors` returned (and ``size``, ``next``)."""
        if size > self.capacity or tensors["lengths"].shape[0] != size:
            raise ValueError(f"buffer state of {size} episodes does not fit capacity {self.capacity}")
        stored = tensors["observations"]
        if stored.shape[1:] != self.observations.shape[1:] or stored.dtype != self.observations.dtype:
            raise ValueError(
                f"buffer observations {list(stored.shape[1:])} {stored.dtype} do not match "
                f"{list(self.observations.shape[1:])} {self.observations.dtype}"
            )
        for name in ("observations", "actions", "rewards", "terminated", "lengths"):
            getattr(self, name)[:size] = tensors[name]
        self.size, self.next = size, next_slot
