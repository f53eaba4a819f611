"""Subcommands of ``voila``; each module's ``register(subparsers)`` adds one."""

from voila.commands import bench, demo, envs, evaluate

COMMANDS = [demo.register, envs.register, evaluate.register, bench.register]
