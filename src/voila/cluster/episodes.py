"""Test episodes as Ray actor tasks: :class:`RayEpisodes`, a runner for
:func:`voila.experiments.evaluate.run_evaluations`.

Each worker is a Ray actor holding one CPU (``cpus_per_episode``: more for VOPP's own root
parallelisation, ``--workers``) and, where asked, a GPU share. Every evaluation's
:class:`~voila.experiments.evaluate.EpisodeSource` (problem, configuration, world model: a
learned model's weights travel inside it) is put in Ray's object store once; an actor fetches
and builds it the first time it runs one of its episodes and keeps it for the others, so the
model is loaded once per worker, not per episode. The driver hands each actor one episode at a
time and logs results as they come back, so the log (and with it resume) is the local run's.

Faults: an actor whose process dies (killed, out of memory) is restarted by Ray and its episode
retried (up to ``MAX_RESTARTS`` times), so no episode is lost; an episode enters the log only
when its result reaches the driver, and the log is keyed by seed, so none is counted twice. An
episode that raises is caught in the actor: its traceback and seed are printed at once and
returned as a failure, and the other episodes go on.
"""

from __future__ import annotations

import os
import sys
import traceback
from collections import deque

MAX_RESTARTS = 3  # times Ray restarts a worker whose process died (its episode is then retried)


class EpisodeWorker:
    """The body of a Ray worker actor: runs episodes of the sources it is handed, building each
    source's :class:`~voila.experiments.evaluate.EpisodeRunner` once."""

    def __init__(self, threads: int):
        import torch

        torch.set_num_threads(threads)
        self._runners: dict = {}

    def pid(self) -> int:
        return os.getpid()

    def run(self, key, wrapped_source: list, seed: int) -> tuple[str, object]:
        """``("ok", episode)`` or ``("error", traceback)`` for episode ``seed`` of source ``key``
        (``wrapped_source``: its object ref in a list, so that Ray passes the ref, fetched once)."""
        try:
            if key not in self._runners:
                import ray

                from voila.experiments.evaluate import EpisodeRunner

                self._runners[key] = EpisodeRunner(ray.get(wrapped_source[0]))
            return "ok", self._runners[key](seed)
        except Exception:  # reported with its seed; the sweep goes on
            return "error", f"on worker pid {os.getpid()}:\n{traceback.format_exc()}"


class RayEpisodes:
    """Runs episodes on Ray (see the module doc). ``address``: as :func:`voila.cluster.connect`;
    ``workers``: actors (default: the cluster's CPUs // ``cpus_per_episode``, at most one per
    episode); ``gpus_per_episode``: GPU share of each actor (default 1 where a source runs on
    CUDA, else 0). Use it in a ``with`` block to keep one Ray connection over several runs.
    ``worker_pids`` lists the current run's actor processes (for fault tests)."""

    def __init__(self, address: str | None = None, workers: int | None = None, cpus_per_episode: int | None = None,
                 gpus_per_episode: float | None = None, threads: int = 1):
        from voila.cluster import check_reachable, require_ray

        require_ray()
        if address not in (None, "local", "auto"):
            check_reachable(address)  # before any work, so a wrong address costs seconds
        if workers is not None and workers < 1:
            raise ValueError(f"Ray workers must be >= 1, got {workers}")
        self.address, self.workers, self.threads = address, workers, threads
        self.cpus_per_episode, self.gpus_per_episode = cpus_per_episode, gpus_per_episode
        self.worker_pids: list[int] = []
        self._connection = None

    def __enter__(self):
        from voila.cluster import connect

        self._connection = connect(self.address)
        self._connection.__enter__()
        return self

    def __exit__(self, *exc):
        connection, self._connection = self._connection, None
        return connection.__exit__(*exc)

    def run(self, sources: dict, jobs: list[tuple], on_done) -> dict:
        """Run ``jobs`` ((source key, seed) pairs) on Ray, calling ``on_done(job, episode)`` as
        each result arrives; returns ``{job: traceback}`` of the episodes that failed."""
        if not jobs:
            return {}
        from voila.cluster import connect

        with connect(self.address) as ray:
            return self._run(ray, sources, jobs, on_done)

    def _run(self, ray, sources: dict, jobs: list[tuple], on_done) -> dict:
        cpus = self.cpus_per_episode or max(source.config.workers for source in sources.values())
        on_cuda = any(str(source.config.device).startswith("cuda") for source in sources.values())
        gpus = self.gpus_per_episode if self.gpus_per_episode is not None else (1.0 if on_cuda else 0.0)
        available = int(ray.cluster_resources().get("CPU", 1)) // cpus
        count = max(1, min(self.workers or available, len(jobs)))
        actor_class = ray.remote(EpisodeWorker).options(num_cpus=cpus, num_gpus=gpus, max_restarts=MAX_RESTARTS,
                                                        max_task_retries=MAX_RESTARTS)
        refs = {key: ray.put(source) for key, source in sources.items()}
        actors = [actor_class.remote(self.threads) for _ in range(count)]
        failures: dict = {}
        queue, running = deque(jobs), {}

        def submit(actor) -> None:
            job = queue.popleft()
            running[actor.run.remote(job[0], [refs[job[0]]], job[1])] = (actor, job)

        try:
            self.worker_pids = ray.get([actor.pid.remote() for actor in actors])
            for actor in actors:
                if queue:
                    submit(actor)
            while running:
                ready, _ = ray.wait(list(running), num_returns=1)
                actor, job = running.pop(ready[0])
                try:
                    status, value = ray.get(ready[0])
                except ray.exceptions.RayActorError as error:  # the worker died more than MAX_RESTARTS times
                    status, value = "error", f"its Ray worker died {MAX_RESTARTS + 1} times ({error})"
                    actors.remove(actor)
                    actor = None
                if status == "ok":
                    on_done(job, value)
                else:
                    failures[job] = value
                    source = sources[job[0]]
                    print(f"episode seed {job[1]} ({source.problem.name}, {source.config.planner}) failed {value}",
                          file=sys.stderr)
                if queue and actor is not None:
                    submit(actor)
                elif queue and not running:  # every worker is gone
                    while queue:
                        failures[queue.popleft()] = "not run: every Ray worker died"
        finally:
            for actor in actors:
                ray.kill(actor, no_restart=True)
        return failures
