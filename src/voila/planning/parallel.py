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

The workers are started once per (task, world model, number of workers) as fresh interpreters
(``python -m voila.planning.worker``: fork is unsafe once OpenMP threads have started, and
multiprocessing's spawn would re-run an unguarded main script), talk to the parent over a socket
pair in pickles (trusted: both ends are this library), hold a copy of the task and the world
model, and keep one VOPP per parent planner, so a planner's buffers are reused from one ``plan``
call to the next as in a single process; a planner that is garbage-collected frees its workers'
copies. :func:`shutdown_workers` stops every pool (also done at exit).
"""

from __future__ import annotations

import atexit
import itertools
import os
import pickle
import socket
import subprocess
import sys
import time
import traceback
import weakref
from dataclasses import replace
from multiprocessing.connection import Connection

import torch

from voila.belief import ParticleBelief

_WORKER_SEED_STRIDE = 1_000_003  # worker i plans with seed + i * stride (CPU generators keep 32 bits of a seed)
_POLL_S = 0.5  # how often a waiting parent checks that its workers are alive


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


def _send(connection: Connection, message) -> None:
    connection.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))


def _recv(connection: Connection):
    return pickle.loads(connection.recv_bytes())


def serve(fd: int, threads: int) -> None:
    """A worker process's loop on the socket ``fd``. The first message is ``(task, world_model)``;
    then ``("plan", key, config, particles, log_weights, budget_s)`` -> ``("ok", info)`` (the
    plan's ``info``, with the root's ``root_q`` and ``root_visits``) or ``("error", traceback)``;
    ``("drop", key)``; ``("close",)``."""
    from voila.planning.vopp import VOPP  # here, not at import: vopp imports this module

    torch.set_num_threads(threads)
    connection = Connection(fd)
    try:
        task, world_model = _recv(connection)
    except Exception:
        _send(connection, ("error", traceback.format_exc()))
        return
    _send(connection, ("ready",))
    planners: dict[int, VOPP] = {}
    while True:
        try:
            message = _recv(connection)
        except (EOFError, OSError):  # the parent went away
            return
        if message[0] == "close":
            return
        if message[0] == "drop":
            planners.pop(message[1], None)
            continue
        _, key, config, particles, log_weights, budget_s = message
        try:
            planner = planners.get(key)
            if planner is None:
                planner = planners[key] = VOPP(task, world_model, config)
            belief = ParticleBelief(torch.from_numpy(particles), torch.from_numpy(log_weights))
            cpu = time.process_time()
            _, info = planner.plan(belief, budget_s)
            info["cpu_s"] = time.process_time() - cpu
            _send(connection, ("ok", info))
        except Exception:  # reported to the parent, which raises it
            _send(connection, ("error", traceback.format_exc()))


class WorkerPool:
    """``num_workers`` planner processes sharing one (task, world model); one thread each."""

    def __init__(self, task, world_model, num_workers: int, threads_per_worker: int = 1):
        try:
            payload = pickle.dumps((task, world_model), protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, AttributeError, TypeError) as error:
            raise TypeError(
                f"num_workers > 1 sends the task and the world model to worker processes, but they cannot be "
                f"pickled ({error}); define their classes at module level in an importable module"
            ) from error
        # The workers import what this process can (a task defined beside the user's script).
        environment = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        self._connections, self._processes = [], []
        for _ in range(num_workers):
            parent_end, child_end = socket.socketpair()
            process = subprocess.Popen(
                [sys.executable, "-m", "voila.planning.worker", str(child_end.fileno()), str(threads_per_worker)],
                pass_fds=(child_end.fileno(),),
                env=environment,
            )
            child_end.close()
            connection = Connection(parent_end.detach())
            connection.send_bytes(payload)
            self._connections.append(connection)
            self._processes.append(process)
        for i in range(num_workers):
            reply = self._receive(i)
            if reply[0] != "ready":
                self.close()
                raise RuntimeError(
                    f"VOPP worker {i} could not load the task and world model (their classes must be "
                    f"importable: not defined in __main__ or in a function):\n{reply[1]}"
                )

    @property
    def num_workers(self) -> int:
        return len(self._processes)

    @property
    def alive(self) -> bool:
        """Whether every worker process is still running."""
        return bool(self._processes) and all(process.poll() is None for process in self._processes)

    def plan(self, key: int, configs: list, belief: ParticleBelief, budget_s: float) -> list[dict]:
        """Plan ``belief`` in every worker (worker i with ``configs[i]``) for ``budget_s``; returns
        each worker's plan ``info``. Raises ``RuntimeError`` if a worker fails
        or dies."""
        particles = belief.particles.detach().to("cpu", torch.float32).numpy()
        log_weights = belief.log_weights.detach().to("cpu", torch.float32).numpy()
        for connection, config in zip(self._connections, configs):
            _send(connection, ("plan", key, config, particles, log_weights, budget_s))
        replies = [self._receive(i) for i in range(self.num_workers)]
        failures = [(i, reply[1]) for i, reply in enumerate(replies) if reply[0] == "error"]
        if failures:
            i, trace = failures[0]
            raise RuntimeError(f"VOPP worker {i} failed while planning:\n{trace}")
        return [reply[1] for reply in replies]

    def _receive(self, i: int):
        connection, process = self._connections[i], self._processes[i]
        while not connection.poll(_POLL_S):
            if process.poll() is not None:
                break
        try:
            return _recv(connection)
        except (EOFError, OSError):
            raise RuntimeError(
                f"VOPP worker {i} exited (exit code {process.poll()}) before replying; "
                "out of memory? Try fewer num_parallel_sims or num_workers"
            ) from None

    def drop(self, key: int) -> None:
        """Free the workers' planners of ``key`` (a no-op once the pool is closed)."""
        for connection in self._connections:
            try:
                _send(connection, ("drop", key))
            except (BrokenPipeError, OSError):
                pass

    def close(self) -> None:
        for connection in self._connections:
            try:
                _send(connection, ("close",))
            except (BrokenPipeError, OSError):
                pass
        for process in self._processes:
            try:
                process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                process.kill()
        for connection in self._connections:
            connection.close()
        self._connections, self._processes = [], []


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
    """A fresh key for ``planner``'s copies in ``pool``'s workers, freed when it is collected."""
    key = next(_PLANNER_KEYS)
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
