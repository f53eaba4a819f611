"""``voila bench``: throughput benchmarks that print JSON; each module in BENCHES adds one."""

from voila.commands import bench_planner, bench_samplers

BENCHES: list = [bench_planner.register, bench_samplers.register]  # register(bench_subparsers) functions, e.g. the planner and sampler benchmarks


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="throughput benchmarks (JSON)")
    benches = parser.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for add in BENCHES:
        add(benches)
