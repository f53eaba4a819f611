"""The ``--ray`` options of the commands that run episodes or collection shards."""

from __future__ import annotations


def add_ray_option(parser, what: str, workers: bool = True) -> None:
    """``--ray [ADDRESS]`` (run ``what`` on Ray, see :func:`voila.cluster.connect`) and, with
    ``workers``, ``--ray-workers`` and ``--ray-gpus``."""
    parser.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                        help=f"run {what} on Ray (needs pip install -e '.[ray]'): no ADDRESS starts a local Ray "
                             "instance, 'auto' joins the cluster `ray start --head` runs on this machine, HOST:PORT "
                             "another cluster's head")
    if workers:
        parser.add_argument("--ray-workers", type=int, default=None,
                            help="Ray worker actors, one episode at a time each (default: the cluster's CPUs)")
        parser.add_argument("--ray-gpus", type=float, default=None,
                            help="GPUs per Ray worker (default: 1 with --device cuda, else 0)")


def episode_runner(args):
    """The episode runner of parsed ``args``: a :class:`voila.cluster.RayEpisodes` with ``--ray``,
    else None (episodes run here, one after another)."""
    if args.ray is None:
        return None
    from voila.cluster import RayEpisodes

    return RayEpisodes(None if args.ray == "local" else args.ray, workers=args.ray_workers,
                       gpus_per_episode=args.ray_gpus, threads=args.threads or 1)
