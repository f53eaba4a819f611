"""Planner throughput benchmark from a checkout: the same as ``voila bench planner``.

    python benchmarks/bench_planner.py --problem floor-positioning --json results/bench_planner.json

prints JSON with VOPP's ``sim_steps_per_s``, ``sims_per_s``, ``num_parallel_sims``,
``max_depth_reached`` and pomdp_py POMCP's ``reference_sim_steps_per_s`` measured in the same
process, and ``ratio_vs_reference``. Needs the benchmark extra (``pip install -e '.[bench]'``).
Timings on a shared CPU are noisy; compare the ratio, and pin threads with ``--threads``.
"""

import argparse
import sys

from voila.commands import bench_planner

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="bench", required=True)
    bench_planner.register(commands)
    arguments = parser.parse_args(["planner", *sys.argv[1:]])
    arguments.func(arguments)
