"""The worker side of root parallelisation: what runs inside each worker process.

:class:`voila.planning.parallel.WorkerPool` starts every process with :func:`initialize` (once,
with the pickled task and world model) and then calls :func:`plan` in it; nothing here is meant
to be called by hand. The planner class arrives with the call, pickled by reference, so this
module imports no planner (``vopp`` imports ``parallel``, which imports this module).
"""

from __future__ import annotations

import pickle
import time
import traceback

import torch

from voila.belief import ParticleBelief

_STATE: dict = {}  # this process's task, world model (or the error that loading them raised) and planners


def initialize(payload: bytes, threads: int) -> None:
    """Load ``(task, world_model)`` from ``payload`` and set torch's intra-op threads. A failure
    to load is kept and reported by :func:`ready` (an initializer that raises would only break the
    pool, without the reason)."""
    torch.set_num_threads(threads)
    _STATE.clear()
    _STATE["planners"] = {}
    try:
        _STATE["task"], _STATE["world_model"] = pickle.loads(payload)
    except Exception:
        _STATE["error"] = traceback.format_exc()


def ready() -> str | None:
    """None once the task and world model are loaded, else the traceback of their loading."""
    return _STATE.get("error")


def planner_keys() -> list[int]:
    """The keys of the planners this process holds."""
    return sorted(_STATE["planners"])


def plan(
    key: int, planner_class, config, particles, log_weights, state_kinds, budget_s: float, dropped: tuple[int, ...]
) -> tuple[str, object]:
    """Plan with this process's planner ``key`` (created from ``planner_class(task, world_model,
    config)`` on its first call, then reused, buffers and random stream included): ``("ok", info)``
    with the plan's ``info`` and its CPU seconds ``cpu_s``, or ``("error", traceback)``. The planners
    in ``dropped`` (collected in the parent) are freed first. ``particles`` and ``log_weights`` are
    numpy arrays (a torch tensor would travel through shared memory, slower for these sizes)."""
    planners = _STATE["planners"]
    for gone in dropped:
        planners.pop(gone, None)
    try:
        planner = planners.get(key)
        if planner is None:
            planner = planners[key] = planner_class(_STATE["task"], _STATE["world_model"], config)
        belief = ParticleBelief(torch.from_numpy(particles), torch.from_numpy(log_weights), state_kinds=state_kinds)
        cpu = time.process_time()
        _, info = planner.plan(belief, budget_s)
        info["cpu_s"] = time.process_time() - cpu
        return "ok", info
    except Exception:  # reported to the parent, which raises it with this traceback
        return "error", traceback.format_exc()
