"""``voila demo``: the main job on an embedded default (online planning on FloorPositioning)."""

from voila.commands.evaluate import add_evaluation_options, apply_threads, config_from
from voila.experiments.evaluate import evaluate, markdown_table
from voila.problems import make

DEFAULT_PLANNER = "vopp"


def register(subparsers) -> None:
    parser = subparsers.add_parser("demo", help="online planning demo on FloorPositioning (the main job)")
    add_evaluation_options(parser, episodes=3, planning_time=1.0, planner=DEFAULT_PLANNER)
    parser.add_argument("--problem", default="floor-positioning", help="problem name")
    parser.add_argument("--json", default=None, help="write the summary here")
    parser.set_defaults(func=run)


def run(args) -> None:
    apply_threads(args)
    problem = make(args.problem)
    print(f"VOiLA demo: {args.episodes} episodes of {args.planner} on {args.problem}, model {args.model}, "
          f"{args.planning_time} s planning per step")
    results = evaluate(problem, config_from(args), json_path=args.json)
    for e in results["per_episode"]:
        print(f"episode {e['index']}: success={e['success']} steps={e['steps']} "
              f"discounted return={e['discounted_return']:.1f}")
    print(markdown_table(results, title=f"{args.planner} on {args.problem}"))
    print("Full evaluation: voila evaluate floor-positioning --planner vopp --model true --episodes 100 "
          "--planning-time 1.0 --seed 0 --json results/vopp_true.json")
