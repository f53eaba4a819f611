"""Root parallelisation of VOPP over CPU worker processes (``VOPPConfig.num_workers > 1``).

On a CPU the planner's batched tensor operations leave a second core mostly idle: many of them
(sorts, scatters, cumulative sums, the reads that size the next level) run on one thread, and
Python threads would share one interpreter lock. So each of ``num_workers`` processes grows its
own tree from the same belief, with its own seed, for the same budget, on one thread; the root's
action values are then combined, each tree's Q weighted by its visits,

    Q(root, a) = sum_w C_w(a) / sum_w N_w(a)   (C_w(a) = N_w(a) Q_w(a), the tree's return sum),

and the planner acts argmax_a over the actions some worker expanded. Q and N are on the same
scale in every tree; the preferences Psi are not (each backup adds Q - V, and the trees run
different numbers of backups), so they are not what is combined. This is root parallelisation
as known from parallel MCTS: the trees are independent, so the wall-clock throughput adds up
across cores without any locking.

The workers are started once per (task, world model, number of workers), each one a
single-process :class:`concurrent.futures.ProcessPoolExecutor` (spawn start method: fork is unsafe
once OpenMP threads have started). One executor per worker, rather than one pool of
``num_workers``, keeps worker i's planner in one process from one ``plan`` call to the next: its
buffers are reused and its random stream goes on, as in a single process, so a run with a fixed
``simulations`` depends on its seed alone (a shared pool hands a call to whichever process is
idle). Each process receives the task and the world model once, through the executor's
initializer, and keeps one planner per parent planner (:mod:`voila.planning.worker`); a planner
that is garbage-collected has its workers' copies freed at the pool's next ``plan``.
:func:`shutdown_workers` stops every pool (also done at exit).

As with any spawned process, a worker imports the parent's main module: a script that plans with
``num_workers > 1`` must guard its entry point with ``if __name__ == "__main__":``, and the
classes of the task and world model must be importable (defined at module level, in a module or
in that script).
"""

from __future__ import annotations

import atexit
import itertools
import multiprocessing
import os
import pickle
import weakref
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import wait as wait_for
from concurrent.futures.process import BrokenProcessPool
from dataclasses import replace

import torch

from voila.belief import ParticleBelief
from voila.planning import worker

_WORKER_SEED_STRIDE = 1_000_003  # worker i plans with seed + i * stride (CPU generators keep 32 bits of a seed)


def worker_seed(seed: int, worker: int) -> int:
    """The seed of worker ``worker`` of a planner seeded ``seed`` (worker 0 keeps the seed)."""
    return seed + worker * _WORKER_SEED_STRIDE


def combine_roots(q: torch.Tensor, visits: torch.Tensor) -> torch.Tensor:
    """The visit-weighted mean of the workers' root action values: ``q [W, A]`` (NaN where a
    worker did not expand the action), ``visits [W, A]`` N_w(root, a) ``-> [A]`` float64, NaN
    where no worker expanded the action."""
    weights = torch.where(torch.isnan(q), 0.0, visits.double())
    total = weights.sum(dim=0)
    weighted = (torch.nan_to_num(q.double(), nan=0.0) * weights).sum(dim=0)
    return torch.where(total > 0, weighted / total.clamp(min=1e-300), torch.nan)


