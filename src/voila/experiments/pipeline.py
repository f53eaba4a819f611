"""The whole method on one problem: collect -> train -> evaluate, with the perfect-model reference.

``run_experiment`` writes into ``out``:

- ``data/`` the offline dataset (reused when its header matches), ``model/`` the learned model
  (training resumes from its checkpoints);
- ``eval_learned.json``, ``eval_true.json`` (and ``eval_variant_*.json``): evaluations on fixed
  seeds, each resuming from its ``.episodes.jsonl`` log;
- ``results.json``, ``results.csv``, ``results.md``: written only once every evaluation is
  complete, so a partial evaluation is never reported as complete;
- ``belief_evolution.png`` (one learned-model episode), ``learning_curves.png``.
"""

from __future__ import annotations

import csv
import io
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from voila.agent import run_episode
from voila.belief import FilterConfig
from voila.experiments.evaluate import EvaluationConfig, evaluate
from voila.experiments.plots import plot_belief_evolution, plot_learning_curves
from voila.planning import make_planner
from voila.problems import make

# The paper's table 1 (FloorPositioning, 100 test runs): metric -> (VOiLA, recurrent SAC, VTS).
PAPER_COLUMNS = {
    "floor-positioning": {
        "paper VOiLA": {"success_rate": 1.00, "return": "57.7 +- 2.2", "transitions": "50K",
                        "collection_time_s": 1.9, "training_time_s": 2207, "planning_time_s": 1.0},
        "paper recurrent SAC": {"success_rate": 1.00, "return": "63.8 +- 1.0", "transitions": "2.6M",
                                "collection_time_s": 84.2, "training_time_s": 2348, "planning_time_s": 0.01},
        "paper VTS": {"success_rate": 0.91, "return": "34.9 +- 13.7", "transitions": "32M",
                      "collection_time_s": 494.1, "training_time_s": 3724, "planning_time_s": 1.0},
    }
}

# Task variants over the same world, to show one learned model serving other tasks unretrained.
TASK_VARIANTS = {
    "floor-positioning": (
        "swapped goals",
        {"true_goals": ((0.0, 0.25), (2.0, 0.75)), "false_goals": ((2.0, 0.25), (0.0, 0.75))},
    ),
}


@dataclass(frozen=True)
class ExperimentConfig:
    """What ``voila experiment`` runs."""

    problem: str = "floor-positioning"  # problem name
    profile: str = "fast"  # training profile ("paper" or "fast")
    transitions: int = 50_000  # offline transitions collected with the uniform policy
    collect_envs: int = 50  # parallel random-policy episodes while collecting
    collect_episode_length: int = 1000  # steps per collected episode (long ones reach the arena's edges)
    seed: int = 0  # seed of collection and training; test run i uses seed + i
    episodes: int = 100  # test runs per model
    variant_episodes: int = 20  # test runs per model on the task variant (0: skip)
    planning_time_s: float = 1.0  # planning budget per step
    planner: str = "vopp"  # planner name
    num_particles: int = 5000  # particles of the agent's belief
    lam: float = 1.0  # lambda of the SIR filter (and of the planner's branch weights)
    device: str = "cpu"  # where the models, belief and planner run
    workers: int = 1  # planner processes (VOPP's root parallelisation, VOPPConfig.num_workers)
    train_override: str = ""  # JSON merged into the training profile, e.g. '{"likelihood": {"steps": 100}}'


def _dataset(cfg: ExperimentConfig, directory: Path):
    from voila.learning import collect, load_dataset, save_dataset

    try:
        data = load_dataset(directory)
    except FileNotFoundError:
        data = None
    if data is not None:
        header = data.header
        if (header.get("problem"), header.get("num_transitions"), header.get("seed")) == (
            cfg.problem, cfg.transitions, cfg.seed):
            print(f"data: reusing {directory} ({header['num_transitions']} transitions)")
            return data
        raise ValueError(f"{directory} holds another dataset ({header.get('problem')}, "
                         f"{header.get('num_transitions')} transitions, seed {header.get('seed')}); use a new --out")
    problem = make(cfg.problem)
    data = collect(problem.world_model, problem.task, cfg.transitions, seed=cfg.seed, num_envs=cfg.collect_envs,
                   episode_length=cfg.collect_episode_length, problem=cfg.problem)
    save_dataset(data, directory)
    print(f"data: {cfg.transitions} transitions in {data.header['collection_time_s']:.2f} s -> {directory}")
    return data


def _evaluation(cfg: ExperimentConfig, problem, model: str, path: Path, episodes: int, world_model=None) -> dict:
    config = EvaluationConfig(planner=cfg.planner, model=model, episodes=episodes, planning_time_s=cfg.planning_time_s,
                              seed=cfg.seed, num_particles=cfg.num_particles, lam=cfg.lam, device=cfg.device,
                              workers=cfg.workers)
    # evaluate() resumes from the episode log when config and model fingerprint match
    return evaluate(problem, config, json_path=path, world_model=world_model)


