"""How a learned likelihood ranks the true state on its model's held-out rows, beside the exact one.

    OMP_NUM_THREADS=1 python benchmarks/heldout_ranking.py MODEL_DIR DATA_DIR [--observations 256] [--rows DIR]

The likelihood section of ``voila assess`` alone (``voila.learning.assess.likelihood_ranking``):
for each of ``--observations`` held-out observations (the rows the model's training held out),
the share whose true s' scores strictly highest among ``--candidates`` states: the next states of
other held-out rows ("shuffled") and states at each of the problem's ``assess_radii`` from the
true one ("nearby_r"), for the learned l and the simulator's exact likelihood. Beside it, the
residual scale sigma_r of l (mean over dimensions) and mu's last and lowest held-out losses
(from its training log; normalised units), which say whether mu fits its training rows more
closely than new ones. ``--rows DIR``: score the rows of another dataset of the same problem
instead (e.g. one collected in a configuration the model never saw, ``voila collect ... --split
config3``), every one of them new to the model. Two more scorers, where the model has their
parts, say which part loses what: ``noise_free_distance``, minus the squared distance between
the encoded observation x = E(a, o) and the encoded noise-free observation of the candidate
(the simulator's ``observation_means``, quantised for images), what a perfect mu would reach
with a plain Euclidean metric on the latent (the autoencoder's part); ``mu_distance``, minus the
squared distance between x and mu(V s', a) (mu's part, without l). Prints JSON.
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


class LatentDistance:
    """A scorer -|E(a, o) - target(s', a)|^2 (``log_likelihood`` alone, what the ranking calls)."""

    def __init__(self, model, target):
        self.model, self.target = model, target

    def log_likelihood(self, next_states: torch.Tensor, actions: torch.Tensor, observations: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            x = self.model.encode_observations(observations, actions).reshape(observations.shape[0], -1)
            return -(x - self.target(next_states, actions).reshape(x.shape[0], -1)).square().sum(1)


def _as_observations(means: torch.Tensor, model) -> torch.Tensor:
    """Noise-free observation means as the model reads observations (uint8 images: round(255 x))."""
    return (means.clamp(0, 1) * 255).round().to(torch.uint8) if model.image else means.to(torch.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("model")
    parser.add_argument("data", help="the dataset the model was trained on (its held-out episodes are scored)")
    parser.add_argument("--observations", type=int, default=256)
    parser.add_argument("--candidates", type=int, default=64)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--rows", default=None, help="a dataset of the same problem whose rows are scored instead")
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
    if args.rows:
        held = load_dataset(args.rows)
        if held.header.get("problem") != meta["problem"]:
            raise SystemExit(f"{args.rows} is a dataset of {held.header.get('problem')}, not of {meta['problem']}")
    problem = make(meta["problem"], split=held.header.get("split") or spec(meta["problem"]).data_split)
    scorers = {"learned": model, "exact": problem.simulator}
    if hasattr(problem.simulator, "observation_means"):
        scorers["noise_free_distance"] = LatentDistance(model, lambda s, a: model.encode_observations(
            _as_observations(problem.simulator.observation_means(s.double()), model), a))
    if model.observation_mean is not None:
        scorers["mu_distance"] = LatentDistance(model, lambda s, a: model.observation_mean(model.observed_states(s), a))
    ranking = likelihood_ranking(scorers, held, tuple(problem.spec.state_kinds), tuple(problem.spec.assess_radii),
                                 args.candidates, args.observations, "exact", args.seed)
    sets = [k for k in ranking if k == "shuffled" or k.startswith("nearby_")]
    out = {"model": args.model, "rows": args.rows or "held out", "observations": ranking["observations"], "candidates": ranking["candidates"],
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
