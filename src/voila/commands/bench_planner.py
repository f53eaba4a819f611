"""``voila bench planner``: VOPP's search throughput beside pomdp_py's POMCP, in one process.

VOPP plans from the problem's initial belief at its default configuration (the one ``voila
evaluate`` and ``voila demo`` plan with: the problem's planner options over ``VOPPConfig``'s
defaults) first, then at the default without batch growth
(``num_parallel_sims`` every iteration), then at each tuned ``--tuned`` batch size (that many
every iteration), and pomdp_py's POMCP with the true model after them, all for the same budget, after a warm-up,
``--runs`` times each; the JSON reports medians per configuration and each one's ratio to the one
POMCP reference. With ``--model DIR`` VOPP plans with a learned model (no POMCP reference) and
``model_time_share`` gives the share of the plan inside the model's calls (its networks).
Rates per wall-clock second
(``*_per_s``, the ratio the issue asks for) sit beside rates per CPU-second of the process
(``*_per_cpu_s``, with ``--workers`` the worker processes' CPU time included) and the share of a
core the planner got (``cpu_share``): on a shared machine the wall-clock rates fall with the
load, the CPU-time rates much less. ``--workers 2`` measures VOPP's root parallelisation (one
single-threaded tree per process, ``VOPPConfig.num_workers``); ``--profile`` always profiles one
single-process plan. A *simulation step* is one
world-model transition taken inside the search (tree descent and rollout alike): VOPP reports
it in ``info["sim_steps"]``; for POMCP the port's transition model counts its calls.

The reference is pomdp_py's POMCP (a Cython implementation; ``pip install voila[bench]``) on the
problem's pomdp_py port, the ``"module:function"`` in its spec's ``planning_reference``:
``function(pomdp_py, task) -> (make_agent, transition)``, ``make_agent(particles)`` a
``pomdp_py.Agent`` believing the list of state vectors ``particles``, ``transition`` the agents'
transition model, whose ``steps`` counts its calls. A problem without a port runs with
``--no-reference``. POMCP searches to ``--pomcp-depth`` with random rollouts.
"""

from __future__ import annotations

import json
import random
import statistics
import time
from dataclasses import asdict, replace

import torch

from voila.planning.vopp import VOPP, VOPPConfig
from voila.pomdp import WorldModel
from voila.problems import DEFAULT_PROBLEM, load_reference, make


def _import_pomdp_py():
    try:
        import pomdp_py
    except ImportError as error:  # the benchmark extra is optional
        raise SystemExit(
            "the planner benchmark's reference needs pomdp_py: pip install 'voila[bench]' "
            "(or pip install pomdp-py), or pass --no-reference"
        ) from error
    return pomdp_py


def _reference_model(problem):
    """pomdp_py and the problem's port from its spec's ``planning_reference``: ``-> (pomdp_py,
    make_agent, transition)``; exits naming ``--no-reference`` where there is no port or no pomdp_py."""
    reference = problem.spec.planning_reference
    if reference is None:
        raise SystemExit(
            f"{problem.name} has no pomdp_py port for the POMCP reference (its spec's planning_reference "
            "is None); pass --no-reference"
        )
    pomdp_py = _import_pomdp_py()
    make_agent, transition = load_reference(reference)(pomdp_py, problem.task)
    return pomdp_py, make_agent, transition


