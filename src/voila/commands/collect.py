"""``voila collect``: offline data from a uniform random policy in the simulator (batched)."""

import json

from voila.problems import make, spec


def register(subparsers) -> None:
    parser = subparsers.add_parser("collect", help="record transitions of a uniform random policy (offline data)")
    parser.add_argument("problem", help="problem name (see `voila envs`)")
    parser.add_argument("--transitions", type=int, default=50_000, help="number of transitions N")
    parser.add_argument("--seed", type=int, default=0, help="seed of the policy, resets and noise")
    parser.add_argument("--out", required=True, help="dataset directory (dataset.safetensors + header.json)")
    parser.add_argument("--split", default=None, help="the split to collect in (default: the problem's data split)")
    parser.add_argument("--envs", type=int, default=None, help="episodes run in parallel (default: the problem's)")
    parser.add_argument("--episode-length", type=int, default=None,
                        help="steps per episode (default: the problem's, else the task's max)")
    parser.set_defaults(func=run)


def run(args) -> None:
    from voila.learning.data import collect_problem, save_dataset

    problem = make(args.problem, split=args.split or spec(args.problem).data_split)
    data = collect_problem(problem, args.transitions, seed=args.seed, num_envs=args.envs,
                           episode_length=args.episode_length)
    path = save_dataset(data, args.out)
    print(json.dumps(data.header, indent=2))
    print(f"dataset written to {path}")
