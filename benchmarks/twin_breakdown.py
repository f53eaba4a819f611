"""Where a learned FloorPositioning likelihood invents floor evidence: the expected twin ratio
E_o[l(s') - l(twin)] of ``voila assess`` (the same pairs, seed and draws), split by where the pair lies.

Pairs whose state or twin is terminal (inside a true goal: few data rows lie there, since an
episode ends on entering it) and pairs within ``r`` of a short wall's band edge (where the left or
right reading jumps by up to 0.8 m a few millimetres away) are counted apart; what is left is the
evidence the filter meets in the open.

``terms`` splits the one-observation ratio (one fresh simulator observation per pair) into l's two
terms (``LikelihoodModel.terms``: the MLP and the Student-t residual term around mu(s', a)), and
gives mu's mismatch between the pair, |mu(s') - mu(twin)| / sigma_r per reading (median), split
into the observation-mean regressor's part and f_Z(s', a, 0)'s.

Usage: python benchmarks/twin_breakdown.py MODEL_DIR [--data DIR] [--json PATH]
"""

import argparse
import json

import torch

import voila
from voila.envs.floor_positioning import ARENA_HEIGHT, MIDDLE_WALL_Y, SHORT_WALLS
from voila.learning import load_world_model
from voila.learning.assess import twin_ratios
from voila.learning.data import load_dataset
from voila.learning.world_model import read_model_meta

EDGE_RADII = (0.005, 0.01, 0.02)  # m from a short wall's band edge


def summary(expected: torch.Tensor, one: torch.Tensor) -> dict:
    """The expected ratios' mean, sd and size, and the sd of the one-observation ratios, of a set of pairs."""
    if expected.numel() < 2:
        return {"pairs": int(expected.numel())}
    size = expected.abs()
    return {"pairs": int(expected.numel()), "mean": round(float(expected.mean()), 3), "sd": round(float(expected.std()), 3),
            "abs_median": round(float(size.median()), 3), "abs_p90": round(float(size.quantile(0.9)), 3),
            "abs_max": round(float(size.max()), 2), "one_observation_sd": round(float(one.std()), 3)}


@torch.no_grad()
def terms(model, problem, states: torch.Tensor, twins: torch.Tensor, actions: torch.Tensor) -> dict:
    """The sd over pairs of each term of l(s') - l(twin) on one fresh observation of s', and mu's
    twin mismatch per reading in units of sigma_r (median), by part."""
    lik = model.l
    o = problem.simulator.sample_observations(states, actions, generator=torch.Generator().manual_seed(29))
    x = o.reshape(o.shape[0], -1).float()
    (mlp, student_t), (mlp_twin, student_t_twin) = lik.terms(states, actions, x), lik.terms(twins, actions, x)
    out = {"one_observation_sd": round(float((mlp + student_t - mlp_twin - student_t_twin).std()), 3),
           "mlp_sd": round(float((mlp - mlp_twin).std()), 3),
           "student_t_sd": round(float((student_t - student_t_twin).std()), 3)}
    mu, mu_twin = lik.mu(states, actions), lik.mu(twins, actions)
    scale = lik.resid_std
    out["mu_mismatch_over_sigma_r_median"] = [round(v, 3) for v in ((mu - mu_twin).abs() / scale).median(0).values.tolist()]
    mean = lik.mean[0]
    if mean is not None:
        m, m_twin = mean(states, actions), mean(twins, actions)
        out["mean_regressor_part"] = [round(v, 3) for v in ((m - m_twin).abs() / scale).median(0).values.tolist()]
        out["f_Z_part"] = [round(v, 3) for v in (((mu - m) - (mu_twin - m_twin)).abs() / scale).median(0).values.tolist()]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("--data", default=None, help="the model's dataset (default: the one model.json names)")
    ap.add_argument("--observations", type=int, default=2048, help="held-out rows drawn, as voila assess")
    ap.add_argument("--draws", type=int, default=64, help="fresh simulator observations per pair")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    meta = read_model_meta(args.model)
    if meta["problem"] != "floor-positioning":
        raise SystemExit(f"{args.model} is a {meta['problem']} model; this breakdown is of FloorPositioning's twins")
    if not (args.data or meta.get("dataset_dir")):
        raise SystemExit(f"{args.model} names no dataset; pass --data DIR (the data it was trained on)")
    cfg = meta["train_config"]
    _, held = load_dataset(args.data or meta["dataset_dir"]).split(cfg["holdout_fraction"], cfg["seed"])
    problem = voila.make("floor-positioning")
    model = load_world_model(args.model)
    r = twin_ratios(model, problem.simulator, held, problem.spec.observation_twin, args.observations, True, 19,
                    args.draws)  # voila assess's seed for the twins (0 + 19)
    if r["one"] is None:
        raise SystemExit(f"{args.model}: fewer than 2 held-out twin pairs that no observation tells apart")
    states, twins, expected, one = r["states"].double(), r["twins"].double(), r["expected"], r["one"]
    floors = {0.0, MIDDLE_WALL_Y, ARENA_HEIGHT}  # a band that ends at a floor's border has no edge there
    edges = torch.tensor(sorted({y for _, lo, hi in SHORT_WALLS for y in (lo, hi)} - floors), dtype=torch.float64)
    edge_distance = torch.minimum((states[:, 1:] - edges).abs().amin(1), (twins[:, 1:] - edges).abs().amin(1))
    terminal = problem.task.is_terminal(states) | problem.task.is_terminal(twins)
    report = {"model": args.model, "draws": args.draws, "all": summary(expected, one),
              "terminal (state or twin in a true goal)": summary(expected[terminal], one[terminal]),
              "not terminal": summary(expected[~terminal], one[~terminal])}
    for radius in EDGE_RADII:
        near = edge_distance <= radius
        report[f"not terminal, within {radius} m of a band edge"] = summary(expected[~terminal & near], one[~terminal & near])
        report[f"not terminal, farther than {radius} m from a band edge"] = summary(expected[~terminal & ~near], one[~terminal & ~near])
    report["terms"] = terms(model, problem, states.float(), twins.float(), r["actions"])
    print(json.dumps(report, indent=2))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