def _column(summary: dict, transitions, collection_time_s, training_time_s) -> dict:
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


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_experiment(cfg: ExperimentConfig, out: str | Path) -> dict:
    """collect -> train -> evaluate learned and true models (and a task variant); see module doc."""
    from voila.learning import PROFILES, load_world_model, train_world_model

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.profile not in PROFILES:
        raise KeyError(f"unknown profile {cfg.profile!r}; known profiles: {', '.join(sorted(PROFILES))}")
    problem = make(cfg.problem)
    data = _dataset(cfg, out / "data")
    model_dir = out / "model"
    train_cfg = PROFILES[cfg.profile].replace(seed=cfg.seed)
    if cfg.train_override:
        train_cfg = train_cfg.override(json.loads(cfg.train_override)).replace(profile=f"{cfg.profile}+override")
    training = train_world_model(data, model_dir, train_cfg, data_dir=str(out / "data"))
    learned = load_world_model(model_dir, device=cfg.device)
    transitions = f"{cfg.transitions / 1000:g}K"
    collection_time = data.header["collection_time_s"]
    training_time = training["total_train_time_s"]

    evaluations = {
        "learned": _evaluation(cfg, problem, str(model_dir), out / "eval_learned.json", cfg.episodes, learned),
        "true_model": _evaluation(cfg, problem, "true", out / "eval_true.json", cfg.episodes),
    }
    columns = {
        f"VOiLA ({cfg.profile}, learned)": _column(evaluations["learned"], transitions, collection_time, training_time),
        "same planner, true model": _column(evaluations["true_model"], "-", None, None),
        **PAPER_COLUMNS.get(cfg.problem, {}),
    }
    variant_md = ""
    if cfg.variant_episodes > 0 and cfg.problem in TASK_VARIANTS:
        variant_name, options = TASK_VARIANTS[cfg.problem]
        variant = make(cfg.problem, **options)
        evaluations["variant"] = {
            "name": variant_name,
            "options": options,
            "learned": _evaluation(cfg, variant, str(model_dir), out / "eval_variant_learned.json", cfg.variant_episodes, learned),
            "true_model": _evaluation(cfg, variant, "true", out / "eval_variant_true.json", cfg.variant_episodes),
        }
        variant_md, _ = tables({
            "learned model (not retrained)": _column(evaluations["variant"]["learned"], transitions, None, None),
            "true model": _column(evaluations["variant"]["true_model"], "-", None, None),
        })
        variant_md = f"\n\nTask variant ({variant_name}: {options}):\n\n" + variant_md

    # figures: one learned-model episode with its particles, and the training losses
    planner = make_planner(cfg.planner, problem.task, learned, seed=cfg.seed, lam=cfg.lam, workers=cfg.workers)
    belief = problem.initial_belief(cfg.num_particles, generator=torch.Generator(cfg.device).manual_seed(cfg.seed + 2),
                                    device=cfg.device)
    episode = run_episode(problem, planner, learned, belief, planning_time_s=cfg.planning_time_s,
                          filter_config=FilterConfig(lam=cfg.lam), seed=cfg.seed, record_particles=True)
    plot_belief_evolution(problem, episode, out / "belief_evolution.png",
                          title=f"{cfg.problem}, learned model ({cfg.profile}), test run 0")
    plot_learning_curves(model_dir, out / "learning_curves.png")

    md, csv_text = tables(columns)
    md = f"{cfg.problem}: {cfg.episodes} test runs, {cfg.planning_time_s} s planning per step\n\n{md}{variant_md}\n"
    strip = lambda e: {k: v for k, v in e.items() if k != "per_episode"}  # noqa: E731
    results = {
        "config": asdict(cfg),
        "num_transitions": cfg.transitions,
        "collection_time_s": collection_time,
        "training_time_s": training_time,
        "training": training,
        "learned": strip(evaluations["learned"]),
        "true_model": strip(evaluations["true_model"]),
        "return_ratio_learned_vs_true": (evaluations["learned"]["discounted_return_mean"]
                                         / evaluations["true_model"]["discounted_return_mean"]),
    }
    if "variant" in evaluations:
        v = evaluations["variant"]
        results["variant"] = {"name": v["name"], "learned": strip(v["learned"]), "true_model": strip(v["true_model"])}
    _atomic_write(out / "results.md", md)
    _atomic_write(out / "results.csv", csv_text)
    _atomic_write(out / "results.json", json.dumps(results, indent=2))
    return {**results, "markdown": md}
