"""How a learned likelihood ranks the true state on its model's held-out rows, beside the exact one.

    OMP_NUM_THREADS=1 python benchmarks/heldout_ranking.py MODEL_DIR DATA_DIR [--observations 256]

The likelihood section of ``voila assess`` alone (``voila.learning.assess.likelihood_ranking``):
for each of ``--observations`` held-out observations (the rows the model's training held out),
the share whose true s' scores strictly highest among ``--candidates`` states: the next states of
other held-out rows ("shuffled") and states at each of the problem's ``assess_radii`` from the
true one ("nearby_r"), for the learned l and the simulator's exact likelihood. Beside it, the
residual scale sigma_r of l (mean over dimensions) and mu's last and lowest held-out losses
(from its training log; normalised units), which say whether mu fits its training rows more
closely than new ones. Prints JSON.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from voila.learning import load_world_model
from voila.learning.assess import likelihood_ranking
from voila.learning.data import load_dataset
from voila.problems import make, spec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("data", help="the dataset the model was trained on (its held-out episodes are scored)")
    parser.add_argument("--observations", type=int, default=256)
    parser.add_argument("--candidates", type=int, default=64)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    model = load_world_model(args.model)
    meta = json.loads((Path(args.model) / "model.json").read_text())
    train_cfg = meta["train_config"]
    data = load_dataset(args.data)
    trained_on = meta.get("dataset_header", {})
    if data.header.get("problem") != meta["problem"] or any(
            trained_on.get(k) not in (None, data.header.get(k)) for k in ("sha256", "seed", "num_transitions")):
        raise SystemExit(f"{args.data} is not the dataset {args.model} was trained on ({meta.get('dataset_dir')}, "
                         f"problem {meta['problem']}): its held-out rows would not be held out; pass that dataset")
    _, held = data.split(train_cfg["holdout_fraction"], train_cfg["seed"])
    problem = make(meta["problem"], split=data.header.get("split") or spec(meta["problem"]).data_split)
    scorers = {"learned": model, "exact": problem.simulator}
    ranking = likelihood_ranking(scorers, held, tuple(problem.spec.state_kinds), tuple(problem.spec.assess_radii),
                                 args.candidates, args.observations, "exact", args.seed)
    sets = [k for k in ranking if k == "shuffled" or k.startswith("nearby_")]
    out = {"model": args.model, "observations": ranking["observations"], "candidates": ranking["candidates"],
           "top1": {k: {name: ranking[k][name]["top1"] for name in scorers} for k in sets}}
    if getattr(model.l, "residual", False):
        out["sigma_r_mean"] = float(model.l.resid_std.mean())
    log = Path(args.model) / "logs" / "observation_mean.jsonl"
    if log.is_file():
        rows = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        held_losses = [r["heldout_loss"] for r in rows if "heldout_loss" in r]
        if held_losses:
            out["mu"] = {"last_train_loss_ema": rows[-1]["loss_ema"], "last_heldout_loss": held_losses[-1],
                         "lowest_heldout_loss": min(held_losses)}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
