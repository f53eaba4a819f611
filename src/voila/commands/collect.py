"""``voila collect``: offline data from a uniform random policy in the simulator (batched)."""

import json

from voila.commands.ray_options import add_ray_option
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
    parser.add_argument("--shards", type=int, default=None,
                        help="independent shards, merged (default: 1; with --ray, the cluster's CPUs); the dataset "
                             "depends on the seed and the shard count only, and the header records the count")
    add_ray_option(parser, "the shards as tasks", workers=False)
    parser.set_defaults(func=run, kept=kept)


def kept(args) -> str | None:
    """What an interrupted collection has saved (finished shards)."""
    return f"the finished shards are in {args.out}/shards" if (args.shards or 1) > 1 or args.ray else None


def run(args) -> None:
    from voila.learning.data import DATASET_FILE, collect_sharded

    problem = make(args.problem, split=args.split or spec(args.problem).data_split)
    if args.ray is None:
        data = collect_sharded(problem, args.transitions, args.out, seed=args.seed, shards=args.shards or 1,
                               num_envs=args.envs, episode_length=args.episode_length)
    else:
        from voila.cluster import collect_shards_on_ray, connect

        with connect(args.ray) as ray:
            shards = args.shards or max(1, int(ray.cluster_resources().get("CPU", 1)))
            data = collect_sharded(problem, args.transitions, args.out, seed=args.seed, shards=shards,
                                   num_envs=args.envs, episode_length=args.episode_length,
                                   map_shards=collect_shards_on_ray)
    print(json.dumps(data.header, indent=2))
    print(f"dataset written to {args.out}/{DATASET_FILE}")
