"""``voila envs``: the problems ``voila.make`` knows."""

from voila.problems import make, problems


def register(subparsers) -> None:
    parser = subparsers.add_parser("envs", help="list the problems and their Gymnasium ids")
    parser.set_defaults(func=run)


def run(args) -> None:
    for name in problems():
        problem = make(name)
        wm = problem.world_model
        print(f"{name}\t{problem.env_id}\tstate_dim={wm.state_dim} obs_shape={tuple(wm.obs_shape)} actions={wm.num_actions}")
