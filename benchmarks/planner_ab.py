"""VOPP configurations against pomdp_py's POMCP in alternating rounds, in one process (JSON).

    python benchmarks/planner_ab.py --rounds 5 --config max4096='{"max_parallel_sims": 4096}' \\
        --config 16384/4='{"max_parallel_sims": 16384, "target_iterations": 4}' --json PATH

Each round plans, for every configuration in turn, ``--runs`` times from b_0 with the true model
(``voila bench planner``'s ``run_vopp``: after a warm-up, the median of the runs) and then runs
POMCP the same way right after it, so each configuration's ratio to POMCP is taken from a pair of
measurements seconds apart (on a shared machine the rate of both drifts from minute to minute).
The default configuration (the one ``voila evaluate`` plans with) is always measured, first; a
``--config NAME=JSON`` is the default with those ``VOPPConfig`` fields. Prints per configuration
the median ratio over the rounds, each round's ratio, rates, depth, mean batch and iterations.
Needs the benchmark extra (``make bench-setup``).
"""

import argparse
import json
import statistics
from pathlib import Path

import torch

from voila.commands.bench_planner import evaluated_config, run_pomcp, run_vopp
from voila.problems import DEFAULT_PROBLEM, make


def parse_config(text: str) -> tuple[str, dict]:
    name, sep, fields = text.partition("=")
    if not sep or not name:
        raise SystemExit(f"--config takes NAME=JSON, got {text!r}")
    try:
        parsed = json.loads(fields)
    except json.JSONDecodeError as error:
        raise SystemExit(f"--config {name}: not JSON ({error})") from error
    if not isinstance(parsed, dict):
        raise SystemExit(f"--config {name}: the JSON must be an object of VOPPConfig fields")
    return name, parsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problem", default=DEFAULT_PROBLEM)
    parser.add_argument("--config", action="append", default=[], help="NAME=JSON: the default with these fields")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--runs", type=int, default=3, help="plans per configuration and round (after a warm-up)")
    parser.add_argument("--budget", type=float, default=1.0, help="seconds a plan")
    parser.add_argument("--pomcp-depth", type=int, default=15)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--json", help="also write the report here")
    args = parser.parse_args()
    if args.rounds < 1 or args.runs < 1 or args.budget <= 0:
        raise SystemExit("--rounds and --runs must be >= 1 and --budget > 0")
    torch.set_num_threads(args.threads)
    problem = make(args.problem)
    configs = {"default": evaluated_config(problem, "true")}
    for text in args.config:
        name, fields = parse_config(text)
        if name in configs:
            raise SystemExit(f"--config {name}: that name is taken (the default is always measured, as 'default')")
        configs[name] = evaluated_config(problem, "true", **fields)
    rounds = {name: [] for name in configs}
    for r in range(args.rounds):
        for name, config in configs.items():
            vopp = run_vopp(problem, config, args.budget, args.runs, r)
            pomcp = run_pomcp(problem, args.budget, args.runs, args.pomcp_depth, r)
            rounds[name].append({"ratio": vopp["sim_steps_per_s"] / pomcp["sim_steps_per_s"],
                                 "vopp_sim_steps_per_s": vopp["sim_steps_per_s"],
                                 "pomcp_sim_steps_per_s": pomcp["sim_steps_per_s"],
                                 "max_depth_reached": vopp["max_depth_reached"],
                                 "mean_batch": vopp["mean_batch"], "iterations": vopp["iterations"]})
            print(f"round {r} {name}: {rounds[name][-1]['ratio']:.2f}x", flush=True)
    report = {
        "problem": args.problem, "budget_s": args.budget, "runs": args.runs, "rounds": args.rounds,
        "torch_threads": torch.get_num_threads(), "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "configurations": {name: {"median_ratio": statistics.median(x["ratio"] for x in rows), "rounds": rows}
                           for name, rows in rounds.items()},
    }
    print(json.dumps(report, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
