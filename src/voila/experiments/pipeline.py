"""The whole method on one problem: collect -> train -> evaluate, with the perfect-model reference.

``run_experiment`` writes into ``out``:

- ``data/`` the offline dataset (reused when its header matches), ``model/`` the learned model
  (training resumes from its checkpoints);
- ``eval_learned.json``, ``eval_true.json`` per evaluation split (``eval_SPLIT_learned.json``
  where the problem has named splits) and ``eval_variant_*.json`` per task variant: evaluations
  on fixed seeds, each resuming from its ``.episodes.jsonl`` log;
- ``results.json``, ``results.md`` and ``results.csv`` (``results_SPLIT.csv`` per named split):
  written only once every evaluation is complete, so a partial evaluation is never reported
  as complete;
- ``belief_evolution.png`` (one learned-model episode; ``belief_evolution_SPLIT.png`` another in
  the first evaluation split of each other world, e.g. a "reality" world), ``learning_curves.png``, and where the
  observations are images ``observations.png`` (the observation of a few start states of each
  evaluation split).
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from voila.agent import run_episode
from voila.experiments.evaluate import (
    Evaluation, EvaluationConfig, filter_config, likelihood_temperature, planner_config_options, planning_task,
    run_evaluations)
from voila.experiments.plots import plot_belief_evolution, plot_learning_curves, plot_observation_strip
from voila.learning.io import write_text
from voila.planning import make_planner
from voila.problems import DEFAULT_PROBLEM, make, spec

@dataclass(frozen=True)
class ExperimentConfig:
    """What ``voila experiment`` runs."""

    problem: str = DEFAULT_PROBLEM  # problem name
    profile: str = "fast"  # training profile ("paper" or "fast")
    transitions: int = 50_000  # offline transitions collected with the uniform policy
    seed: int = 0  # seed of collection and training; test run i uses seed + i
    episodes: int | None = None  # test runs per model in each evaluation split (None: the split's own count, else 100)
    variant_episodes: int = 20  # test runs per model on each of the problem's task variants (0: skip)
    planning_time_s: float = 1.0  # planning budget per step
    planner: str = "vopp"  # planner name
    num_particles: int = 5000  # particles of the agent's belief
    lam: float | None = None  # lambda of the SIR filter and the planner's branch weights (None: 1 for the true model, the problem's learned_lam for the learned one)
    device: str = "cpu"  # where the models, belief and planner run
    workers: int = 1  # planner processes (VOPP's root parallelisation, VOPPConfig.num_workers)
    planner_options: tuple[tuple[str, object], ...] = ()  # planner config fields over the problem's defaults
    filter_options: tuple[tuple[str, object], ...] = ()  # FilterConfig fields over the problem's defaults
    train_override: str = ""  # JSON merged into the training profile, e.g. '{"likelihood": {"steps": 100}}'
    figures: bool = True  # draw the figures (belief evolution, learning curves, image observations); False: tables only


def _dataset(cfg: ExperimentConfig, directory: Path):
    from voila.learning import collect_problem, load_dataset, save_dataset
    from voila.learning.data import start_options_of

    try:
        data = load_dataset(directory)
    except FileNotFoundError:
        data = None
    problem = make(cfg.problem, split=spec(cfg.problem).data_split)
    if data is not None:
        header = data.header
        starts = header.get("start_options", {})  # datasets written before it was recorded: none
        if (header.get("problem"), header.get("num_transitions"), header.get("seed"), starts) == (
            cfg.problem, cfg.transitions, cfg.seed, start_options_of(problem)):
            print(f"data: reusing {directory} ({header['num_transitions']} transitions)")
            return data
        raise ValueError(f"{directory} holds another dataset ({header.get('problem')}, "
                         f"{header.get('num_transitions')} transitions, seed {header.get('seed')}, episodes "
                         f"starting with {starts}; this experiment's start with {start_options_of(problem)}); "
                         "use a new --out")
    data = collect_problem(problem, cfg.transitions, seed=cfg.seed)
    save_dataset(data, directory)
    print(f"data: {cfg.transitions} transitions in {data.header['collection_time_s']:.2f} s -> {directory}")
    return data


def prepared(cfg: ExperimentConfig, problem, model: str, path: Path, episodes: int, world_model=None) -> Evaluation:
    """The :class:`Evaluation` of ``episodes`` test runs of ``cfg``'s planner on ``problem`` with
    ``model`` ("true" or a directory; ``world_model`` if already loaded), resumed from and logged
    beside ``path`` (when configuration and model fingerprint match)."""
    config = EvaluationConfig(planner=cfg.planner, model=model, episodes=episodes, planning_time_s=cfg.planning_time_s,
                              seed=cfg.seed, num_particles=cfg.num_particles, lam=cfg.lam, device=cfg.device,
                              workers=cfg.workers, planner_options=cfg.planner_options,
                              filter_options=cfg.filter_options)
    return Evaluation(problem, config, path, world_model)


def column(summary: dict, transitions, collection_time_s, training_time_s) -> dict:
    """A results-table column (``ROWS``' keys) of an evaluation ``summary`` and its model's data costs."""
    return {
        "success_rate": summary["success_rate"],
        "return": f"{summary['discounted_return_mean']:.1f} +- {summary['discounted_return_se']:.1f}",
        "transitions": transitions,
        "collection_time_s": collection_time_s,
        "training_time_s": training_time_s,
        "planning_time_s": summary["planning_time_per_step_mean"],
    }


ROWS = [
    ("success rate (%)", "success_rate", lambda v: f"{100 * v:.0f}"),
    ("avg total discounted reward", "return", str),
    ("transitions for training", "transitions", str),
    ("data collection time (s)", "collection_time_s", lambda v: "-" if v is None else f"{v:,.1f}"),
    ("training time (s)", "training_time_s", lambda v: "-" if v is None else f"{v:,.0f}"),
    ("planning time per step (s)", "planning_time_s", lambda v: "-" if v is None else f"{v:.2f}"),
]


def tables(columns: dict[str, dict]) -> tuple[str, str]:
    """(Markdown, CSV) of ``columns``: name -> {metric key: value}."""
    names = list(columns)
    md = ["| metric | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["metric", *names])
    for label, key, fmt in ROWS:
        cells = [fmt(columns[n][key]) for n in names]
        md.append(f"| {label} | " + " | ".join(cells) + " |")
        writer.writerow([label, *cells])
    return "\n".join(md), buffer.getvalue()


def belief_figure(cfg: ExperimentConfig, problem, model: str, world_model, path: Path, title: str) -> Path:
    """Test run 0 of ``cfg``'s planner with ``world_model`` (of ``model``, "true" or a directory)
    on ``problem`` again, its particles recorded, drawn as a belief-evolution figure at ``path``."""
    figure_config = EvaluationConfig(planner=cfg.planner, model=model, lam=cfg.lam, planner_options=cfg.planner_options,
                                     filter_options=cfg.filter_options)
    planner = make_planner(cfg.planner, planning_task(problem, figure_config), world_model, seed=cfg.seed,
                           lam=likelihood_temperature(problem, figure_config), workers=cfg.workers,
                           options=planner_config_options(problem, figure_config))
    belief = problem.initial_belief(cfg.num_particles, generator=torch.Generator(cfg.device).manual_seed(cfg.seed + 2),
                                    device=cfg.device)
    episode = run_episode(problem, planner, world_model, belief, planning_time_s=cfg.planning_time_s,
                          filter_config=filter_config(problem, figure_config), seed=cfg.seed, record_particles=True)
    return plot_belief_evolution(problem, episode, path, title=title)


def _other_world_splits(problem_spec) -> list[str]:
    """The first evaluation split in each world other than that of the first evaluation split."""
    worlds = {problem_spec.splits[problem_spec.eval_splits[0]].world}
    chosen = []
    for split in problem_spec.eval_splits:
        if problem_spec.splits[split].world not in worlds:
            worlds.add(problem_spec.splits[split].world)
            chosen.append(split)
    return chosen


def split_episodes(cfg: ExperimentConfig, split: str) -> int:
    """Test runs per model on ``split``: ``cfg.episodes`` where given, else the split's own count
    (``Split.episodes``), else 100."""
    if cfg.episodes is not None:
        return cfg.episodes
    return spec(cfg.problem).splits[split].episodes or 100


def _eval_name(split: str, kind: str) -> str:
    """``eval_KIND.json`` for a problem's only, unnamed split, else ``eval_SPLIT_KIND.json``."""
    return f"eval_{kind}.json" if split == "default" else f"eval_{split}_{kind}.json"


def _draw_figures(cfg: ExperimentConfig, problem_spec, first, model_dir: Path, learned, out: Path) -> None:
    """One learned-model episode with its particles (and one in each world the model was not
    trained in), the training losses, and where the observations are images a strip of them."""
    belief_figure(cfg, first, str(model_dir), learned, out / "belief_evolution.png",
                  title=f"{cfg.problem}, learned model ({cfg.profile}), test run 0")
    for split in _other_world_splits(problem_spec):
        belief_figure(cfg, make(cfg.problem, split=split), str(model_dir), learned, out / f"belief_evolution_{split}.png",
                      title=f"{cfg.problem}, split {split}, learned model ({cfg.profile}), test run 0")
    plot_learning_curves(model_dir, out / "learning_curves.png")
    if problem_spec.image:
        plot_observation_strip(cfg.problem, out / "observations.png", seed=cfg.seed)


def run_experiment(cfg: ExperimentConfig, out: str | Path, runner=None) -> dict:
    """collect -> train -> evaluate learned and true models per evaluation split (and on each
    task variant; all their episodes at once, here or on ``runner``, see
    :func:`~voila.experiments.evaluate.run_evaluations`); see the module doc."""
    from voila.learning import load_world_model, train_world_model
    from voila.learning.config import profile_config

    out = Path(out)
    problem_spec = spec(cfg.problem)
    profile_config(cfg.profile, cfg.seed)  # an unknown profile fails before anything is written
    out.mkdir(parents=True, exist_ok=True)
    data = _dataset(cfg, out / "data")
    model_dir = out / "model"
    train_cfg = profile_config(cfg.profile, cfg.seed, problem_spec.train_override, cfg.train_override)
    training = train_world_model(data, model_dir, train_cfg, data_dir=str(out / "data"))
    learned = load_world_model(model_dir, device=cfg.device)
    transitions = f"{cfg.transitions / 1000:g}K"
    collection_time = data.header["collection_time_s"]
    training_time = training["total_train_time_s"]

    # every evaluation (each split, each task variant, learned and true model) prepared, then run
    # together: all their episodes go to the runner at once
    first = make(cfg.problem, split=problem_spec.eval_splits[0])
    runs: dict[tuple[str, str], Evaluation] = {}
    for split in problem_spec.eval_splits:
        problem = make(cfg.problem, split=split)
        episodes = split_episodes(cfg, split)
        runs[split, "learned"] = prepared(cfg, problem, str(model_dir), out / _eval_name(split, "learned"), episodes,
                                          learned)
        runs[split, "true_model"] = prepared(cfg, problem, "true", out / _eval_name(split, "true"), episodes)
    variant_names = list(problem_spec.task_variants) if cfg.variant_episodes > 0 else []
    for variant_name in variant_names:
        variant = make(cfg.problem, split=first.split, **problem_spec.task_variants[variant_name])
        slug = variant_name.replace(" ", "_")
        runs[f"variant {variant_name}", "learned"] = prepared(
            cfg, variant, str(model_dir), out / f"eval_variant_{slug}_learned.json", cfg.variant_episodes, learned)
        runs[f"variant {variant_name}", "true_model"] = prepared(
            cfg, variant, "true", out / f"eval_variant_{slug}_true.json", cfg.variant_episodes)
    finished = dict(zip(runs, run_evaluations(list(runs.values()), runner,
                                              desc=f"{cfg.planner} on {cfg.problem}: {len(runs)} evaluations")))

    evaluations, sections = {}, []
    for split in problem_spec.eval_splits:
        evaluations[split] = {kind: finished[split, kind] for kind in ("learned", "true_model")}
        episodes = evaluations[split]["learned"]["episodes"]
        columns = {
            f"VOiLA ({cfg.profile}, learned)": column(evaluations[split]["learned"], transitions, collection_time,
                                                       training_time),
            "same planner, true model": column(evaluations[split]["true_model"], "-", None, None),
            **problem_spec.paper_columns.get(split, {}),
        }
        md, csv_text = tables(columns)
        heading = "" if split == "default" else f"Split {split} ({problem_spec.splits[split].description}), "
        sections.append((split, f"{heading}{episodes} test runs, {cfg.planning_time_s} s planning per step\n\n{md}",
                         csv_text))
    variants = {}
    for variant_name in variant_names:
        options = problem_spec.task_variants[variant_name]
        result = {kind: finished[f"variant {variant_name}", kind] for kind in ("learned", "true_model")}
        variants[variant_name] = {"options": options, **result}
        md, _ = tables({
            "learned model (not retrained)": column(result["learned"], transitions, None, None),
            "true model": column(result["true_model"], "-", None, None),
        })
        sections.append((f"variant {variant_name}", f"Task variant ({variant_name}: {options}), "
                         f"{cfg.variant_episodes} test runs\n\n{md}", None))

    if cfg.figures:
        _draw_figures(cfg, problem_spec, first, model_dir, learned, out)

    md = f"{cfg.problem}\n\n" + "\n\n".join(text for _, text, _ in sections) + "\n"
    strip = lambda e: {k: v for k, v in e.items() if k != "per_episode"}  # noqa: E731
    results = {
        "config": asdict(cfg),
        "num_transitions": cfg.transitions,
        "collection_time_s": collection_time,
        "training_time_s": training_time,
        "training": training,
        "splits": {split: {kind: strip(e) for kind, e in ev.items()} for split, ev in evaluations.items()},
        "return_ratio_learned_vs_true": {
            split: ev["learned"]["discounted_return_mean"] / ev["true_model"]["discounted_return_mean"]
            for split, ev in evaluations.items()},
    }
    if variants:
        results["variants"] = {name: {"options": v["options"], "learned": strip(v["learned"]),
                                      "true_model": strip(v["true_model"])} for name, v in variants.items()}
    write_text(out / "results.md", md)
    for split, _, csv_text in sections:
        if csv_text is not None:  # one table per evaluation split: results.csv, results_SPLIT.csv
            write_text(out / ("results.csv" if split == "default" else f"results_{split}.csv"), csv_text)
    write_text(out / "results.json", json.dumps(results, indent=2))
    return {**results, "markdown": md}
