"""``voila sweep``: a grid of evaluation settings over the same seeds, every episode submitted at once."""

from voila.belief import FilterConfig
from voila.commands.evaluate import apply_threads
from voila.commands.ray_options import add_ray_option, episode_runner
from voila.experiments.evaluate import PLANNER_NAMES, EvaluationConfig
from voila.experiments.sweep import Axis, parse_seeds, run_sweep
from voila.options import option_names, parse_options
from voila.planning import PLANNER_CONFIGS, parse_planner_options
from voila.problems import make

# grid flag -> (EvaluationConfig field, value type, lowest value allowed); the flag's text is args.<field>_grid
CONFIG_AXES = {"--lam": ("lam", float, 1e-12), "--planning-time": ("planning_time_s", float, 1e-12),
               "--particles": ("num_particles", int, 1)}


def _values(flag: str, text: str, kind, low) -> tuple:
    """``"a,b,c"`` -> values of ``kind``, each at least ``low``; errors name ``flag``."""
    out = []
    for item in text.split(","):
        try:
            value = kind(item)
        except ValueError:
            raise ValueError(f"{flag} takes comma-separated {kind.__name__} values, got {text!r}") from None
        if not value >= low:
            raise ValueError(f"{flag} values must be >= {low:g}, got {value}")
        out.append(value)
    return tuple(out)


def axes_of(args) -> list[Axis]:
    """The sweep's axes from parsed ``args``: the grid flags, then ``--planner-option`` and
    ``--filter-option`` entries ``KEY=V1,V2,...``; a single value is an axis of one cell."""
    axes = [Axis("config", name, _values(flag, getattr(args, f"{name}_grid"), kind, low))
            for flag, (name, kind, low) in CONFIG_AXES.items() if getattr(args, f"{name}_grid") is not None]
    if args.simulations_grid is not None:
        config = PLANNER_CONFIGS.get(args.planner)
        if config is None or "simulations" not in option_names(config):
            raise ValueError(f"--simulations sets a planner's simulation budget (vopp); {args.planner!r} has none")
        axes.append(Axis("planner", "simulations", _values("--simulations", args.simulations_grid, int, 1)))
    for flag, pairs, kind, parse in (
        ("--planner-option", args.planner_option, "planner", lambda p: parse_planner_options(args.planner, p)),
        ("--filter-option", args.filter_option, "filter",
         lambda p: parse_options(FilterConfig, p, "--filter-option", ("lam",))),
    ):
        for pair in pairs:
            key, _, text = pair.partition("=")
            values = tuple(parse([f"{key}={item}"])[key] for item in text.split(","))
            axes.append(Axis(kind, key, values))
    return axes


def register(subparsers) -> None:
    parser = subparsers.add_parser("sweep", help="a grid of settings over the same episode seeds (resumable)")
    parser.add_argument("problem", help="problem name (see `voila envs`)")
    parser.add_argument("--out", required=True, help="sweep directory: cells/ (one episode log each), sweep.json/md/csv")
    parser.add_argument("--seeds", default="0-19", help="the episode seeds of every cell, FIRST-LAST")
    parser.add_argument("--planner", default="vopp", choices=PLANNER_NAMES, help="planner or agent")
    parser.add_argument("--model", default="true", help="'true' or a learned model directory")
    parser.add_argument("--lam", dest="lam_grid", default=None, metavar="L1,L2,...",
                        help="lambda values (default: 1 for the true model, the problem's learned_lam for a learned one)")
    parser.add_argument("--planning-time", dest="planning_time_s_grid", default=None, metavar="S1,S2,...",
                        help="planning seconds per step (default: 1)")
    parser.add_argument("--particles", dest="num_particles_grid", default=None, metavar="N1,N2,...",
                        help="belief particles (default: 5000)")
    parser.add_argument("--simulations", dest="simulations_grid", default=None, metavar="N1,N2,...",
                        help="fixed simulation budgets per plan (vopp; default: the time budget)")
    parser.add_argument("--planner-option", action="append", default=[], metavar="KEY=V1,V2,...",
                        help="a planner config field and its values; repeatable (one axis each)")
    parser.add_argument("--filter-option", action="append", default=[], metavar="KEY=V1,V2,...",
                        help="a FilterConfig field and its values; repeatable (one axis each)")
    parser.add_argument("--split", default=None, help="the problem's split (default: its first evaluation split)")
    parser.add_argument("--device", default="cpu", help="torch device of the belief and the planner")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (1 on a shared 2-core machine)")
    parser.add_argument("--workers", type=int, default=1, help="planner processes per episode (vopp)")
    add_ray_option(parser, "every episode of every cell as a task")
    parser.set_defaults(func=run, kept=kept)


def kept(args) -> str:
    return f"the finished episodes are logged in {args.out}/cells"


def run(args) -> None:
    apply_threads(args)
    first, episodes = parse_seeds(args.seeds)
    base = EvaluationConfig(planner=args.planner, model=args.model, episodes=episodes, seed=first,
                            device=args.device, workers=args.workers)
    problem = make(args.problem, split=args.split)
    results = run_sweep(problem, base, axes_of(args), args.out, runner=episode_runner(args))
    print(results["markdown"])
    print(f"sweep written to {args.out}/sweep.json, sweep.md, sweep.csv")
