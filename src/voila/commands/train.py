"""``voila train``: train f_T, f_Z and l on a dataset (resumes an interrupted run)."""

import json

import torch


def register(subparsers) -> None:
    parser = subparsers.add_parser("train", help="learn the world model (f_T, f_Z, l) from a dataset")
    parser.add_argument("problem", help="problem name the dataset was collected on")
    parser.add_argument("--data", required=True, help="dataset directory (from `voila collect`)")
    parser.add_argument("--out", required=True, help="model directory (weights, configs, logs); resumed if present")
    parser.add_argument("--profile", default="fast", choices=["paper", "fast"], help="network sizes and schedules")
    parser.add_argument("--seed", type=int, default=0, help="seed of initialisation, batches and noise")
    parser.add_argument("--override", default=None,
                        help='JSON merged into the profile, e.g. \'{"likelihood": {"steps": 100}}\'')
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--device", default="cpu", help="where to train: cpu, cuda or cuda:N")
    parser.set_defaults(func=run, kept=kept)


def kept(args) -> str:
    """What an interrupted training has saved."""
    return f"{args.out} holds the finished components and the running one's last checkpoint"


def run(args) -> None:
    from voila.learning.config import profile_config
    from voila.problems import spec
    from voila.learning.data import load_dataset
    from voila.learning.training import train_world_model, training_device

    device = training_device(args.device)  # before anything is read or written
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    data = load_dataset(args.data)
    if data.header["problem"] != args.problem:
        raise ValueError(f"the dataset at {args.data} was collected on {data.header['problem']!r}, not {args.problem!r}")
    cfg = profile_config(args.profile, args.seed, spec(args.problem).train_override, args.override)
    summary = train_world_model(data, args.out, cfg, data_dir=args.data, device=device)
    print(json.dumps(summary, indent=2))
    print(f"model written to {args.out}; load it with voila.load_world_model({args.out!r})")
