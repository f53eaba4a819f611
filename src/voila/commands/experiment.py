"""``voila experiment``: collect -> train -> evaluate on a problem, beside the perfect model."""

from pathlib import Path

from voila.belief import FilterConfig
from voila.commands.evaluate import add_simulations_option, apply_threads, planner_options_of
from voila.commands.ray_options import add_ray_option, episode_runner
from voila.options import config_from_args, parse_options
from voila.planning import PLANNERS
from voila.experiments.pipeline import ExperimentConfig, run_experiment


def add_experiment_options(parser, defaults: ExperimentConfig) -> None:
    """Options of every command that runs the pipeline, with ``defaults``."""
    parser.add_argument("--profile", default=defaults.profile, choices=["paper", "fast"], help="training profile")
    parser.add_argument("--transitions", type=int, default=defaults.transitions, help="offline transitions")
    parser.add_argument("--episodes", type=int, default=defaults.episodes,
                        help="test runs per model in each evaluation split (default: the count the split "
                             "declares, else 100)")
    parser.add_argument("--variant-episodes", type=int, default=defaults.variant_episodes,
                        help="test runs per model on the task variant (0 skips it)")
    parser.add_argument("--planning-time", dest="planning_time_s", type=float, default=defaults.planning_time_s,
                        help="planning s per step")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="seed of data, training and test runs")
    parser.add_argument("--planner", default=defaults.planner, choices=sorted(PLANNERS),
                        help="planner (vopp: the paper's)")
    parser.add_argument("--particles", dest="num_particles", type=int, default=defaults.num_particles,
                        help="belief particles")
    parser.add_argument("--lam", type=float, default=defaults.lam,
                        help="lambda of the filter's and the planner's weights (default: 1 for the true model, the "
                             "problem's learned_lam for the learned one)")
    parser.add_argument("--device", default=defaults.device, help="torch device")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--workers", type=int, default=defaults.workers,
                        help="planner processes, one thread each (vopp's root parallelisation)")
    add_simulations_option(parser)
    parser.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                        help="a field of the planner's config (VOPPConfig, GreedyConfig); repeatable")
    parser.add_argument("--filter-option", action="append", default=[], metavar="KEY=VALUE",
                        help="a field of the SIR filter's FilterConfig, e.g. roughening=0.1; repeatable")
    parser.add_argument("--train-override", default=defaults.train_override,
                        help='JSON merged into the training profile, e.g. \'{"likelihood": {"steps": 100}}\'')
    parser.add_argument("--no-figures", dest="figures", action="store_false", default=defaults.figures,
                        help="skip the figures (the belief-evolution figure replays a test run): tables only")


def config_from(args, problem: str) -> ExperimentConfig:
    """The :class:`ExperimentConfig` of parsed ``args`` (the options above) for ``problem``."""
    return config_from_args(
        ExperimentConfig, args, problem=problem,
        planner_options=planner_options_of(args),
        filter_options=tuple(parse_options(FilterConfig, args.filter_option, "--filter-option", ("lam",)).items()),
    )


def register(subparsers) -> None:
    parser = subparsers.add_parser("experiment", help="the whole method: collect, train, evaluate (resumable)")
    parser.add_argument("problem", help="problem name (see `voila envs`)")
    parser.add_argument("--out", required=True, help="experiment directory (resumed if it exists)")
    add_experiment_options(parser, ExperimentConfig())
    add_ray_option(parser, "the test episodes as tasks (collection and training stay here)")
    parser.set_defaults(func=run, kept=kept)


def kept(args) -> str:
    """What an interrupted run has saved."""
    return f"{args.out} holds what finished (the data, trained components and checkpoints, logged episodes)"


def run(args) -> None:
    apply_threads(args)
    results = run_experiment(config_from(args, args.problem), args.out, runner=episode_runner(args))
    print(results["markdown"])
    figures = sorted(path.name for path in Path(args.out).glob("*.png"))
    print(f"results in {args.out}/results.json, results.csv, results.md"
          + (f"; figures {', '.join(figures)}" if figures else ""))
