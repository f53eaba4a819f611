"""``voila collect``: offline data from a uniform random policy in the simulator (batched)."""

import json

from voila.problems import make


def register(subparsers) -> None:
    parser = subparsers.add_parser("collect", help="record transitions of a uniform random policy (offline data)")
    parser.add_argument("problem", help="problem name (see `voila envs`)")
    parser.add_argument("--transitions", type=int, default=50_000, help="number of transitions N")
    parser.add_argument("--seed", type=int, default=0, help="seed of the policy, resets and noise")
    parser.add_argument("--out", required=True, help="dataset directory (dataset.safetensors + header.json)")
    parser.add_argument("--envs", type=int, default=256, help="episodes run in parallel")
    parser.add_argument("--episode-length", type=int, default=None, help="steps per episode (default: the task's max)")
    parser.set_defaults(func=run)


def run(args) -> None:
    from voila.learning.data import collect, save_dataset

    problem = make(args.problem)
    data = collect(problem.world_model, problem.task, args.transitions, seed=args.seed, num_envs=args.envs,
                   episode_length=args.episode_length, problem=problem.name)
    path = save_dataset(data, args.out)
    print(json.dumps(data.header, indent=2))
    print(f"dataset written to {path}")
