"""How precise the observation-mean regressor mu can be made from a model's data, and how far
mu(s') and mu(twin(s')) differ where no observation tells the pair apart (JSON).

    python benchmarks/observation_mean_ablation.py MODEL_DIR --name ema --override '{"ema": 0.999}'

Trains mu alone, as ``voila train`` does (the model's train config, its dataset and held-out
split), with ``--override`` merged into the ``observation_mean`` component config (and
``observation_fourier_scale`` / ``observation_mean_loss`` / ``seed`` into the train config), into
``--out`` (default ``results/mean_ablation/NAME``); ``--name shipped`` measures the model's own mu
instead. ``--ensemble DIR ...`` averages the mu of those directories. Reports, on the held-out s'
(their actions), the median and 90th percentile of |mu - E[o | s', a]| per reading (the simulator's
mean from ``--draws`` observations: a sampling floor of about 0.67 sd / sqrt(draws)) and, over the
held-out pairs (s', twin(s')) of the problem's ``observation_twin`` whose simulator likelihoods agree,
the median of |mu(s') - mu(twin)| per reading, in observation units.
"""

import argparse
import json
import time
from dataclasses import fields, replace
from pathlib import Path

import torch

import voila
from voila.learning.config import TrainConfig
from voila.learning.data import load_dataset
from voila.learning.trainer import fit, load_component
from voila.learning.world_model import build_components, model_observation_view, read_model_meta

TOP_LEVEL = ("observation_fourier_scale", "observation_mean_loss", "seed")  # TrainConfig fields, not the component's


def load_mean(directory: Path, meta: dict, cfg: TrainConfig):
    mean = build_components(meta, cfg)["observation_mean"]
    load_component(directory, "observation_mean", mean)
    return mean.eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", help="a trained model directory (its config and dataset are used)")
    ap.add_argument("--name", required=True, help="this variant's name ('shipped': the model's own mu)")
    ap.add_argument("--override", default="{}", help="JSON: observation_mean fields, and " + ", ".join(TOP_LEVEL))
    ap.add_argument("--data", default=None, help="the model's dataset (default: the one model.json names)")
    ap.add_argument("--out", default=None)
    ap.add_argument("--ensemble", nargs="+", default=None, help="directories whose mu are averaged (no training)")
    ap.add_argument("--draws", type=int, default=256)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    meta = read_model_meta(args.model)
    if not (args.data or meta.get("dataset_dir")):
        raise SystemExit(f"{args.model} names no dataset; pass --data DIR (the data it was trained on)")
    try:
        over = json.loads(args.override)
    except json.JSONDecodeError as error:
        raise SystemExit(f"--override is not JSON ({error})") from error
    cfg = TrainConfig.from_dict(meta["train_config"])
    if cfg.observation_mean is None:
        raise SystemExit(f"{args.model}'s config has no observation-mean regressor")
    split_seed = cfg.seed
    top = {k: over.pop(k) for k in list(over) if k in TOP_LEVEL}
    unknown = sorted(set(over) - {f.name for f in fields(cfg.observation_mean)})
    if unknown:
        raise SystemExit(f"--override: unknown observation_mean fields {unknown}; known: "
                         f"{', '.join(f.name for f in fields(cfg.observation_mean))}, and {', '.join(TOP_LEVEL)}")
    cfg = replace(cfg, observation_mean=replace(cfg.observation_mean, **over), **top)
    problem = voila.make(meta["problem"])
    train, held = load_dataset(args.data or meta["dataset_dir"]).split(cfg.holdout_fraction, split_seed)
    view = model_observation_view(meta)
    seen = (lambda s: s.float()) if view is None else (lambda s: s.float() @ view.T)
    report = {"name": args.name, "override": json.loads(args.override)}
    if args.ensemble:
        means = [load_mean(Path(d), meta, cfg) for d in args.ensemble]
    elif args.name == "shipped":
        means = [load_mean(Path(args.model), meta, cfg)]
    else:
        torch.manual_seed(cfg.seed)
        mean = build_components(meta, cfg)["observation_mean"]
        s2, a = seen(train.next_states), train.actions
        x = train.observations.reshape(len(train), -1).float()
        mean.fit_normalizers(s2, x)
        out = Path(args.out or f"results/mean_ablation/{args.name}")
        start = time.perf_counter()
        fit("observation_mean", mean, lambda i, g: mean.loss(s2[i], a[i], x[i], cfg.observation_mean_loss),
            len(train), cfg.observation_mean, directory=out, seed=cfg.seed, meta={"module": {}})
        report["train_s"] = round(time.perf_counter() - start, 1)
        means = [mean.eval()]

    def mu(states, actions):
        with torch.no_grad():
            return sum(m(seen(states), actions) for m in means) / len(means)

    g = torch.Generator().manual_seed(31)
    simulator = problem.simulator
    states, actions = held.next_states, held.actions
    with torch.no_grad():
        draws = [simulator.sample_observations(states, actions, generator=g).reshape(len(held), -1).float()
                 for _ in range(args.draws)]
    truth = torch.stack(draws).mean(0)
    error = (mu(states, actions) - truth).abs()
    report["error_median"] = [round(v, 5) for v in error.median(0).values.tolist()]
    report["error_p90"] = [round(v, 5) for v in error.quantile(0.9, dim=0).tolist()]
    twin = problem.spec.observation_twin
    if twin is not None:
        twins = twin(states)
        same = torch.ones(len(held), dtype=torch.bool)
        for _ in range(8):  # pairs the simulator's likelihood scores alike (as voila assess's twin calibration)
            o = simulator.sample_observations(states, actions, generator=g)
            same &= (simulator.log_likelihood(states, actions, o) - simulator.log_likelihood(twins, actions, o)).abs() < 1e-6
        gap = (mu(states[same], actions[same]) - mu(twins[same], actions[same])).abs()
        report["twin_pairs"] = int(same.sum())
        report["twin_mismatch_median"] = [round(v, 5) for v in gap.median(0).values.tolist()]
    print(json.dumps(report))


if __name__ == "__main__":
    main()
