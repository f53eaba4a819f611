"""Collection shards as Ray tasks: the ``map_shards`` of :func:`voila.learning.data.collect_sharded`."""

from __future__ import annotations

from collections.abc import Iterator

MAX_RETRIES = 3  # times Ray reruns a shard whose worker process died


def _collect_shard(problem, k: int, size: int, seed: int, num_envs, episode_length):
    """Shard ``k``: ``size`` rows of the problem's random-policy collection seeded ``seed``."""
    import torch

    from voila.learning.data import collect_problem

    torch.set_num_threads(1)
    return k, collect_problem(problem, size, seed, num_envs, episode_length)


def collect_shards_on_ray(problem, todo: list[tuple[int, int, int]], num_envs: int | None,
                          episode_length: int | None) -> Iterator:
    """``(k, Dataset)`` of each shard ``(k, transitions, seed)`` of ``todo``, one Ray task (one
    CPU) each, yielded as they finish. Needs a Ray connection (:func:`voila.cluster.connect`)."""
    import ray

    task = ray.remote(_collect_shard).options(num_cpus=1, max_retries=MAX_RETRIES)
    problem_ref = ray.put(problem)
    running = [task.remote(problem_ref, k, size, seed, num_envs, episode_length) for k, size, seed in todo]
    try:
        while running:
            ready, running = ray.wait(running, num_returns=1)
            yield ray.get(ready[0])
    finally:
        for ref in running:
            ray.cancel(ref)
