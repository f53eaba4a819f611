"""How much a learned model's SIR filter knows, beside the true model's, on the same observations.

Episodes of a problem's split: the evaluation's true start state and o_0 (``agent.episode_start``,
``agent.initial_observation``), then ``--steps`` actions drawn uniformly at random (or one fixed
``--action``) in the split's simulator, stopping where the task ends the episode. The same
observations are filtered by each model from the agent's b_0, with the filter an evaluation of
that model uses (the problem's filter options; lambda 1 for the true model, ``learned_lam`` for a
learned one, or ``--lam``). Per step and state dimension: the median over episodes of the belief
mean's absolute error against the true state and of the belief's standard deviation; per
static dimension, the mean posterior weight on the true value (within 1e-3 of the dimension's
spread in b_0). A filter that knows as much as the true one has the same sd; a smaller error
than sd means an under-confident belief, a larger one an over-confident one. Also the seconds
per update. Prints a Markdown table (first and last step) and writes every number with --json.

Usage: python benchmarks/filter_check.py PROBLEM MODEL_DIR [--split S] [--episodes 40]
       [--first-seed 0] [--steps 5] [--action A] [--particles 5000] [--lam L] [--dtype float32]
       [--json PATH]
"""

import argparse
import json
import statistics
import time

import torch
from tqdm import tqdm

import voila
from voila.agent import episode_start, initial_observation
from voila.experiments.evaluate import EvaluationConfig, filter_config, resolve_world_model


def trajectory(problem, seed: int, steps: int, action: int | None):
    """``[(a_t, s_{t+1}, o_{t+1})]`` after ``(None, s_0, o_0)``, until the task ends it."""
    state, generator = episode_start(problem, seed)
    out = [(None, state, initial_observation(problem, state, seed))]
    pick = torch.Generator().manual_seed(10_000 + seed)
    for _ in range(steps):
        a = action if action is not None else int(torch.randint(problem.simulator.num_actions, (1,), generator=pick))
        actions = torch.tensor([a])
        state = problem.simulator.sample_next_states(state, actions, generator=generator)
        out.append((a, state, problem.simulator.sample_observations(state, actions, generator=generator)))
        if bool(problem.task.is_terminal(state)[0]):
            break
    return out


def moments(belief, truth: torch.Tensor, static: list[int], spread: torch.Tensor) -> dict:
    """Per dimension |E_b[s] - s|, sd_b(s) and, for static dimensions, b(s_j = true s_j)."""
    w = belief.weights.double()[:, None]
    p = belief.particles.double()
    mean = (w * p).sum(0)
    sd = (w * (p - mean) ** 2).sum(0).clamp_min(0).sqrt()
    on_truth = {j: float((w[:, 0] * ((p[:, j] - truth[j]).abs() <= 1e-3 * spread[j] + 1e-12)).sum()) for j in static}
    return {"error": (mean - truth).abs().tolist(), "sd": sd.tolist(), "on_truth": on_truth}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("problem")
    ap.add_argument("model", help="a learned model's directory")
    ap.add_argument("--split", default=None)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--action", type=int, default=None, help="take this action every step (default: uniform)")
    ap.add_argument("--particles", type=int, default=5000)
    ap.add_argument("--lam", type=float, default=None, help="the learned model's lambda (default: learned_lam)")
    ap.add_argument("--dtype", default="float32", help="the learned model's network dtype")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    for name, least in (("episodes", 1), ("steps", 0), ("particles", 1)):
        if getattr(args, name) < least:
            ap.error(f"--{name} must be >= {least}, got {getattr(args, name)}")
    if args.lam is not None and not args.lam > 0:
        ap.error(f"--lam must be positive, got {args.lam}")
    torch.set_num_threads(1)
    problem = voila.make(args.problem, **({"split": args.split} if args.split else {}))
    if args.action is not None and not 0 <= args.action < problem.simulator.num_actions:
        ap.error(f"--action must be an action index in [0, {problem.simulator.num_actions}), got {args.action}")
    models = {"true": ("true", problem.true_model),
              "learned": (args.model, resolve_world_model(problem, args.model, dtype=args.dtype))}
    configs = {k: filter_config(problem, EvaluationConfig(model=m, lam=None if k == "true" else args.lam))
               for k, (m, _) in models.items()}
    kinds = problem.state_kinds
    static = [j for j, k in enumerate(kinds) if k in ("static", "categorical")]
    prior = problem.initial_belief(args.particles, generator=torch.Generator().manual_seed(0)).particles.double()
    spread = prior.std(dim=0)
    records = {k: [] for k in models}  # per model: per episode, per step, moments
    seconds = {k: [] for k in models}
    for seed in tqdm(range(args.first_seed, args.first_seed + args.episodes), desc="episodes", dynamic_ncols=True):
        steps = trajectory(problem, seed, args.steps, args.action)
        for k, (_, world_model) in models.items():
            generator = torch.Generator().manual_seed(seed + 1)
            belief = problem.initial_belief(args.particles, generator=torch.Generator().manual_seed(seed + 2))
            episode = []
            for t, (a, state, o) in enumerate(steps):
                went_on = not bool(problem.task.is_terminal(state)[0])  # as the agent loop: the episode went on
                start = time.perf_counter()
                if a is None:
                    belief = belief.observe(world_model, problem.spec.null_action, o[0], configs[k], generator)
                else:
                    belief = belief.update(world_model, a, o[0], configs[k], generator,
                                           terminal=problem.task.is_terminal if went_on else None)
                seconds[k].append(time.perf_counter() - start)
                episode.append(moments(belief, state[0, : len(kinds)].double(), static, spread))
            records[k].append(episode)
    summary = {"problem": problem.name, "split": problem.split, "model": args.model, "episodes": args.episodes,
               "first_seed": args.first_seed, "steps": args.steps, "action": args.action, "particles": args.particles,
               "lam": {k: c.lam for k, c in configs.items()}, "state_kinds": list(kinds),
               "seconds_per_update": {k: statistics.median(v) for k, v in seconds.items()}, "per_step": {}}
    for k, episodes in records.items():
        rows = []
        for t in range(args.steps + 1):
            at = [e[t] for e in episodes if len(e) > t]
            if not at:
                break
            rows.append({"episodes": len(at),
                         "median_error": [statistics.median(m["error"][j] for m in at) for j in range(len(kinds))],
                         "median_sd": [statistics.median(m["sd"][j] for m in at) for j in range(len(kinds))],
                         "mean_on_truth": {j: statistics.mean(m["on_truth"][j] for m in at) for j in static}})
        summary["per_step"][k] = rows
    last = min(len(summary["per_step"][k]) for k in models) - 1
    print(f"{problem.name} ({problem.split}), {args.episodes} episodes, median over episodes; "
          f"t = 0 after o_0, t = {last} after {last} actions")
    print("| dim | kind | " + " | ".join(f"{k} t={t}: error / sd" for t in (0, last) for k in models) + " |")
    print("|---" * (2 + 2 * len(models)) + "|")
    for j, kind in enumerate(kinds):
        cells = []
        for t in (0, last):
            for k in models:
                row = summary["per_step"][k][t]
                cell = f"{row['median_error'][j]:.3g} / {row['median_sd'][j]:.3g}"
                if j in static:
                    cell += f", b(true) {row['mean_on_truth'][j]:.2f}"
                cells.append(cell)
        print(f"| {j} | {kind} | " + " | ".join(cells) + " |")
    print("seconds per update:", {k: round(v, 4) for k, v in summary["seconds_per_update"].items()})
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)


if __name__ == "__main__":
    main()
