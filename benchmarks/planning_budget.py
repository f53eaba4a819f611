"""Does VOPP keep its time budget? Plan time per step over the budget, true and learned models.

    python benchmarks/planning_budget.py --budgets 0.1,0.3,1.0 --episodes 2 --steps 8 --json PATH

For each budget and model (the problem's true model and the shipped learned one, or ``--model
DIR``), ``--episodes`` episodes of ``--steps`` steps at the defaults of ``voila evaluate`` (one
torch thread); prints JSON with, per (model, budget), the mean and the worst ``time_s / budget``
of the plans (``time_s`` as the planner reports it: from the call to the action) and the first
plan's (a fresh planner's, in a fresh process for the first budget), and the search's rate at each
step of an episode (``sim_steps_per_s_by_step``, the mean over the episodes: a fresh planner's
first plans should search as fast as its later ones).
"""

import argparse
import json
import statistics

import torch

import voila
from voila.experiments.evaluate import resolve_world_model
from voila.pretrained import load_pretrained
from voila.problems import DEFAULT_PROBLEM


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problem", default=DEFAULT_PROBLEM)
    parser.add_argument("--model", default=None, help="a learned model's directory (default: the shipped one)")
    parser.add_argument("--budgets", default="0.1,0.3,1.0")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = voila.make(args.problem)
    learned = resolve_world_model(problem, args.model) if args.model else load_pretrained(args.problem)
    models = {"true": problem.true_model, "learned": learned}
    report = {"problem": args.problem, "cpu_capability": torch.backends.cpu.get_cpu_capability(), "runs": {}}
    for budget in (float(b) for b in args.budgets.split(",")):
        for name, world_model in models.items():
            times, rates = [], []
            for seed in range(args.episodes):
                planner = voila.make_planner("vopp", problem.task, world_model, seed=seed)
                belief = problem.initial_belief(5000, generator=torch.Generator().manual_seed(seed + 2))
                result = voila.run_episode(problem, planner, world_model, belief, planning_time_s=budget, seed=seed,
                                           max_steps=args.steps)
                times += [step.planner_info["time_s"] for step in result.steps]
                rates.append([step.planner_info["sim_steps"] / step.planner_info["time_s"] for step in result.steps])
            report["runs"][f"{name}@{budget}"] = {
                "model": name, "budget_s": budget, "plans": len(times),
                "mean_over_budget": statistics.fmean(times) / budget, "worst_over_budget": max(times) / budget,
                "first_over_budget": times[0] / budget,
                "sim_steps_per_s_by_step": [statistics.fmean(r[i] for r in rates if len(r) > i)
                                            for i in range(max(map(len, rates)))],
            }
    text = json.dumps(report, indent=2)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
