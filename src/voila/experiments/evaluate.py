"""Evaluation runs: N episodes of a planner on a problem, their summary, JSON and a Markdown table.

Finished episodes are appended to ``<json>.episodes.jsonl`` as they end, so an interrupted run
resumes where it stopped (episodes of another configuration, model or planner option in that
file are not reused), and the summary JSON is written only once every episode is done.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path

import torch
from tqdm import tqdm

from voila.agent import run_episode, summarize
from voila.baselines import episode_runner
from voila.belief import FilterConfig
from voila.learning.io import write_text
from voila.planning import make_planner
from voila.pomdp import WorldModel
from voila.problems import Problem


@dataclass(frozen=True)
class EvaluationConfig:
    """What an evaluation run does."""

    planner: str = "greedy"  # planner name (voila.planning.PLANNERS)
    model: str = "true"  # "true" (the simulator's model) or a learned model's directory
    episodes: int = 100  # number of test runs
    planning_time_s: float = 1.0  # planning budget per step
    seed: int = 0  # episode i uses seed + i (initial state, noise, filter, planner)
    num_particles: int = 5000  # particles of the agent's belief
    lam: float = 1.0  # lambda of the SIR filter
    device: str = "cpu"  # where the belief and the planner run
    model_dtype: str = "float32"  # a learned model's network dtype: "float32" or "bfloat16" (AMX / tensor cores)
    workers: int = 1  # planner processes (VOPP's root parallelisation, VOPPConfig.num_workers)
    planner_options: tuple[tuple[str, object], ...] = ()  # planner config fields over the problem's defaults, (key, value) pairs
    filter_options: tuple[tuple[str, object], ...] = ()  # FilterConfig fields over the problem's defaults, (key, value) pairs
    observe_start: bool = True  # update b_0 by o_0 (the reset's reading) before the first plan


def resolve_world_model(problem: Problem, model: str, device: str = "cpu", dtype: str = "float32") -> WorldModel:
    """``"true"`` -> the model the problem gives the agent as true (its reference world, never a
    "reality" variant); otherwise a learned model's directory, its networks in ``dtype``."""
    if model == "true":
        if dtype != "float32":
            raise ValueError(f"the model dtype applies to learned models only; the true model got {dtype!r}")
        return problem.true_model
    if not Path(model).is_dir():
        raise FileNotFoundError(f"--model must be 'true' or a trained model's directory; {model!r} is neither")
    from voila.learning import load_world_model

    return load_world_model(model, device=device, dtype=dtype)


