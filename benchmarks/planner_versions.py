"""The default VOPP of an earlier commit, of the working tree, and pomdp_py's POMCP, in rounds in one process (JSON).

    python benchmarks/planner_versions.py --base 9d634b0 --rounds 10 --json PATH

The earlier commit's ``voila`` package is extracted (``git archive``) into a temporary folder and
imported under the name ``voila_base``, so that both planners run side by side in one process:
each round plans 1 s from b_0 with FloorPositioning's true model at the default configuration
(``voila evaluate``'s), first with the earlier commit's planner, then with this tree's, then runs
POMCP (``voila bench planner``'s ``run_pomcp``), so the three rates of a round are seconds apart
(on a shared machine every rate drifts from minute to minute). Prints each round and the medians
of the ratios. Needs the benchmark extra (``make bench-setup``) and git.
"""

import argparse
import importlib
import json
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from voila.commands.bench_planner import run_pomcp
from voila.problems import DEFAULT_PROBLEM, make


def import_commit(rev: str, root: Path) -> str:
    """Extract ``src/voila`` of ``rev`` under ``root/voila_base`` with its imports renamed; -> the package name."""
    repository = Path(__file__).resolve().parents[1]
    result = subprocess.run(["git", "archive", rev, "src/voila"], cwd=repository, capture_output=True)
    if result.returncode:
        raise SystemExit(f"--base {rev}: git archive failed in {repository}: {result.stderr.decode().strip()}")
    archive = result.stdout
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    package = root / "voila_base"
    (root / "src" / "voila").rename(package)
    for path in package.rglob("*.py"):
        text = path.read_text()
        text = re.sub(r"\bfrom voila\b", "from voila_base", text)
        text = re.sub(r"\bimport voila\b", "import voila_base as voila", text)
        path.write_text(re.sub(r"\bvoila\.", "voila_base.", text))
    sys.path.insert(0, str(root))
    return "voila_base"


def default_planner(package: str, problem_name: str):
    """The package's VOPP at ``voila evaluate``'s default configuration, warmed up; -> (planner, b_0)."""
    bench = importlib.import_module(package + ".commands.bench_planner")
    vopp = importlib.import_module(package + ".planning.vopp")
    problem = importlib.import_module(package + ".problems").make(problem_name)
    planner = vopp.VOPP(problem.task, problem.true_model, bench.evaluated_config(problem, "true"))
    belief = problem.initial_belief(2000, generator=torch.Generator().manual_seed(0))
    planner.plan(belief, 1.0)
    return planner, belief


def rate(planner, belief) -> tuple[float, dict]:
    start = time.perf_counter()
    _, info = planner.plan(belief, 1.0)
    return info["sim_steps"] / (time.perf_counter() - start), info


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--base", required=True, help="the earlier commit (any git revision)")
    parser.add_argument("--problem", default=DEFAULT_PROBLEM)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--json", help="also write the report here")
    args = parser.parse_args()
    if args.rounds < 1:
        raise SystemExit("--rounds must be >= 1")
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as folder:
        base = default_planner(import_commit(args.base, Path(folder)), args.problem)
        new = default_planner("voila", args.problem)
        problem = make(args.problem)
        rows = []
        for r in range(args.rounds):
            (base_rate, base_info), (new_rate, new_info) = rate(*base), rate(*new)
            pomcp = run_pomcp(problem, 1.0, 1, 15, r)["sim_steps_per_s"]
            rows.append({"base_steps_per_s": base_rate, "new_steps_per_s": new_rate, "pomcp_steps_per_s": pomcp,
                         "base_ratio": base_rate / pomcp, "new_ratio": new_rate / pomcp, "new_over_base": new_rate / base_rate,
                         "base_mean_batch": base_info["simulations"] / base_info["iterations"],
                         "new_mean_batch": new_info["simulations"] / new_info["iterations"], "new_depth": new_info["max_depth"]})
            print(f"round {r}: base {base_rate:,.0f} ({base_rate / pomcp:.2f}x), new {new_rate:,.0f} ({new_rate / pomcp:.2f}x), "
                  f"POMCP {pomcp:,.0f} steps/s", flush=True)
    report = {"base": args.base, "problem": args.problem, "rounds": rows, "cpu_capability": torch.backends.cpu.get_cpu_capability(),
              **{f"median_{k}": statistics.median(row[k] for row in rows) for k in ("base_ratio", "new_ratio", "new_over_base",
                                                                                     "new_steps_per_s", "pomcp_steps_per_s")}}
    print(json.dumps({k: v for k, v in report.items() if k != "rounds"}, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
