"""``voila demo``: the main job on an embedded default: the whole method, short.

Collect 50K random-policy transitions, train the ``fast`` profile with shortened schedules, and
plan with VOPP on the learned model for a few test runs, beside the same planner on the
simulator's true model. A few minutes on a 2-core CPU; ``voila experiment`` runs the full thing.
"""

import json

from voila.commands.evaluate import apply_threads
from voila.commands.experiment import add_experiment_options, config_from
from voila.experiments.pipeline import ExperimentConfig, run_experiment

# Shortened training schedules (a quarter of ``fast``): enough for the learned model to plan.
DEMO_TRAINING = {
    "transition_diffusion": {"steps": 1000},
    "transition_distilled": {"steps": 1000},
    "observation_diffusion": {"steps": 1000},
    "observation_distilled": {"steps": 1000},
    "likelihood": {"steps": 200},
}
DEMO = ExperimentConfig(episodes=5, variant_episodes=0, planning_time_s=0.5, train_override=json.dumps(DEMO_TRAINING))
FULL_COMMAND = ("voila experiment floor-positioning --profile fast --out runs/exp-fast --threads 1   "
                "# 100 test runs per model at 1 s a step, about an hour")


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="the main job: the whole method on FloorPositioning, short")
    parser.add_argument("--out", default="runs/demo", help="demo directory (resumed if it exists)")
    add_experiment_options(parser, DEMO)
    parser.set_defaults(func=run)


def run(args) -> None:
    apply_threads(args)
    cfg = config_from(args, "floor-positioning", train_override=DEMO.train_override)
    print(f"VOiLA demo: collect {cfg.transitions} transitions, train the {cfg.profile} profile (shortened), "
          f"then {cfg.episodes} test runs per model at {cfg.planning_time_s} s planning per step -> {args.out}")
    results = run_experiment(cfg, args.out)
    print(results["markdown"])
    print(f"figures: {args.out}/belief_evolution.png, {args.out}/learning_curves.png")
    print(f"the full experiment: {FULL_COMMAND}")
