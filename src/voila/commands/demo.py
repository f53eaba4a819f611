"""``voila demo``: the main job on an embedded default: the whole method, short.

Collect 50K random-policy transitions, train the ``fast`` profile (about 3 minutes on one core),
and plan with VOPP on the learned model for a few test runs at half the paper's planning time,
beside the same planner on the simulator's true model. About 7 minutes on a 2-core CPU;
``voila experiment`` runs the full thing (100 test runs per model at 1 s a step).
"""

from voila.commands.evaluate import apply_threads
from voila.commands.experiment import add_experiment_options, config_from
from voila.experiments.pipeline import ExperimentConfig, run_experiment

# The fast profile as it is: a quarter of its schedule trained in 50 s, but that model timed out
# in 1 of its first 2 test runs; the whole schedule's reached the goal in 100 of 100 (README).
DEMO = ExperimentConfig(episodes=5, variant_episodes=0, planning_time_s=0.5)
FULL_COMMAND = ("voila experiment floor-positioning --profile fast --out runs/exp-fast --threads 1   "
                "# 100 test runs per model at 1 s a step, about 100 minutes here")


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="the main job: the whole method on FloorPositioning, short")
    parser.add_argument("--out", default="runs/demo", help="demo directory (resumed if it exists)")
    add_experiment_options(parser, DEMO)
    parser.set_defaults(func=run)


def run(args) -> None:
    apply_threads(args)
    cfg = config_from(args, "floor-positioning")
    print(f"VOiLA demo: collect {cfg.transitions} transitions, train the {cfg.profile} profile, "
          f"then {cfg.episodes} test runs per model at {cfg.planning_time_s} s planning per step -> {args.out}")
    results = run_experiment(cfg, args.out)
    print(results["markdown"])
    print(f"figures: {args.out}/belief_evolution.png, {args.out}/learning_curves.png")
    print(f"the full experiment: {FULL_COMMAND}")
