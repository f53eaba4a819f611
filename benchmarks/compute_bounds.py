"""What the baselines' recipes cost in arithmetic, against what this CPU can do at best.

    OMP_NUM_THREADS=2 python benchmarks/compute_bounds.py --threads 2 --json results/compute_bounds.json

Prints JSON (and writes it to --json):
- ``peak_gflops``: this CPU's float32 matrix-product rate, the best of several large square
  products (2,048 and 4,096) on ``--threads`` threads: no network of these sizes trains faster
  per floating-point operation;
- recurrent SAC (the authors' recipe, ``ProblemSpec.rsac_options``): the floating-point operations
  of one gradient step on 32 whole episodes of 200 steps (time-outs, every episode while the policy
  reaches no goal) and of 25 steps (a trained policy), the linear layers counted by
  ``torch.utils.flop_counter`` and the LSTMs by their formula (2 x 4H(D + H) a step forward, 3x
  that where gradients flow; the CPU LSTM kernel is not seen by the counter), and from them the
  most environment steps a second the loop could reach at 0.1 gradient steps per environment step
  if every operation ran at ``peak_gflops`` (collection counted as free), beside the measured step;
- VTS (the reference's schedule, ``VTSTrainConfig``): the operations of one Z + P step and one G
  step, and the least hours the whole schedule could take at ``peak_gflops``, beside the
  measured step and the hours it implies.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).parent))
from rsac_speed import random_episode_buffer  # noqa: E402

from voila.baselines import RSACAgent, RSACConfig  # noqa: E402
from voila.baselines.vts.training import VTSTrainConfig, VTSTrainer  # noqa: E402
from voila.learning.io import write_json  # noqa: E402
from voila.problems import make  # noqa: E402


def peak_gflops(sizes=(2048, 4096), repeats: int = 5) -> float:
    """The best float32 rate of an n x n by n x n product on the current threads (GFLOP/s)."""
    best = 0.0
    for n in sizes:
        a, b = torch.randn(n, n), torch.randn(n, n)
        a @ b  # warm-up
        for _ in range(repeats):
            start = time.perf_counter()
            a @ b
            best = max(best, 2 * n**3 / (time.perf_counter() - start) / 1e9)
    return best


def counted_flops(step, modules) -> float:
    """Floating-point operations of ``step()``: the counter's, plus every ``nn.LSTM`` of ``modules``
    by formula (the counter does not see the CPU LSTM kernel)."""
    lstm = [0.0]

    def hook(module, args, _):
        batch, steps, inputs = args[0].shape
        forward = 2 * 4 * module.hidden_size * (inputs + module.hidden_size) * batch * steps
        trained = torch.is_grad_enabled() and any(p.requires_grad for p in module.parameters())
        lstm[0] += forward * (3 if trained else 1)  # backward: about twice the forward

    handles = [m.register_forward_hook(hook) for m in modules if isinstance(m, torch.nn.LSTM)]
    try:
        with FlopCounterMode(display=False) as counter:
            step()
    finally:
        for h in handles:
            h.remove()
    return counter.get_total_flops() + lstm[0]


def median_seconds(step, runs: int) -> float:
    step()  # warm-up
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def rsac_bounds(problem, peak: float, runs: int) -> dict:
    config = RSACConfig(**{**problem.spec.rsac_options, "gamma": problem.task.discount, "eval_episodes": 1,
                           "eval_every": 10**9, "amp": False})
    obs_dim = int(torch.tensor(problem.simulator.obs_shape).prod())
    agent = RSACAgent(obs_dim, problem.simulator.num_actions, config)
    out = {"updates_per_transition": config.updates_per_transition, "batch_episodes": config.batch_episodes}
    for name, length in (("200-step episodes", 200), ("25-step episodes", 25)):
        batch = random_episode_buffer(problem, config, length).sample(config.batch_episodes,
                                                                      torch.Generator().manual_seed(0))
        flops = counted_flops(lambda: agent.update(batch), list(agent.modules()))
        seconds = median_seconds(lambda: agent.update(batch), runs)
        out[name] = {
            "gflop_per_update": round(flops / 1e9, 2),
            "measured_update_ms": round(1000 * seconds, 1),
            "measured_gflops": round(flops / seconds / 1e9, 1),
            "most_transitions_per_s_at_peak": round(peak * 1e9 / (flops * config.updates_per_transition), 1),
            "gflops_needed_for_300_transitions_per_s": round(300 * config.updates_per_transition * flops / 1e9, 1),
        }
    return out


def vts_bounds(problem, peak: float, runs: int) -> dict:
    config = VTSTrainConfig()
    out = {"zp_steps": config.zp_steps, "g_steps": config.g_steps, "batch_size": config.batch_size}
    with tempfile.TemporaryDirectory() as run:
        trainer = VTSTrainer(problem, config, run, progress=False)
        modules = [*trainer.Z.modules(), *trainer.P.modules(), *trainer.G.modules()]
        hours_at_peak = hours_measured = 0.0
        for name, network, steps, step in (("Z + P step", "discriminator", config.zp_steps, trainer.zp_step),
                                           ("G step", "generator", config.g_steps, trainer.g_step)):
            pairs = trainer.pairs(network, 0)
            flops = counted_flops(lambda: step(*pairs), modules)
            seconds = median_seconds(lambda: step(*pairs), runs)
            hours_at_peak += steps * flops / (peak * 1e9) / 3600
            hours_measured += steps * seconds / 3600
            out[name] = {"gflop": round(flops / 1e9, 3), "measured_ms": round(1000 * seconds, 1)}
    out["least_hours_at_peak"] = round(hours_at_peak, 1)
    out["hours_at_the_measured_steps"] = round(hours_measured, 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--problem", default="floor-positioning")
    parser.add_argument("--runs", type=int, default=5, help="timed steps per measured network step")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.runs < 1:
        raise SystemExit("--runs must be >= 1")
    problem = make(args.problem)
    torch.manual_seed(0)
    peak = peak_gflops()
    out = {"problem": args.problem, "threads": torch.get_num_threads(),
           "cpu_capability": torch.backends.cpu.get_cpu_capability(), "peak_gflops": round(peak, 1),
           "recurrent_sac": rsac_bounds(problem, peak, args.runs), "vts": vts_bounds(problem, peak, args.runs)}
    print(json.dumps(out, indent=1))
    if args.json:
        write_json(args.json, out)


if __name__ == "__main__":
    main()
