"""Subcommands of ``voila``; each module's ``register(subparsers)`` adds one."""

from voila.commands import baseline, bench, demo, envs, evaluate

COMMANDS = [demo.register, envs.register, evaluate.register, bench.register, baseline.register]