class WorkerPool:
    """``num_workers`` planner processes sharing one (task, world model); one thread each.

    Planners use it through :func:`worker_pool` and :func:`register_planner`; each worker runs
    ``planner_class(task, world_model, config)`` of the registered planner's class, whose
    ``plan(belief, budget_s) -> (action, info)`` it calls.
    """

    def __init__(self, task, world_model, num_workers: int, threads_per_worker: int = 1):
        try:
            payload = pickle.dumps((task, world_model), protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, AttributeError, TypeError) as error:
            raise TypeError(
                f"num_workers > 1 sends the task and the world model to worker processes, but they cannot be "
                f"pickled ({error}); define their classes at module level in an importable module"
            ) from error
        context = multiprocessing.get_context("spawn")
        self._executors = [
            ProcessPoolExecutor(
                1, mp_context=context, initializer=worker.initialize, initargs=(payload, threads_per_worker)
            )
            for _ in range(num_workers)
        ]
        self._broken = False
        self._classes: dict[int, type] = {}  # planner key -> the planner's class
        self._dropped: list[int] = []  # keys of collected planners, freed in the workers at the next plan
        started = [executor.submit(worker.ready) for executor in self._executors]  # start them all, then wait
        for i, future in enumerate(started):
            try:
                error = future.result()
                if error is not None:
                    error = (
                        "it could not load the task and world model (their classes must be importable: defined "
                        f"at module level, not in a function):\n{error}"
                    )
            except BrokenProcessPool:
                error = (
                    "the process exited while starting; a script that plans with num_workers > 1 must guard its "
                    "entry point with `if __name__ == \"__main__\":` (each worker imports the main module)"
                )
            if error is not None:
                self.close()
                raise RuntimeError(f"VOPP worker {i} did not start: {error}")

    @property
    def num_workers(self) -> int:
        return len(self._executors)

    @property
    def alive(self) -> bool:
        """Whether the pool is open and no worker process has died."""
        return bool(self._executors) and not self._broken

    def pids(self) -> list[int]:
        """The process id of each worker."""
        return [executor.submit(os.getpid).result() for executor in self._executors]

    def planner_keys(self) -> list[list[int]]:
        """The keys of the planners each worker holds (for tests: collected planners are freed)."""
        return [executor.submit(worker.planner_keys).result() for executor in self._executors]

    def register(self, key: int, planner_class: type) -> None:
        """Plans under ``key`` run ``planner_class`` in the workers."""
        self._classes[key] = planner_class

    def plan(self, key: int, configs: list, belief: ParticleBelief, budget_s: float) -> list[dict]:
        """Plan ``belief`` in every worker (worker i with ``configs[i]``) for ``budget_s``; returns
        each worker's plan ``info``. Raises ``RuntimeError`` if a worker fails (with the worker's
        traceback) or dies."""
        if not self.alive:
            state = "a worker process died" if self._executors else "the pool was shut down (shutdown_workers)"
            raise RuntimeError(f"this planner's VOPP workers are gone: {state}; make a new planner")
        particles = belief.particles.detach().cpu().numpy()
        log_weights = belief.log_weights.detach().cpu().numpy()
        dropped, self._dropped = tuple(self._dropped), []
        planner_class, kinds = self._classes[key], belief.state_kinds
        futures = [
            executor.submit(worker.plan, key, planner_class, config, particles, log_weights, kinds, budget_s, dropped)
            for executor, config in zip(self._executors, configs)
        ]
        wait_for(futures)  # every worker done (or dead) before any error is raised
        replies = []
        for future in futures:
            try:
                replies.append(future.result())
            except BrokenProcessPool:
                self._broken = True
                replies.append(("died", None))
        for i, (status, detail) in enumerate(replies):
            if status == "died":
                raise RuntimeError(
                    f"VOPP worker {i} exited before replying; out of memory? Try fewer num_parallel_sims or num_workers"
                )
            if status == "error":
                raise RuntimeError(f"VOPP worker {i} failed while planning:\n{detail}")
        return [detail for _, detail in replies]

    def drop(self, key: int) -> None:
        """Free the workers' planners of ``key`` at the next :meth:`plan` (safe to call from a
        finalizer: it only records the key)."""
        self._classes.pop(key, None)
        self._dropped.append(key)

    def close(self) -> None:
        """Stop the worker processes (waiting for a plan in progress to end)."""
        executors, self._executors = self._executors, []
        for executor in executors:
            executor.shutdown(wait=True, cancel_futures=True)


_POOLS: dict[tuple[int, int, int], tuple[WorkerPool, object, object]] = {}
_PLANNER_KEYS = itertools.count()


def worker_pool(task, world_model, num_workers: int) -> WorkerPool:
    """The pool of ``num_workers`` workers for this task and world model (started on first use,
    restarted if a worker died; the registry keeps both objects alive, so their ids stay theirs)."""
    key = (id(task), id(world_model), num_workers)
    if key in _POOLS and not _POOLS[key][0].alive:  # a worker died (its plan raised): start afresh
        _POOLS.pop(key)[0].close()
    if key not in _POOLS:
        _POOLS[key] = (WorkerPool(task, world_model, num_workers), task, world_model)
    return _POOLS[key][0]


def register_planner(planner, pool: WorkerPool) -> int:
    """A fresh key for ``planner``'s copies in ``pool``'s workers (instances of its class), freed
    when it is collected."""
    key = next(_PLANNER_KEYS)
    pool.register(key, type(planner))
    weakref.finalize(planner, pool.drop, key)
    return key


def worker_configs(config, num_workers: int) -> list:
    """The single-process configuration of each worker: its own seed, one worker, the CPU."""
    return [replace(config, num_workers=1, device="cpu", seed=worker_seed(config.seed, i)) for i in range(num_workers)]


@atexit.register
def shutdown_workers() -> None:
    """Stop every worker pool of this process (the next parallel ``plan`` starts a new one)."""
    while _POOLS:
        _, (pool, _, _) = _POOLS.popitem()
        pool.close()