def model_fingerprint(model: str) -> str:
    """A digest of a model directory's JSON files (configs, training summaries, checkpoint
    pointers), so that an evaluation log of a retrained model is not resumed as if it were the
    same model; ``"true"`` for the simulator's model."""
    if model == "true":
        return "true"
    digest = hashlib.sha256()
    for path in sorted(Path(model).glob("*.json")):
        digest.update(path.name.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def planner_options(planner) -> dict | None:
    """A planner's configuration other than its seed (JSON-ready), for the header of an episode
    log: a log written under other planner defaults (say, before a change of ``VOPPConfig``) is
    then not resumed as if it were this planner's. ``None`` for a planner without a dataclass
    ``config``."""
    config = getattr(planner, "config", None)
    if config is None or not is_dataclass(config):
        return None
    plain = (bool, int, float, str, type(None))
    return {k: v if isinstance(v, plain) else str(v) for k, v in asdict(config).items() if k != "seed"}


def markdown_table(summary: dict, title: str = "") -> str:
    """A two-column Markdown table of a summary."""
    rows = [
        ("episodes", f"{summary['episodes']}"),
        ("success rate (%)", f"{100 * summary['success_rate']:.1f}"),
        (
            "avg total discounted reward",
            f"{summary['discounted_return_mean']:.1f} +- {summary['discounted_return_se']:.1f}",
        ),
        ("steps (mean)", f"{summary['steps_mean']:.1f}"),
        ("planning time per step (s)", f"{summary['planning_time_per_step_mean']:.3f}"),
    ]
    lines = [f"| {title or 'metric'} | value |", "|---|---|", *(f"| {k} | {v} |" for k, v in rows)]
    return "\n".join(lines)


def planner_config_options(problem: Problem, config: EvaluationConfig) -> dict:
    """The planner's config fields: the problem's defaults for this planner, then the run's own."""
    return {**problem.spec.planner_options.get(config.planner, {}), **dict(config.planner_options)}


def filter_config(problem: Problem, config: EvaluationConfig) -> FilterConfig:
    """The SIR filter's settings: the problem's defaults, then the run's options and lambda."""
    return FilterConfig(**{**problem.spec.filter_options, **dict(config.filter_options), "lam": config.lam})


def evaluate(
    problem: Problem,
    config: EvaluationConfig,
    json_path: str | Path | None = None,
    progress: bool = True,
    world_model: WorldModel | None = None,
    on_episode: Callable[[int, dict], None] | None = None,
) -> dict:
    """Run ``config.episodes`` episodes; returns ``{**summary, "config": ..., "per_episode": [...]}``."""
    if config.episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {config.episodes}")
    run_agent = episode_runner(problem, config.planner, config.model)  # None for a belief planner
    if run_agent is not None and config.model_dtype != "float32":
        raise ValueError(f"the model dtype applies to learned world models, not to the {config.planner!r} agent")
    if run_agent is not None and config.workers != 1:
        raise ValueError(f"workers apply to planners, not to the {config.planner!r} agent")
    if run_agent is None:
        world_model = world_model or resolve_world_model(problem, config.model, config.device, config.model_dtype)
    header = {"problem": problem.name, "split": problem.split, **asdict(config),
              "model_fingerprint": model_fingerprint(config.model)}
    options = planner_config_options(problem, config)
    filter_settings = filter_config(problem, config)
    if run_agent is None:
        probe = make_planner(
            config.planner, problem.task, world_model, seed=config.seed, lam=config.lam, workers=config.workers,
            options=options,
        )
        header["planner_options"] = planner_options(probe)
    header = json.loads(json.dumps(header))  # as the log holds it (tuples become lists)
    done: list[dict] = []
    log_path = Path(str(json_path) + ".episodes.jsonl") if json_path else None
    if log_path is not None:
        log_path.parent.mkdir(parents=True, exist_ok=True)
        if log_path.exists():
            lines = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
            if lines and lines[0].get("header") == header:
                done = [line["episode"] for line in lines[1:]][: config.episodes]
        if not done:
            log_path.write_text(json.dumps({"header": header}) + "\n")
    bar = tqdm(total=config.episodes, initial=len(done), desc=f"{config.planner} on {problem.name}", disable=not progress)
    for i in range(len(done), config.episodes):
        seed = config.seed + i
        if run_agent is not None:
            result = run_agent(seed)
        else:
            planner = make_planner(
                config.planner, problem.task, world_model, seed=seed, lam=config.lam, workers=config.workers,
                options=options,
            )
            generator = torch.Generator(config.device).manual_seed(seed + 2)
            belief = problem.initial_belief(config.num_particles, generator=generator, device=config.device)
            result = run_episode(
                problem,
                planner,
                world_model,
                belief,
                planning_time_s=config.planning_time_s,
                filter_config=filter_settings,
                seed=seed,
                observe_start=config.observe_start,
            )
        episode = {"index": i, "seed": seed, **result.totals()}
        done.append(episode)
        if log_path is not None:
            with log_path.open("a") as f:
                f.write(json.dumps({"episode": episode}) + "\n")
        if on_episode is not None:
            on_episode(i, episode)
        bar.update(1)
        bar.set_postfix(success=f"{sum(e['success'] for e in done)}/{len(done)}", ret=f"{episode['discounted_return']:.1f}")
    bar.close()
    results = {**summarize(done), "config": header, "per_episode": done}
    if json_path is not None:
        write_text(json_path, json.dumps(results, indent=2))
    return results
