"""``voila optimum``: how well any policy can do, for problems whose spec names an exact bound
analysis (``ProblemSpec.optimum``): JSON + table."""

import torch

from voila.agent import episode_start
from voila.learning.io import write_json
from voila.problems import load_reference, make, problems, spec


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "optimum", help="upper bounds on any policy's return (exact DP on a relaxed POMDP), where a problem has one"
    )
    parser.add_argument("problem", help="a problem whose description names a bound analysis")
    parser.add_argument("--samples", type=int, default=4000, help="initial states drawn from b_0")
    parser.add_argument("--seed", type=int, default=0, help="seed of the b_0 draws")
    parser.add_argument("--episodes", type=int, default=100,
                        help="also the test states of `voila evaluate` episodes --episode-seed .. + N - 1 (0: none)")
    parser.add_argument("--episode-seed", type=int, default=0, help="first episode seed, as `voila evaluate --seed`")
    parser.add_argument("--json", default=None, help="write the report here")
    parser.set_defaults(func=run)


def run(args) -> None:
    problem = make(args.problem)
    if problem.spec.optimum is None:
        analysed = ", ".join(n for n in problems() if spec(n).optimum is not None)
        raise ValueError(f"{args.problem} has no exact bound analysis; problems with one: {analysed}")
    optimum_report = load_reference(problem.spec.optimum)
    task = problem.task
    sets = {"b_0": task.sample_initial_states(args.samples, generator=torch.Generator().manual_seed(args.seed))}
    if args.episodes:
        seeds = range(args.episode_seed, args.episode_seed + args.episodes)
        sets["test states"] = torch.cat([episode_start(problem, seed)[0] for seed in seeds])
    report = {name: optimum_report(task, states.double()) for name, states in sets.items()}
    labels = {"b_0": f"b_0 ({args.samples} draws)"}
    if args.episodes:
        labels["test states"] = f"seeds {args.episode_seed}-{args.episode_seed + args.episodes - 1}"
    print("| expected total discounted reward | " + " | ".join(labels[k] for k in report) + " |")
    print("|---" * (len(report) + 1) + "|")
    rows = [
        ("fully observed (the ceiling)", "fully_observed"),
        ("relaxed, observed from t = 0", "observed_from_start"),
        ("relaxed, first action blind: bound on any policy", "first_action_blind"),
    ]
    for label, key in rows:
        print(f"| {label} | " + " | ".join(f"{r[key]['mean']:.2f} +- {r[key]['se']:.3f}" for r in report.values()) + " |")
    for name, r in report.items():
        values = ", ".join(f"{problem.spec.action_name(a)} {v:.2f}" for a, v in enumerate(r["per_first_action"]))
        print(f"{labels[name]}, relaxed value of each blind first action: {values}")
    if args.json:
        write_json(args.json, {"problem": args.problem, "samples": args.samples, "seed": args.seed,
                               "episode_seed": args.episode_seed, **report})
