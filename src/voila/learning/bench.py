"""Sampler throughput: the diffusion (DDIM) samplers against the distilled ones, same batches, same run.

Each timing is the median of ``repeats`` calls after ``warmup`` calls, through the public
:class:`~voila.pomdp.WorldModel` methods (so it includes normalisation and the float32 output
arithmetic), under :func:`voila.pomdp.unchecked` as a planner calls them.
"""

from __future__ import annotations

import statistics
import time

import torch

from voila.learning.config import PAPER, TrainConfig
from voila.learning.world_model import LearnedWorldModel, _cast_nets, build_components
from voila.pomdp import unchecked


def fresh_model(problem_name: str, cfg: TrainConfig = PAPER, dtype: torch.dtype = torch.float32,
                device: str = "cpu") -> LearnedWorldModel:
    """Untrained networks of ``cfg``'s sizes for a problem (normalisers left at 0 / 1)."""
    from voila.problems import make

    problem = make(problem_name)
    wm = problem.true_model
    meta = {"state_dim": wm.state_dim, "obs_shape": list(wm.obs_shape), "num_actions": wm.num_actions,
            "obs_dtype": problem.spec.obs_dtype, "problem": problem_name, "state_kinds": list(problem.state_kinds),
            "train_config": cfg.to_dict()}
    torch.manual_seed(0)
    comps = {k: v.to(device).eval().requires_grad_(False) for k, v in build_components(meta, cfg).items()}
    if dtype != torch.float32:
        _cast_nets(comps, dtype)
    return LearnedWorldModel(comps, meta, torch.device(device), dtype)


def _time(fn, warmup: int, repeats: int, sync) -> float:
    for _ in range(warmup):
        fn()
    sync()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def bench_samplers(models: dict[str, LearnedWorldModel], batch_sizes: tuple[int, ...], ode_steps: int,
                   warmup: int = 2, repeats: int = 5, seed: int = 0) -> dict:
    """Samples per second of f_T, f_Z and their diffusion samplers, for each dtype in ``models``.

    What the planner calls is timed: f_Z's latent samples (``sample_latents``; an image model's
    z, never decoded) and l on latents (``latent_log_likelihood``); for vector observations the
    latent is the observation itself.

    ``models``: ``{"float32": model, "bfloat16": model_bf16}`` (the same weights). Returns
    ``{"rows": [...], **headline}`` where the headline keys (``transition_distilled_samples_per_s``
    etc.) are for the largest batch in float32, and ``*_bfloat16`` the same in bfloat16.
    """
    any_model = next(iter(models.values()))
    dev = any_model.device
    sync = (lambda: torch.cuda.synchronize(dev)) if dev.type == "cuda" else (lambda: None)
    g = torch.Generator(device=dev).manual_seed(seed)
    rows = []
    for B in batch_sizes:
        s = torch.rand(B, any_model.state_dim, generator=g, device=dev)
        a = torch.randint(any_model.num_actions, (B,), generator=g, device=dev)
        for dtype_name, model in models.items():
            diff = model.with_sampler("diffusion", ode_steps)
            with unchecked():
                row = {"batch_size": B, "dtype": dtype_name, "ode_steps": ode_steps}
                for kind, f in (("transition", "sample_next_states"), ("observation", "sample_latents")):
                    t_dist = _time(lambda: getattr(model, f)(s, a, g), warmup, repeats, sync)
                    t_diff = _time(lambda: getattr(diff, f)(s, a, g), 1, max(1, repeats // 2), sync)
                    row[f"{kind}_distilled_samples_per_s"] = B / t_dist
                    row[f"{kind}_diffusion_samples_per_s"] = B / t_diff
                    row[f"{kind}_speedup"] = t_diff / t_dist
                x = model.sample_latents(s, a, g)
                row["likelihood_evals_per_s"] = B / _time(lambda: model.latent_log_likelihood(s, a, x), warmup,
                                                          repeats, sync)
            rows.append(row)
    out = {"rows": rows, "batch_size": max(batch_sizes), "ode_steps": ode_steps, "device": str(dev),
           "torch_threads": torch.get_num_threads(), "timing": f"median of {repeats} after {warmup} warm-up calls"}
    for dtype_name in models:
        last = [r for r in rows if r["dtype"] == dtype_name and r["batch_size"] == max(batch_sizes)][0]
        suffix = "" if dtype_name == "float32" else f"_{dtype_name}"
        for k, v in last.items():
            if k.endswith("_per_s") or k.endswith("_speedup"):
                out[k + suffix] = v
    return out
