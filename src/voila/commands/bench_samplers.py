"""``voila bench samplers``: throughput of the diffusion vs the distilled samplers (JSON)."""

import json

import torch


def register(bench_subparsers) -> None:
    parser = bench_subparsers.add_parser("samplers", help="diffusion vs distilled sampler throughput")
    parser.add_argument("model", nargs="?", default=None, help="model directory (or use --problem)")
    parser.add_argument("--problem", default=None, help="time untrained networks of the paper's sizes for this problem")
    parser.add_argument("--profile", default="paper", choices=["paper", "fast"], help="sizes used with --problem")
    parser.add_argument("--batch-sizes", default="1024,4096,16384", help="comma-separated batch sizes")
    parser.add_argument("--ode-steps", type=int, default=25, help="DDIM steps of the diffusion sampler")
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per measurement (median)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--json", default=None, help="also write the JSON here")
    parser.set_defaults(func=run)


def run(args) -> None:
    from voila.learning.bench import bench_samplers, fresh_model
    from voila.learning.config import PROFILES
    from voila.learning.io import write_json
    from voila.learning.world_model import load_world_model

    if (args.model is None) == (args.problem is None):
        raise ValueError("give a MODEL_DIR or --problem NAME (not both)")
    if args.model:
        models = {d: load_world_model(args.model, device=args.device, dtype=d, diffusion=True)
                  for d in ("float32", "bfloat16")}
        source = {"model": args.model}
    else:
        cfg = PROFILES[args.profile]
        models = {n: fresh_model(args.problem, cfg, dt, args.device)
                  for n, dt in (("float32", torch.float32), ("bfloat16", torch.bfloat16))}
        source = {"problem": args.problem, "profile": args.profile, "untrained": True}
    sizes = tuple(int(b) for b in args.batch_sizes.split(","))
    result = {**source, **bench_samplers(models, sizes, args.ode_steps, repeats=args.repeats)}
    m = models["float32"]
    result["networks"] = {k: v.config() for k, v in m.components.items() if hasattr(v, "config")}
    print(json.dumps(result, indent=2))
    if args.json:
        write_json(args.json, result)
