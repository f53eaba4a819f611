"""``voila baseline rsac PROBLEM``: train recurrent SAC on a problem's Gymnasium environment."""

from __future__ import annotations

from voila.baselines import RSACConfig
from voila.problems import make


def register(subparsers) -> None:
    parser = subparsers.add_parser("baseline", help="train a model-free baseline (recurrent SAC)")
    kinds = parser.add_subparsers(dest="baseline", required=True, metavar="BASELINE")
    rsac = kinds.add_parser(
        "rsac",
        help="recurrent discrete-action SAC (Ni et al. 2022); resumes from --out if it holds a run",
        description="Train recurrent SAC on PROBLEM's Gymnasium environment (observations only). Checkpoints, "
        "curve.csv and curve.png go to --out; running the same command again resumes, and a larger "
        "--transitions extends a finished run.",
    )
    rsac.add_argument("problem", help="problem name (see `voila envs`)")
    rsac.add_argument("--transitions", type=int, required=True, help="environment transitions to train on in total")
    rsac.add_argument("--seed", type=int, default=0, help="seed of the networks, the exploration and the episodes")
    rsac.add_argument("--out", required=True, help="run directory (checkpoints, curve.csv, curve.png)")
    rsac.add_argument("--eval-every", type=int, default=RSACConfig.eval_every, help="transitions between curve points")
    rsac.add_argument("--eval-episodes", type=int, default=RSACConfig.eval_episodes,
                      help="greedy episodes per curve point")
    rsac.add_argument("--updates-per-transition", type=float, default=RSACConfig.updates_per_transition,
                      help="gradient steps per transition (pomdp-baselines' value; one step on 32 episodes of 200 "
                           "steps takes 0.2-0.3 s on one CPU core)")
    rsac.add_argument("--time-limit", type=float, default=None,
                      help="stop once the run's training time (seconds, evaluations not counted, summed over "
                      "resumes) reaches this, e.g. 7200 for the largest budget that trains in two hours")
    rsac.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    rsac.add_argument("--no-progress", action="store_true", help="no progress bar")
    rsac.set_defaults(func=run_rsac, kept=kept)


def kept(args) -> str:
    """What an interrupted run has saved."""
    return f"{args.out} holds the run's last checkpoint"


def run_rsac(args) -> None:
    import gymnasium as gym
    import torch

    import voila  # noqa: F401  (registers the Gymnasium ids)
    from voila.baselines import RSACTrainer

    if args.threads is not None:
        torch.set_num_threads(args.threads)
    problem = make(args.problem)
    config = RSACConfig(seed=args.seed, gamma=problem.task.discount, eval_every=args.eval_every,
                        eval_episodes=args.eval_episodes, updates_per_transition=args.updates_per_transition)
    trainer = RSACTrainer(
        lambda: gym.make(problem.env_id),
        config,
        args.out,
        env_name=problem.name,
        max_steps=problem.task.max_steps,
        progress=not args.no_progress,
    )
    if trainer.transitions:
        print(f"resuming {args.out} at {trainer.transitions} transitions")
    curve = trainer.train(args.transitions, time_limit_s=args.time_limit)
    last = curve[-1]
    print(f"stopped at {trainer.transitions} transitions, {trainer.updates} updates, {trainer.wall_s:.0f} s of training")
    print(
        f"last curve point, {last['transitions']} transitions: success {100 * last['success_rate']:.0f}%, "
        f"avg total discounted reward {last['discounted_return_mean']:.1f} +- {last['discounted_return_se']:.1f} "
        f"({config.eval_episodes} greedy evaluation episodes)"
    )
    print(f"learning curve: {args.out}/curve.csv, {args.out}/curve.png")
