"""Two arms of ``voila evaluate`` runs side by side, paired per seed.

    python benchmarks/paired_returns.py --a A_0.json A_50.json --b B_0.json B_50.json [--json OUT]

Each arm pools the per-episode records of its summaries (``voila evaluate --json``); prints per
arm the episodes, success rate, average total discounted reward +- standard error and mean steps,
then the mean per-seed difference A - B +- its standard error over the seeds both arms ran. A seed
twice in one arm, an arm with fewer than two episodes, or no seed in common is refused.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path


def load_arm(paths: list[str]) -> dict[int, dict]:
    """Per-episode records of the summaries at ``paths``, keyed by seed."""
    episodes: dict[int, dict] = {}
    for path in paths:
        try:
            summary = json.loads(Path(path).read_text())
            records = summary["per_episode"]
        except FileNotFoundError:
            raise SystemExit(f"{path}: no such file (a summary written by voila evaluate --json)") from None
        except (json.JSONDecodeError, KeyError, TypeError):
            raise SystemExit(f"{path}: not a voila evaluate summary (JSON with 'per_episode')") from None
        for record in records:
            if record["seed"] in episodes:
                raise SystemExit(f"{path}: seed {record['seed']} is already in this arm; give each seed once")
            episodes[record["seed"]] = record
    if len(episodes) < 2:
        raise SystemExit(f"an arm needs at least two episodes, got {len(episodes)} from {', '.join(paths)}")
    return episodes


def mean_se(values: list[float]) -> tuple[float, float]:
    return statistics.fmean(values), statistics.stdev(values) / math.sqrt(len(values))


def summarise(episodes: dict[int, dict]) -> dict:
    returns = [e["discounted_return"] for e in episodes.values()]
    mean, se = mean_se(returns)
    return {"episodes": len(episodes), "success_rate": sum(bool(e["success"]) for e in episodes.values()) / len(episodes),
            "return_mean": mean, "return_se": se, "steps_mean": statistics.fmean(e["steps"] for e in episodes.values())}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--a", nargs="+", required=True, help="summaries of arm A")
    parser.add_argument("--b", nargs="+", required=True, help="summaries of arm B")
    parser.add_argument("--json", help="also write the result here")
    args = parser.parse_args(argv)
    a, b = load_arm(args.a), load_arm(args.b)
    common = sorted(set(a) & set(b))
    if len(common) < 2:
        raise SystemExit(f"the arms share {len(common)} seeds; pairing needs at least two")
    diff_mean, diff_se = mean_se([a[s]["discounted_return"] - b[s]["discounted_return"] for s in common])
    result = {"a": summarise(a), "b": summarise(b),
              "paired": {"seeds": len(common), "difference_mean": diff_mean, "difference_se": diff_se}}
    for name in ("a", "b"):
        r = result[name]
        print(f"{name.upper()}: {r['episodes']} episodes, success {100 * r['success_rate']:.0f}%, "
              f"return {r['return_mean']:.2f} +- {r['return_se']:.2f}, {r['steps_mean']:.1f} steps")
    print(f"A - B per seed: {diff_mean:+.2f} +- {diff_se:.2f} over {len(common)} seeds")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main(sys.argv[1:])
