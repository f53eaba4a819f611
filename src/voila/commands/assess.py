"""``voila assess``: learned samplers, f_T's support and the likelihood's ranking against the simulator,
and one table of the models' fidelity (f_Z's moments, f_T's held-move leak and free moves, l's twin calibration)."""

import json
from pathlib import Path

from voila.learning.io import write_json


def register(subparsers) -> None:
    parser = subparsers.add_parser("assess",
                                   help="two-sample distances, f_T support and likelihood ranking vs the simulator")
    parser.add_argument("model", help="model directory (from `voila train`)")
    parser.add_argument("--data", default=None, help="dataset directory (default: the one the model was trained on)")
    parser.add_argument("--json", default=None, help="write the report here")
    parser.add_argument("--conditions", type=int, default=200, help="held-out (s, a) conditions")
    parser.add_argument("--samples", type=int, default=64, help="samples per condition and sampler")
    parser.add_argument("--ode-steps", default="1,2,5,10,25,50,100", help="ODE step counts of the diffusion sampler")
    parser.add_argument("--candidates", type=int, default=64,
                        help="B: candidate states per observation in the likelihood ranking")
    parser.add_argument("--observations", type=int, default=2048,
                        help="held-out observations of the likelihood ranking")
    parser.add_argument("--moment-conditions", type=int, default=400,
                        help="held-out s' of f_Z's mean and noise per reading")
    parser.add_argument("--moment-samples", type=int, default=256, help="draws per s' of each sampler there")
    parser.add_argument("--moment-ode-steps", type=int, default=25, help="ODE steps of the teacher there")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu")
    parser.set_defaults(func=run)


def run(args) -> None:
    from voila.learning.assess import assess, fidelity_table
    from voila.learning.data import load_dataset
    from voila.learning.world_model import load_world_model, read_model_meta
    from voila.problems import make, spec

    meta = read_model_meta(args.model)
    data_dir = args.data or meta.get("dataset_dir")
    if not data_dir or not Path(data_dir).exists():
        raise FileNotFoundError(f"the model's dataset {data_dir!r} is not there; pass --data DIR")
    data = load_dataset(data_dir)
    cfg = meta["train_config"]
    train, held = data.split(cfg["holdout_fraction"], cfg["seed"])
    model = load_world_model(args.model, device=args.device, diffusion=True)
    bf16 = load_world_model(args.model, device=args.device, dtype="bfloat16")
    steps = tuple(int(x) for x in args.ode_steps.split(","))
    # the simulator of the world the data came from (its split), with the problem's radii and state kinds
    problem = make(meta["problem"], split=data.header.get("split") or spec(meta["problem"]).data_split)
    report = assess(model, problem, held, conditions=args.conditions, samples=args.samples, steps=steps,
                    candidates=args.candidates, observations=args.observations, seed=args.seed, bf16_model=bf16,
                    moment_conditions=args.moment_conditions, moment_samples=args.moment_samples,
                    moment_ode_steps=args.moment_ode_steps, train=train)
    report["model"] = str(args.model)
    report["fidelity_table"] = fidelity_table(report, problem.spec.observation_names)
    print(json.dumps(report, indent=2))
    print(report["fidelity_table"])
    if args.json:
        write_json(args.json, report)
        print(f"report written to {args.json}")
