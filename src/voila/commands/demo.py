"""``voila demo``: the main job on an embedded default.

By default it plans with the learned model shipped in the package (``voila.pretrained``, its
files checked against their sha256 first): a few test runs with VOPP on that model and the same
runs on the simulator's true model, their table beside the paper's columns, one learned-model
episode's belief figure, and the commands that train such a model. ``--train`` runs the whole
method instead (``run_experiment``: collect, train the ``fast`` profile, evaluate both models).
"""

from __future__ import annotations

import json
import shlex
import time
from dataclasses import asdict
from pathlib import Path

from voila.commands.evaluate import apply_threads
from voila.commands.experiment import add_experiment_options, config_from
from voila.experiments.evaluate import run_evaluations
from voila.experiments.pipeline import ExperimentConfig, belief_figure, column, prepared, run_experiment, tables
from voila.problems import DEFAULT_PROBLEM

DEMO = ExperimentConfig(episodes=5, variant_episodes=0, planning_time_s=0.5)  # `voila demo --train`
SHIPPED_EPISODES = 2  # test runs per model when planning with the shipped model
FULL_COMMAND = (f"voila experiment {DEFAULT_PROBLEM} --profile fast --out runs/exp-fast --threads 1   "
                "# 100 test runs per model at 1 s a step (its duration: README)")


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help=f"the main job on {DEFAULT_PROBLEM}: plan with the shipped "
                                                "learned model (--train: collect, train and evaluate)")
    parser.add_argument("--out", default="runs/demo", help="demo directory (resumed if it exists)")
    parser.add_argument("--train", action="store_true",
                        help="run the whole method instead: collect, train the profile, evaluate "
                             f"(default --episodes: {SHIPPED_EPISODES} on the shipped model, {DEMO.episodes} with --train)")
    add_experiment_options(parser, DEMO)
    parser.set_defaults(episodes=None, func=run, kept=kept)  # None: the mode's own default (run)


def kept(args) -> str:
    """What an interrupted demo has saved."""
    return f"{args.out} holds what finished (logged episodes; with --train also the data and trained components)"


def run(args) -> None:
    apply_threads(args)
    if args.train:
        args.episodes = DEMO.episodes if args.episodes is None else args.episodes
        cfg = config_from(args, DEFAULT_PROBLEM)
        print(f"VOiLA demo --train: collect {cfg.transitions} transitions, train the {cfg.profile} profile, "
              f"then {cfg.episodes} test runs per model at {cfg.planning_time_s} s planning per step -> {args.out}")
        results = run_experiment(cfg, args.out)
        print(results["markdown"])
        print(f"figures: {args.out}/belief_evolution.png, {args.out}/learning_curves.png")
        print(f"the full experiment: {FULL_COMMAND}")
        return
    args.episodes = SHIPPED_EPISODES if args.episodes is None else args.episodes
    run_shipped(config_from(args, DEFAULT_PROBLEM), Path(args.out))


def training_help(manifest: dict, cfg: ExperimentConfig) -> str:
    """How to train a model like the shipped one: the demo's own pipeline and the manifest's commands."""
    lines = [f"train one yourself: `voila demo --train --threads 1` (collect {cfg.transitions} transitions, "
             f"train the {cfg.profile} profile, evaluate; resumable), or step by step, the commands of the "
             "shipped model:"]
    lines += [f"  {command}" for command in manifest.get("reproduce", [])]
    model_dir = "MODEL_DIR"  # the --out of the train command
    for command in manifest.get("reproduce", []):
        words = shlex.split(command)
        if "train" in words and "--out" in words[:-1]:
            model_dir = words[words.index("--out") + 1]
    lines.append(f"  voila evaluate {cfg.problem} --planner {cfg.planner} --model {model_dir} --episodes 100 "
                 f"--planning-time 1.0 --threads 1 --json results/vopp_learned.json")
    lines.append(f"the full experiment: {FULL_COMMAND}")
    return "\n".join(lines)


def run_shipped(cfg: ExperimentConfig, out: Path) -> dict:
    """``cfg.episodes`` test runs per model with the shipped model and the true one, the table,
    the belief figure of one learned-model episode and ``results.{json,md,csv}`` in ``out``."""
    from voila.learning.io import write_text
    from voila.pretrained import load_pretrained
    from voila.problems import make

    start = time.perf_counter()
    learned = load_pretrained(cfg.problem, device=cfg.device)
    manifest = learned.manifest
    profile = manifest.get("profile") or cfg.profile
    print(f"VOiLA demo: the shipped {profile} model of {cfg.problem} ({learned.directory}, fingerprint "
          f"{manifest['fingerprint'][:16]}, checked), {cfg.episodes} test runs per model at "
          f"{cfg.planning_time_s} s planning per step -> {out}")
    out.mkdir(parents=True, exist_ok=True)
    problem = make(cfg.problem)
    runs = {kind: prepared(cfg, problem, model, out / f"eval_{kind}.json", cfg.episodes, world_model)
            for kind, model, world_model in (("pretrained", str(learned.directory), learned), ("true", "true", None))}
    evaluations = dict(zip(runs, run_evaluations(list(runs.values()), desc=f"{cfg.planner} on {cfg.problem}")))
    header = manifest.get("dataset_header") or {}
    transitions = header.get("num_transitions")
    columns = {
        f"VOiLA ({profile}, shipped learned model)": column(
            evaluations["pretrained"], f"{transitions / 1000:g}K" if transitions else "-",
            header.get("collection_time_s"), (manifest.get("training") or {}).get("total_train_time_s")),
        "same planner, true model": column(evaluations["true"], "-", None, None),
        **problem.spec.paper_columns.get(problem.split, {}),
    }
    md, csv_text = tables(columns)
    md = (f"{cfg.problem}, shipped model: {cfg.episodes} test runs per model, {cfg.planning_time_s} s planning "
          f"per step\n\n{md}\n")

    figure = belief_figure(cfg, problem, str(learned.directory), learned, out / "belief_evolution.png",
                           title=f"{cfg.problem}, shipped learned model ({profile}), test run 0")

    strip = lambda e: {k: v for k, v in e.items() if k != "per_episode"}  # noqa: E731
    results = {
        "config": {**asdict(cfg), "model": str(learned.directory), "model_fingerprint": manifest["fingerprint"]},
        "splits": {problem.split: {"learned": strip(evaluations["pretrained"]),
                                   "true_model": strip(evaluations["true"])}},
        "return_ratio_learned_vs_true": {problem.split: evaluations["pretrained"]["discounted_return_mean"]
                                         / evaluations["true"]["discounted_return_mean"]},
        "wall_time_s": time.perf_counter() - start,
    }
    write_text(out / "results.md", md)
    write_text(out / "results.csv", csv_text)
    write_text(out / "results.json", json.dumps(results, indent=2))
    print(md)
    print(f"results: {out}/results.json, results.csv, results.md; belief figure: {figure}")
    print(training_help(manifest, cfg))
    return {**results, "markdown": md}
