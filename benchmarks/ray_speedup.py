"""Local Ray with N workers against one process: the same evaluation episodes, wall time and identity.

    python benchmarks/ray_speedup.py --episodes 20 --simulations 8192 --workers 2 --repeats 3 --json PATH

Runs ``voila evaluate``'s episodes (the problem's default planner configuration, the true model
or ``--model DIR``, under a fixed simulation budget so that every episode depends on its seed
alone) once in this process, one torch thread, then on a local Ray instance with ``--workers``
actors, alternately ``--repeats`` times. Ray's wall time counts everything a user waits for:
starting the instance, the workers and the model's transfer. Prints JSON: the medians, their
ratio (Ray / one process) and whether every run's per-episode results were identical.
"""

import argparse
import json
import statistics
import time

import torch

import voila
from voila.cluster import RayEpisodes, connect
from voila.experiments.evaluate import EvaluationConfig, evaluate
from voila.learning.io import write_json
from voila.problems import DEFAULT_PROBLEM

DETERMINED = ("seed", "success", "discounted_return", "undiscounted_return", "steps")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problem", default=DEFAULT_PROBLEM)
    parser.add_argument("--model", default="true")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--simulations", type=int, default=8192)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    torch.set_num_threads(1)
    problem = voila.make(args.problem)
    config = EvaluationConfig(model=args.model, episodes=args.episodes,
                              planner_options=(("simulations", args.simulations),))
    local_s, ray_s, ray_run_s, results = [], [], [], []
    for _ in range(args.repeats):
        start = time.perf_counter()
        results.append(evaluate(problem, config, progress=False))
        local_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        with connect(None, num_cpus=args.workers):
            started = time.perf_counter()
            results.append(evaluate(problem, config, progress=False, runner=RayEpisodes(workers=args.workers)))
            ray_run_s.append(time.perf_counter() - started)
        ray_s.append(time.perf_counter() - start)
    episodes = [[{k: e[k] for k in DETERMINED} for e in r["per_episode"]] for r in results]
    report = {
        "problem": args.problem, "model": args.model, "episodes": args.episodes, "simulations": args.simulations,
        "workers": args.workers, "repeats": args.repeats, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "one_process_s": statistics.median(local_s), "ray_s": statistics.median(ray_s),
        "ray_without_start_s": statistics.median(ray_run_s),
        "ratio_ray_over_one_process": statistics.median(ray_s) / statistics.median(local_s),
        "identical_per_episode": all(e == episodes[0] for e in episodes),
        "success_rate": results[0]["success_rate"], "discounted_return_mean": results[0]["discounted_return_mean"],
        "runs": {"one_process_s": local_s, "ray_s": ray_s, "ray_without_start_s": ray_run_s},
    }
    print(json.dumps(report, indent=2))
    if args.json:
        write_json(args.json, report)


if __name__ == "__main__":
    main()
