"""``voila envs``: the problems ``voila.make`` knows."""

from voila.envs.gym_env import variant_env_ids
from voila.problems import make, problems, spec


def register(subparsers) -> None:
    parser = subparsers.add_parser("envs", help="list the problems and their Gymnasium ids")
    parser.set_defaults(func=run)


def run(args) -> None:
    for name in problems():
        problem = make(name)
        wm = problem.simulator
        splits = ", ".join(spec(name).splits)
        variants = "".join(f"; {world} world: {env_id}" for world, (env_id, _) in variant_env_ids(spec(name)).items())
        print(f"{name}\t{problem.env_id}\tstate_dim={wm.state_dim} obs_shape={tuple(wm.obs_shape)} "
              f"({problem.spec.obs_dtype}) actions={wm.num_actions} splits: {splits}{variants}")
