"""FloorPositioning's short walls with a learned world model: does f_T let blocked moves through,
and does a robot that starts beside a wall get past it?

1. Leaks: every move of a grid of states in the short walls' bands that one of the short walls
   blocks (``floor_positioning.held_moves``, the set ``voila assess`` checks too); the share of f_T
   samples that move by more than 2 cm (``leak``), and per wall (the short walls, the middle wall)
   by more than 1 cm and 2 cm (``leak_by_wall``). ``--sampler diffusion`` samples the diffusion
   teacher instead (25 ODE steps), to tell the teacher's leak from the distillation's.
2. Runs (``--runs-per-start N``): VOPP on the learned model from six states beside a short wall,
   the goal on the other side, the belief concentrated on the true state, at most 45 steps at
   1 s a step; how many reach the goal.

Usage: python benchmarks/short_wall_check.py MODEL_DIR [--sampler diffusion] [--runs-per-start 1] [--first-seed 0] [--json PATH]
"""

import argparse
import json
from pathlib import Path

import torch

import voila
from voila.agent import run_episode
from voila.belief import ParticleBelief
from voila.envs.floor_positioning import held_moves
from voila.learning import load_world_model
from voila.planning import VOPP, VOPPConfig

STARTS = [(1.24, 0.58), (1.23, 0.93), (1.26, 0.55), (0.38, 0.05), (0.36, 0.45), (0.37, 0.07)]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("--samples", type=int, default=8, help="f_T samples per blocked move")
    ap.add_argument("--sampler", choices=("distilled", "diffusion"), default="distilled",
                    help="f_T, or its diffusion teacher at 25 ODE steps")
    ap.add_argument("--runs-per-start", type=int, default=0)
    ap.add_argument("--first-seed", type=int, default=0, help="the runs' seeds are first-seed, first-seed + 1, ...")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    problem = voila.make("floor-positioning")
    model = load_world_model(args.model, sampler=args.sampler, ode_steps=25)
    by_wall = {}
    for wall, (states, actions) in held_moves(problem.true_model).items():
        rep_s, rep_a = states.repeat_interleave(args.samples, 0), actions.repeat_interleave(args.samples)
        moved = (model.sample_next_states(rep_s, rep_a, generator=torch.Generator().manual_seed(0)) - rep_s).norm(dim=1)
        by_wall[wall] = {"moves": int(states.shape[0]), "over_1cm": float((moved > 0.01).float().mean()),
                         "over_2cm": float((moved > 0.02).float().mean())}
    report = {"model": args.model, "sampler": args.sampler, "wall_blocked_moves": by_wall["short walls"]["moves"],
              "samples_per_move": args.samples, "leak": by_wall["short walls"]["over_2cm"], "leak_by_wall": by_wall,
              "runs": []}
    for seed in range(args.first_seed, args.first_seed + args.runs_per_start):
        for x0, y0 in STARTS:
            g = torch.Generator().manual_seed(seed)
            belief = ParticleBelief(torch.tensor([[x0, y0]]) + 0.003 * torch.randn(5000, 2, generator=g))
            planner = VOPP(problem.task, model, VOPPConfig(seed=seed))
            result = run_episode(problem, planner, model, belief, planning_time_s=1.0, seed=seed,
                                 initial_state=torch.tensor([x0, y0]), max_steps=45)
            report["runs"].append({"start": [x0, y0], "seed": seed, "success": result.success, "steps": result.num_steps})
            print(report["runs"][-1], flush=True)
    report["reached_goal"] = sum(r["success"] for r in report["runs"])
    print(json.dumps({k: v for k, v in report.items() if k != "runs"}, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