def _median_of(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


class TimedWorldModel(WorldModel):
    """A world model that adds the wall-clock seconds of its calls to ``seconds`` (for the share of
    a plan spent in a learned model's networks)."""

    def __init__(self, world_model: WorldModel):
        self.inner, self.seconds = world_model, 0.0
        self.state_dim, self.obs_shape, self.num_actions = world_model.state_dim, world_model.obs_shape, world_model.num_actions

    @property
    def latent_shape(self) -> tuple[int, ...]:
        return self.inner.latent_shape

    def _timed(self, method, *args, **kwargs):
        start = time.perf_counter()
        try:
            return method(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - start

    def sample_next_states(self, states, actions, generator=None):
        return self._timed(self.inner.sample_next_states, states, actions, generator=generator)

    def sample_observations(self, next_states, actions, generator=None):
        return self._timed(self.inner.sample_observations, next_states, actions, generator=generator)

    def log_likelihood(self, next_states, actions, observations):
        return self._timed(self.inner.log_likelihood, next_states, actions, observations)

    def encode_observations(self, observations, actions):
        return self._timed(self.inner.encode_observations, observations, actions)

    def sample_latents(self, next_states, actions, generator=None):
        return self._timed(self.inner.sample_latents, next_states, actions, generator=generator)

    def latent_log_likelihood(self, next_states, actions, latents):
        return self._timed(self.inner.latent_log_likelihood, next_states, actions, latents)

    def likelihood_context(self, next_states, actions):
        return self._timed(self.inner.likelihood_context, next_states, actions)

    def context_log_likelihood(self, next_states, actions, latents, context):
        return self._timed(self.inner.context_log_likelihood, next_states, actions, latents, context)


def run_vopp(problem, config: VOPPConfig, budget_s: float, runs: int, seed: int, world_model=None) -> dict:
    """Median VOPP throughput over ``runs`` plans from b_0 (after one warm-up plan), with the
    problem's true model or ``world_model``; with a single process, ``model_time_share`` is the
    share of the plan's wall-clock time spent inside the world model's calls."""
    timed = TimedWorldModel(world_model or problem.true_model) if config.num_workers == 1 else None
    planner = VOPP(problem.task, timed or world_model or problem.true_model, config)
    belief = problem.initial_belief(2000, generator=torch.Generator().manual_seed(seed))
    planner.plan(belief, budget_s)  # warm-up: allocations, first-call costs
    results = []
    for _ in range(runs):
        cpu = time.process_time()
        if timed is not None:
            timed.seconds = 0.0
        _, info = planner.plan(belief, budget_s)
        cpu = time.process_time() - cpu + info.get("cpu_s", 0.0)  # + the worker processes' CPU time
        results.append(
            {
                "sim_steps_per_s": info["sim_steps"] / info["time_s"],
                "sim_steps_per_cpu_s": info["sim_steps"] / cpu,
                "cpu_share": cpu / info["time_s"],
                "sims_per_s": info["simulations"] / info["time_s"],
                "max_depth_reached": info["max_depth"],
                "tree_nodes": info["tree_nodes"],
                "iterations": info["iterations"],
                "mean_batch": info["simulations"] / info["iterations"],
                **({"model_time_share": timed.seconds / info["time_s"]} if timed is not None else {}),
            }
        )
    return {key: _median_of(results, key) for key in results[0]}


def profile_vopp(problem, config: VOPPConfig, budget_s: float, seed: int, top: int = 15) -> list[dict]:
    """Where one VOPP plan from b_0 spends its time (after a warm-up plan): the ``top`` torch
    operators by self CPU time, each with its share of the profiled total and its call count."""
    from torch.profiler import ProfilerActivity, profile

    planner = VOPP(problem.task, problem.true_model, config)
    belief = problem.initial_belief(2000, generator=torch.Generator().manual_seed(seed))
    planner.plan(belief, budget_s)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        planner.plan(belief, budget_s)
    events = sorted(prof.key_averages(), key=lambda e: -e.self_cpu_time_total)
    total = sum(e.self_cpu_time_total for e in events)
    return [
        {"op": e.key, "self_cpu_share": e.self_cpu_time_total / total, "calls": e.count} for e in events[:top]
    ]


def run_pomcp(problem, budget_s: float, runs: int, depth: int, seed: int) -> dict:
    """Median POMCP throughput over ``runs`` plans from b_0 (after one warm-up plan)."""
    pomdp_py, make_agent, transition = _reference_model(problem)
    random.seed(seed)
    particles = problem.task.sample_initial_states(2000, generator=torch.Generator().manual_seed(seed)).tolist()
    results = []
    for run in range(runs + 1):
        agent = make_agent(particles)
        planner = pomdp_py.POMCP(
            max_depth=depth,
            planning_time=budget_s,
            discount_factor=problem.task.discount,
            exploration_const=100.0,
            rollout_policy=agent.policy_model,
        )
        transition.steps = 0
        start, cpu = time.perf_counter(), time.process_time()
        planner.plan(agent)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        if run == 0:
            continue  # warm-up
        results.append(
            {
                "sim_steps_per_s": transition.steps / elapsed,
                "sim_steps_per_cpu_s": transition.steps / cpu,
                "cpu_share": cpu / elapsed,
                "sims_per_s": planner.last_num_sims / elapsed,
            }
        )
    return {key: _median_of(results, key) for key in results[0]}


def register(bench_subparsers) -> None:
    parser = bench_subparsers.add_parser(
        "planner", help="VOPP search throughput at its defaults (then tuned settings) vs pomdp_py's POMCP (JSON)"
    )
    parser.add_argument(
        "--problem", default=DEFAULT_PROBLEM,
        help="problem name (the POMCP reference needs a pomdp_py port: its spec's planning_reference)",
    )
    parser.add_argument("--model", default="true", help="'true' or a learned model directory (then no POMCP reference)")
    parser.add_argument("--budget", type=float, default=1.0, help="planning seconds per measured plan")
    parser.add_argument("--runs", type=int, default=5, help="measured plans per configuration (median reported)")
    parser.add_argument(
        "--tuned", default="16384", metavar="N[,N...]",
        help="batch sizes of the tuned configurations (that many simulations every iteration), reported after the "
        "default and the default's batch without growth ('' for none)",
    )
    parser.add_argument("--pomcp-depth", type=int, default=VOPPConfig.max_depth, help="POMCP's max_depth")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument(
        "--workers", type=int, default=VOPPConfig.num_workers,
        help="VOPP worker processes of every configuration (root parallelisation, one thread each)",
    )
    parser.add_argument("--device", default="cpu", help="torch device of VOPP")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-reference", action="store_true", help="skip the pomdp_py POMCP reference")
    parser.add_argument("--json", default=None, help="also write the JSON here")
    parser.add_argument(
        "--profile", action="store_true", help="add VOPP's top operators by CPU time at the defaults (one extra plan)"
    )
    parser.set_defaults(func=run)


def evaluated_config(problem, model: str, **fields) -> VOPPConfig:
    """The VOPP configuration ``voila evaluate --model MODEL`` plans ``problem`` with (its
    ``planner_config_options`` and ``likelihood_temperature``), then ``fields``."""
    from voila.experiments.evaluate import EvaluationConfig, likelihood_temperature, planner_config_options

    run = EvaluationConfig(planner="vopp", model=model)
    return VOPPConfig(**{**planner_config_options(problem, run), "lam": likelihood_temperature(problem, run), **fields})


def run(args) -> None:
    if args.runs < 1 or args.budget <= 0:
        raise SystemExit("--runs must be >= 1 and --budget > 0")
    try:
        tuned = [int(n) for n in args.tuned.split(",") if n.strip()]
    except ValueError:
        raise SystemExit(f"--tuned takes comma-separated integers, got {args.tuned!r}") from None
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    problem = make(args.problem)
    with_reference = not args.no_reference and args.model == "true"
    if with_reference:
        _reference_model(problem)  # before the VOPP runs: no port or no pomdp_py exits at once
    world_model = None
    if args.model != "true":
        from voila.experiments.evaluate import resolve_world_model

        world_model = resolve_world_model(problem, args.model, args.device)
    default = evaluated_config(problem, args.model, device=args.device, seed=args.seed, num_workers=args.workers)
    fixed = replace(default, target_iterations=None)  # every iteration num_parallel_sims
    configurations = [
        ("default", default),
        (f"default batch every iteration (no growth): num_parallel_sims {default.num_parallel_sims}", fixed),
    ] + [(f"tuned: num_parallel_sims {n} every iteration", replace(fixed, num_parallel_sims=n)) for n in tuned]
    results = []
    for name, config in configurations:
        vopp = run_vopp(problem, config, args.budget, args.runs, args.seed, world_model)
        results.append({"name": name, "num_parallel_sims": config.num_parallel_sims, **vopp})
    result = {
        "problem": args.problem,
        "model": args.model,
        "budget_s": args.budget,
        "runs": args.runs,
        "torch_threads": torch.get_num_threads(),
        "device": args.device,
        "num_workers": args.workers,
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "configurations": results,
        "vopp_default_config": {k: (str(v) if isinstance(v, torch.dtype) else v) for k, v in asdict(default).items()},
    }
    if args.profile:
        result["profile"] = profile_vopp(problem, replace(default, num_workers=1), args.budget, args.seed)
    if with_reference:
        pomcp = run_pomcp(problem, args.budget, args.runs, args.pomcp_depth, args.seed)
        result["reference"] = {"name": "pomdp_py POMCP", "max_depth": args.pomcp_depth, **pomcp}
        for row in results:
            row["ratio_vs_reference"] = row["sim_steps_per_s"] / pomcp["sim_steps_per_s"]
            row["ratio_vs_reference_cpu"] = row["sim_steps_per_cpu_s"] / pomcp["sim_steps_per_cpu_s"]
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
