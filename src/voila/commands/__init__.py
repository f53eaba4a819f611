"""Subcommands of ``voila``; each module's ``register(subparsers)`` adds one."""

from voila.commands import assess, baseline, bench, collect, demo, envs, evaluate, experiment, optimum, sweep, train

COMMANDS = [demo.register, envs.register, evaluate.register, bench.register, baseline.register,
            collect.register, train.register, assess.register, experiment.register, sweep.register,
            optimum.register]
