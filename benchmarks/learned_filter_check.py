"""SIR filtering on FloorPositioning with a learned world model beside the exact one.

Random-action trajectories in the simulator; the same observations filtered with the exact
model, the learned model (float32) and the learned model in bfloat16; reports the median
position error of the belief mean and how much weight the belief puts on the true floor at
the end. Usage: python benchmarks/learned_filter_check.py MODEL_DIR [--episodes 40 --steps 40]
"""

import argparse
import json
import time

import torch

import voila
from voila.belief import FilterConfig
from voila.learning import load_world_model


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--lam", type=float, default=1.0)
    args = ap.parse_args()
    p = voila.make("floor-positioning")
    true = p.true_model
    models = {"exact": true, "learned": load_world_model(args.model),
              "learned_bfloat16": load_world_model(args.model, dtype="bfloat16")}
    g = torch.Generator().manual_seed(0)
    res = {k: {"err": [], "floor": []} for k in models}
    t0 = time.perf_counter()
    for e in range(args.episodes):
        s = p.task.sample_initial_states(1, generator=g).double()
        acts = torch.randint(9, (args.steps,), generator=g)
        traj = []
        for t in range(args.steps):
            s = true.sample_next_states(s, acts[t : t + 1])
            traj.append((s.clone(), true.sample_observations(s, acts[t : t + 1], generator=g)))
        for k, wm in models.items():
            b = p.initial_belief(args.particles, generator=torch.Generator().manual_seed(e))
            for t in range(args.steps):
                b = b.update(wm, int(acts[t]), traj[t][1][0].float(), FilterConfig(lam=args.lam),
                             generator=torch.Generator().manual_seed(1000 * e + t))
            st = traj[-1][0][0].float()
            res[k]["err"].append(float((b.mean() - st).norm()))
            lower = bool(st[1] <= 0.5)
            res[k]["floor"].append(float((b.weights * ((b.particles[:, 1] <= 0.5) == lower).float()).sum()))
    out = {"episodes": args.episodes, "steps": args.steps, "particles": args.particles, "lam": args.lam,
           "time_s": round(time.perf_counter() - t0, 1)}
    for k, r in res.items():
        err, fl = torch.tensor(r["err"]), torch.tensor(r["floor"])
        out[k] = {"median_position_error": float(err.median()), "mean_weight_on_true_floor": float(fl.mean()),
                  "fraction_floor_identified": float((fl > 0.9).float().mean())}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
