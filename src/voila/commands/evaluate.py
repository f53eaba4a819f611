"""``voila evaluate``: N episodes of a planner, summary JSON and a Markdown table."""

from voila.belief import FilterConfig
from voila.experiments.evaluate import PLANNER_NAMES, EvaluationConfig, evaluate, markdown_table
from voila.commands.ray_options import add_ray_option, episode_runner
from voila.options import config_from_args, option_names, parse_options, parse_pairs
from voila.planning import PLANNER_CONFIGS, parse_planner_options
from voila.problems import make


def add_evaluation_options(parser, defaults: EvaluationConfig) -> None:
    """The options of a command that runs episodes, with ``defaults``."""
    parser.add_argument("--planner", default=defaults.planner, choices=PLANNER_NAMES,
                        help="planner (vopp: the paper's) or agent (rsac needs --model RUN_DIR)")
    parser.add_argument("--model", default=defaults.model,
                        help="'true' (the simulator's model) or a learned model directory")
    parser.add_argument("--episodes", type=int, default=defaults.episodes, help="number of test runs")
    parser.add_argument("--planning-time", dest="planning_time_s", type=float, default=defaults.planning_time_s,
                        help="planning seconds per step")
    parser.add_argument("--seed", type=int, default=defaults.seed, help="episode i uses seed + i")
    parser.add_argument("--particles", dest="num_particles", type=int, default=defaults.num_particles,
                        help="particles of the agent's belief")
    parser.add_argument("--lam", type=float, default=defaults.lam,
                        help="lambda: temperature of the filter's and the planner's weights (default: 1 for the true "
                             "model, the problem's learned_lam for a learned one)")
    parser.add_argument("--device", default=defaults.device, help="torch device of the belief and the planner")
    parser.add_argument("--model-dtype", default=defaults.model_dtype, choices=["float32", "bfloat16"],
                        help="dtype of a learned model's networks (bfloat16 uses AMX / tensor cores)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's; 1 is best on a shared 2-core machine)")
    parser.add_argument("--workers", type=int, default=defaults.workers,
                        help="planner processes, one thread each (vopp's root parallelisation; 2 on a 2-core CPU)")
    add_simulations_option(parser)
    parser.add_argument("--planner-option", action="append", default=[], metavar="KEY=VALUE",
                        help="a field of the planner's config (VOPPConfig, GreedyConfig), e.g. leaf_estimate=min; repeatable")
    parser.add_argument("--filter-option", action="append", default=[], metavar="KEY=VALUE",
                        help="a field of the SIR filter's FilterConfig, e.g. roughening=0.1; repeatable")
    parser.add_argument("--planning-task-option", action="append", default=[], metavar="KEY=VALUE",
                        help="a field of the task as the planner sees it (the episode's rewards keep the task's "
                             "own), e.g. collision_margin=0.03 on target-finding; repeatable")
    parser.add_argument("--no-observe-start", dest="observe_start", action="store_false",
                        help="plan the first step from b_0 alone, without the reset's observation o_0")
    parser.add_argument("--split", default=None, help="the problem's split to run in (default: its first evaluation split)")


def add_simulations_option(parser) -> None:
    """``--simulations N``: a fixed simulation budget per plan (``VOPPConfig.simulations``)."""
    parser.add_argument("--simulations", type=int, default=None,
                        help="a fixed budget of N simulations per plan instead of the time budget (vopp): an "
                             "episode's result then depends on its seed alone, on any machine and under any load")


def planner_options_of(args) -> tuple[tuple[str, object], ...]:
    """The planner options of parsed ``args``: ``--planner-option`` pairs, then ``--simulations``."""
    options = parse_planner_options(args.planner, args.planner_option)
    if args.simulations is not None:
        config = PLANNER_CONFIGS.get(args.planner)
        if config is None or "simulations" not in option_names(config):
            raise ValueError(f"--simulations sets a planner's simulation budget (vopp); {args.planner!r} has none")
        options["simulations"] = args.simulations
    return tuple(options.items())


def apply_threads(args) -> None:
    """Set torch's intra-op threads from ``--threads`` when given."""
    if args.threads is not None:
        import torch

        torch.set_num_threads(args.threads)


def config_from(args) -> EvaluationConfig:
    """The :class:`EvaluationConfig` of parsed ``args`` (the options above)."""
    return config_from_args(
        EvaluationConfig, args,
        planner_options=planner_options_of(args),
        filter_options=tuple(parse_options(FilterConfig, args.filter_option, "--filter-option", ("lam",)).items()),
        planning_task_options=tuple(parse_pairs(args.planning_task_option, "--planning-task-option").items()),
    )


def register(subparsers) -> None:
    parser = subparsers.add_parser("evaluate", help="run a planner for N episodes and summarise")
    parser.add_argument("problem", help="problem name (see `voila envs`)")
    add_evaluation_options(parser, EvaluationConfig())
    parser.add_argument("--json", default=None,
                        help="write the summary here; episodes are logged beside it (PATH.episodes.jsonl) as they "
                             "end, and a rerun resumes from there")
    add_ray_option(parser, "each episode as a task")
    parser.set_defaults(func=run, kept=kept)


def kept(args) -> str | None:
    """What an interrupted run has saved (nothing without --json)."""
    return None if args.json is None else f"the finished episodes are logged in {args.json}.episodes.jsonl"


def run(args) -> None:
    apply_threads(args)
    problem = make(args.problem, split=args.split)
    results = evaluate(problem, config_from(args), json_path=args.json, runner=episode_runner(args))
    where = "" if problem.split == "default" else f" ({problem.split})"
    print(markdown_table(results, title=f"{args.planner} / model {args.model} on {args.problem}{where}"))
    if args.json:
        print(f"summary written to {args.json}")
