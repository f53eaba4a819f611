"""``voila bench``: throughput benchmarks that print JSON; each module in BENCHES adds one."""

BENCHES: list = []  # register(bench_subparsers) functions, e.g. the planner and sampler benchmarks


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="throughput benchmarks (JSON)")
    benches = parser.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for add in BENCHES:
        add(benches)
