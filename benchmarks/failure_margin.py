"""How often a learned f_T's next states fail (terminal without success: a collision) against the
simulator's, as a task field that widens the failure test (TargetFinding's ``collision_margin``,
``voila evaluate --planning-task-option``) grows: the margin at which a learned model's planner
would see collisions as often as the world has them.

Rows (s, a) of a dataset (random-policy states, terminal ones left out); K draws of the simulator
and K of f_T from each. Reported over the rows where some draw of either fails at the largest
value (elsewhere both are 0): the mean failure probability of f_T's draws under the widened test
against the simulator's under the task's own, and the shares of rows where f_T's is more than 0.2
below (failures missed) or above (free moves taken for failures) the simulator's.

Usage: python benchmarks/failure_margin.py PROBLEM MODEL_DIR DATA_DIR [--field collision_margin]
       [--values 0,0.01,0.02,0.03,0.05,0.08] [--rows 20000] [--draws 32] [--seed 5] [--json PATH]
"""

import argparse
import json
from pathlib import Path

import torch

import voila
from voila.learning import load_world_model
from voila.learning.data import load_dataset
from voila.pomdp import unchecked


def failures(task, states: torch.Tensor, draws: int) -> torch.Tensor:
    """Which next states ``[M * K, S]`` fail under ``task``: ``-> [M, K]`` bool."""
    return (task.is_terminal(states) & ~task.is_success(states)).view(-1, draws)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("problem")
    ap.add_argument("model")
    ap.add_argument("data")
    ap.add_argument("--field", default="collision_margin", help="the task field that widens the failure test")
    ap.add_argument("--values", default="0,0.01,0.02,0.03,0.05,0.08")
    ap.add_argument("--rows", type=int, default=20000, help="dataset rows drawn")
    ap.add_argument("--draws", type=int, default=32, help="draws of the simulator and of f_T per row")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    problem = voila.make(args.problem)
    model = load_world_model(args.model)
    data = load_dataset(args.data)
    values = [float(v) for v in args.values.split(",")]
    g = torch.Generator().manual_seed(args.seed)
    pick = torch.randperm(data.states.shape[0], generator=g)[: args.rows]
    s = data.states[pick].double()
    keep = ~problem.task.is_terminal(s)
    s, a = s[keep], data.actions[pick][keep]
    k = args.draws
    S, A = s.repeat_interleave(k, 0), a.repeat_interleave(k)
    with unchecked():
        simulated = problem.simulator.sample_next_states(S, A, generator=g)
        learned = model.sample_next_states(S.to(torch.float32), A, generator=g).double()
    p_sim = failures(problem.task, simulated, k).double().mean(1)
    widest = problem.task_with({args.field: max(values)})
    near = (failures(widest, simulated, k) | failures(widest, learned, k)).any(1)
    rows = []
    for value in values:
        p_learned = failures(problem.task_with({args.field: value}), learned, k).double().mean(1)
        pl, ps = p_learned[near], p_sim[near]
        rows.append({args.field: value, "learned_failure_probability": float(pl.mean()),
                     "simulator_failure_probability": float(ps.mean()),
                     "rows_missed": float((pl < ps - 0.2).double().mean()),
                     "rows_overcautious": float((pl > ps + 0.2).double().mean())})
    out = {"problem": args.problem, "model": args.model, "data": args.data, "rows": int(s.shape[0]),
           "rows_near_failures": int(near.sum()), "draws": k, "by_value": rows,
           "about": "over rows where some draw fails at the largest value: mean P(fail) of f_T's draws under the "
                    "widened test, the simulator's under the task's own; shares of rows where f_T's is > 0.2 below "
                    "(missed) or above (overcautious) the simulator's"}
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")


if __name__ == "__main__":
    main()
