"""How a learned likelihood ranks the true start state of an image problem: for N states from
the split's start distribution (the reset's state, and the same after one step of action 0), the
rank of each state's l(s', a, z) for its own observation among all N states' (0 = first), with
the learned model's residual size |r|^2 per latent dimension (r = (z - mu(s')) / sigma_r).
Prints JSON. Usage: python benchmarks/start_ranking.py PROBLEM MODEL_DIR [--split S] [--states 200]
[--observations 50]
"""

import argparse
import json

import torch

import voila
from voila.learning import load_world_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem")
    ap.add_argument("model")
    ap.add_argument("--split", default=None)
    ap.add_argument("--states", type=int, default=200)
    ap.add_argument("--observations", type=int, default=50)
    args = ap.parse_args()
    torch.set_num_threads(1)
    problem = voila.make(args.problem, split=args.split)
    wm = load_world_model(args.model)
    g = torch.Generator().manual_seed(0)
    n, m = args.states, args.observations
    start = problem.sample_start_states(n, generator=g)
    out = {"problem": args.problem, "split": problem.split, "model": args.model, "states": n, "observations": m}
    for name, moved in (("reset", False), ("after one step of action 0", True)):
        s = problem.simulator.sample_next_states(start, torch.zeros(n, dtype=torch.long), g) if moved else start
        a = torch.full((n,), problem.null_action)
        z = wm.encode_observations(problem.simulator.sample_observations(s, a, g), a)
        r = (z - wm.l.mu(wm.observed_states(s.float()), a)) / wm.l.resid_std
        scores = torch.stack([wm.latent_log_likelihood(s.float(), a, z[i:i + 1].expand(n, -1)) for i in range(m)])
        rank = (scores > scores[torch.arange(m), torch.arange(m)][:, None]).sum(1).float()  # [m]
        out[name] = {"median_rank": float(rank.median()), "top1": float((rank == 0).float().mean()),
                     "median_residual_sq_per_dim": float((r ** 2).mean(1).median())}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
