"""Which learned part costs the planner: test episodes of a problem's split with the learned
model, the learned f_T beside the simulator's observation model, the simulator's T beside the
learned observation side (f_Z, l and their latents), and the simulator's model, on the same
seeds with the evaluation's planner, filter and b_0; per variant the evaluation's summary (with
the median belief error of the last plan). Prints one JSON object (and writes it with --json).

Usage: python benchmarks/component_swap.py PROBLEM MODEL_DIR [--split S] [--episodes 10]
       [--planning-time 1.0] [--variants learned,learned_T,learned_Z,true] [--json PATH]
"""

import argparse
import json
import time

import torch
from tqdm import tqdm

import voila
from voila.agent import summarize
from voila.experiments.evaluate import EpisodeRunner, EpisodeSource, EvaluationConfig
from voila.learning import load_world_model
from voila.pomdp import CompositeWorldModel

VARIANTS = {
    "learned": "f_T, f_Z and l learned",
    "learned_T": "f_T learned, the simulator's observation model",
    "learned_Z": "the simulator's T, f_Z and l learned",
    "true": "the simulator's model",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("problem")
    ap.add_argument("model")
    ap.add_argument("--split", default=None)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--planning-time", type=float, default=1.0)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    problem = voila.make(args.problem, split=args.split)
    learned, true = load_world_model(args.model), problem.true_model
    models = {"learned": learned, "learned_T": CompositeWorldModel(learned, true),
              "learned_Z": CompositeWorldModel(true, learned), "true": true}
    names = args.variants.split(",")
    unknown = set(names) - set(VARIANTS)
    if unknown:
        raise SystemExit(f"unknown variants {sorted(unknown)}; known: {', '.join(VARIANTS)}")
    config = EvaluationConfig(planner="vopp", model=args.model, episodes=args.episodes,
                              planning_time_s=args.planning_time)
    out = {"problem": args.problem, "split": problem.split, "model": args.model, "episodes": args.episodes,
           "planning_time_s": args.planning_time, "threads": 1, "variants": {}}
    for name in names:
        runner = EpisodeRunner(EpisodeSource(problem, config, models[name]))
        start = time.perf_counter()
        rows = [runner(seed) for seed in tqdm(range(args.episodes), desc=name)]
        out["variants"][name] = {"what": VARIANTS[name], **summarize(rows),
                                 "wall_s": round(time.perf_counter() - start, 1), "per_episode": rows}
        print(json.dumps({name: {k: v for k, v in out["variants"][name].items() if k != "per_episode"}}), flush=True)
    text = json.dumps(out, indent=2)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
