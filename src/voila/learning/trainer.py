"""One resumable training loop for every component: AdamW, warm-up + cosine LR, tqdm, JSONL log.

State on disk for a component ``NAME`` in the model directory:
- ``checkpoints/NAME.ckpt.safetensors``: weights, optimiser moments, step and elapsed seconds,
  written atomically at least every ``checkpoint_every_s`` seconds; resumed from if present;
- ``logs/NAME.jsonl``: one row per ``log_every`` steps (step, loss, loss_ema, lr, elapsed_s, and
  heldout_loss where the caller gives a held-out loss); on resume the rows after the
  checkpoint's step are dropped so the log matches the weights;
- ``NAME.safetensors`` + ``NAME.json``: the finished weights (with the module's config as their
  only metadata, so equal weights make equal files) and, written after them, the module's
  config, training summary and the weights' ``sha256``, checked on load; a finished component
  is not retrained.
Batches are drawn with a generator seeded by (seed, step), so a resumed run draws the same
batches as an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm

from voila.learning.config import ComponentConfig
from voila.learning.io import (CorruptFileError, check_sha256, flatten_optimizer, read_json, read_tensors,
                              unflatten_optimizer, write_json, write_tensors)

# what to do about a damaged component file, where the command that made the model is not known
RETRAIN = "delete it and its .json, then rerun the `voila train` command that made the model (it retrains that component)"


def lr_at(step: int, cfg: ComponentConfig) -> float:
    """Linear warm-up to ``cfg.lr`` then cosine decay to ``cfg.lr / 20`` at ``cfg.steps``."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    p = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(1.0, p))))


def component_done(directory: Path, name: str) -> bool:
    return (directory / f"{name}.safetensors").is_file() and (directory / f"{name}.json").is_file()


def save_component(directory: Path, name: str, module: nn.Module, meta: dict) -> None:
    """Finished weights (safetensors, ``meta["module"]`` as metadata) then ``meta`` with their
    ``sha256`` (JSON), both atomic."""
    digest = write_tensors(directory / f"{name}.safetensors", module.state_dict(), metadata={"module": meta.get("module")})
    write_json(directory / f"{name}.json", {**meta, "sha256": digest})


def load_component(directory: Path, name: str, module: nn.Module, device="cpu", fix: str = RETRAIN) -> dict:
    """Load ``NAME.safetensors`` into ``module`` (strict) and return ``NAME.json``; the weights are
    first checked against the sha256 that ``NAME.json`` records (components saved before it was
    recorded have none), a mismatch raising :class:`CorruptFileError` with ``fix``."""
    json_path, weights = directory / f"{name}.json", directory / f"{name}.safetensors"
    meta = read_json(json_path)
    if "sha256" in meta:
        check_sha256(weights, meta["sha256"], json_path, fix)
    tensors, _ = read_tensors(weights, device=device, fix=fix)
    expected = module.state_dict()
    missing = sorted(set(expected) - set(tensors))
    if missing:
        raise CorruptFileError(f"{weights} lacks {missing[:5]}; {fix}")
    for k, v in expected.items():
        if tuple(tensors[k].shape) != tuple(v.shape):
            raise CorruptFileError(f"{weights}: {k} has shape {list(tensors[k].shape)}, the config {json_path.name} "
                                   f"implies {list(v.shape)}; {fix}")
        if tensors[k].is_floating_point() and not bool(torch.isfinite(tensors[k]).all()):
            raise CorruptFileError(f"{weights}: {k} contains NaN or infinite values; {fix}")
    module.load_state_dict({k: tensors[k] for k in expected})
    return meta


def _heldout_loss(module: nn.Module, heldout: Callable[[torch.Generator], torch.Tensor], device: torch.device,
                  amp: bool, seed: int) -> float:
    """``heldout``'s loss without gradients, ``module`` in eval mode meanwhile, its noise from a
    generator seeded by ``seed`` alone."""
    module.eval()
    try:
        with torch.no_grad(), torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
            return float(heldout(torch.Generator(device=device).manual_seed(seed + 7)).float())
    finally:
        module.train()


def fit(
    name: str,
    module: nn.Module,
    loss_fn: Callable[[torch.Tensor, torch.Generator], torch.Tensor],
    num_rows: int,
    cfg: ComponentConfig,
    directory: Path,
    seed: int = 0,
    checkpoint_every_s: float = 30.0,
    log_every: int = 50,
    meta: dict | None = None,
    params: list[nn.Parameter] | None = None,
    heldout: Callable[[torch.Generator], torch.Tensor] | None = None,
) -> dict:
    """Train ``module`` by minimising ``loss_fn(batch_index [B], generator)``; returns a summary.

    ``params``: the trainable parameters (default: all of ``module``'s that require grad).
    ``heldout(generator) -> loss``: the same loss on rows not trained on, logged as
    ``heldout_loss`` in every log row (its generator seeded alike each time, so rows compare).
    Runs on the device of ``module``'s parameters (batch indices and noise are drawn there; the
    tensors ``loss_fn`` indexes must live there too), under bfloat16 autocast for that device
    type where ``cfg.uses_amp(device)`` (recorded as the summary's ``amp``). With ``cfg.ema`` > 0
    an exponential moving average of the weights is kept (and checkpointed) beside them and saved
    in their place at the end (the logged held-out losses are the current weights'). With
    ``cfg.keep_best`` (and ``heldout``) the weights of the lowest held-out loss among the log rows
    are kept (and checkpointed) and saved instead of the last step's: early stopping for a network
    that fits its training rows more closely than new ones. Saves ``NAME.safetensors`` / ``NAME.json`` (with ``meta``) at the end.
    """
    directory = Path(directory)
    ckpt = directory / "checkpoints" / f"{name}.ckpt.safetensors"
    log_path = directory / "logs" / f"{name}.jsonl"
    log_path.parent.mkdir(parents=True, exist_ok=True)
    params = params if params is not None else [p for p in module.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    if not 0.0 <= cfg.ema < 1.0:
        raise ValueError(f"{name}: ema must be in [0, 1), got {cfg.ema}")
    averaged = [p.detach().clone() for p in params] if cfg.ema > 0 else []  # the EMA of params
    if cfg.keep_best and heldout is None:
        raise ValueError(f"{name}: keep_best needs held-out rows (holdout_fraction > 0)")
    if cfg.keep_best and cfg.ema > 0:
        raise ValueError(f"{name}: keep_best and ema are exclusive (the held-out losses are the current weights')")
    best = {"loss": math.inf, "step": 0, "state": None}  # keep_best: the lowest held-out loss so far and its weights
    start, elapsed_before = 0, 0.0
    if ckpt.is_file():
        tensors, info = read_tensors(ckpt)
        module.load_state_dict({k[len("model."):]: v for k, v in tensors.items() if k.startswith("model.")})
        # the optimiser is rebuilt from the same config and its lr is set every step: its own
        # param groups are the saved ones
        unflatten_optimizer(opt, "opt", tensors, opt.state_dict()["param_groups"])
        for i, average in enumerate(averaged):
            average.copy_(tensors[f"ema.{i}"])
        if "best_loss" in info:
            best.update(loss=float(info["best_loss"]), step=int(info["best_step"]),
                        state={k[len("best."):]: v for k, v in tensors.items() if k.startswith("best.")})
        start, elapsed_before = int(info["step"]), float(info["elapsed_s"])
        rows = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()] if log_path.exists() else []
        log_path.write_text("".join(json.dumps(r) + "\n" for r in rows if r["step"] <= start))
    elif log_path.exists():
        log_path.unlink()

    def save_checkpoint(step: int, elapsed: float) -> None:
        tensors = {f"model.{k}": v for k, v in module.state_dict().items()}
        tensors.update(flatten_optimizer(opt, "opt")[0])
        tensors.update({f"ema.{i}": average for i, average in enumerate(averaged)})
        metadata = {"step": step, "elapsed_s": elapsed, "component": name}
        if best["state"] is not None:
            tensors.update({f"best.{k}": v for k, v in best["state"].items()})
            metadata.update(best_loss=best["loss"], best_step=best["step"])
        write_tensors(ckpt, tensors, metadata=metadata)

    module.train()
    device = next(module.parameters()).device
    amp = cfg.uses_amp(device)
    g = torch.Generator(device=device)
    t0 = time.perf_counter()
    last_ckpt = t0
    running = None
    bar = tqdm(total=cfg.steps, initial=start, desc=name, dynamic_ncols=True, mininterval=1.0)
    if start:  # said once the bar exists: a Ctrl-C right after it then never lands inside tqdm's constructor
        print(f"{name}: resuming from step {start} ({elapsed_before:.1f} s so far)", flush=True)
    with log_path.open("a") as log:
        for step in range(start, cfg.steps):
            g.manual_seed(seed * 1_000_003 + step)
            for group in opt.param_groups:
                group["lr"] = lr_at(step, cfg)
            idx = torch.randint(num_rows, (cfg.batch_size,), generator=g, device=device)
            with torch.autocast(device_type=device.type, dtype=torch.bfloat16, enabled=amp):
                loss = loss_fn(idx, g)
            loss = loss.float()
            if not bool(torch.isfinite(loss)):
                raise FloatingPointError(f"{name}: loss is {float(loss)} at step {step}; lower the learning rate")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.grad_clip)
            opt.step()
            if averaged:
                with torch.no_grad():
                    torch._foreach_lerp_(averaged, [p.detach() for p in params], 1.0 - cfg.ema)
            value = float(loss.detach())
            running = value if running is None else 0.98 * running + 0.02 * value
            bar.update(1)
            elapsed = elapsed_before + time.perf_counter() - t0
            if step % log_every == 0 or step == cfg.steps - 1:
                row = {"step": step + 1, "loss": value, "loss_ema": running, "lr": lr_at(step, cfg),
                       "elapsed_s": round(elapsed, 3)}
                if heldout is not None:
                    row["heldout_loss"] = _heldout_loss(module, heldout, device, amp, seed)
                    if cfg.keep_best and row["heldout_loss"] < best["loss"]:
                        best.update(loss=row["heldout_loss"], step=step + 1,
                                    state={k: v.detach().clone() for k, v in module.state_dict().items()})
                log.write(json.dumps(row) + "\n")
                log.flush()
                bar.set_postfix(loss=f"{running:.4g}")
            if time.perf_counter() - last_ckpt > checkpoint_every_s and step < cfg.steps - 1:
                save_checkpoint(step + 1, elapsed)
                last_ckpt = time.perf_counter()
    bar.close()
    with torch.no_grad():
        for param, average in zip(params, averaged):  # the average replaces the last step's weights
            param.copy_(average)
    if cfg.keep_best and best["state"] is None:
        raise FloatingPointError(f"{name}: keep_best found no finite held-out loss in its log rows; check the held-out "
                                 "rows for NaN or infinite values")
    if best["state"] is not None:  # keep_best: the lowest held-out loss's weights replace the last step's
        module.load_state_dict(best["state"])
    module.eval()
    elapsed = elapsed_before + time.perf_counter() - t0
    summary = {"component": name, "steps": cfg.steps, "train_time_s": round(elapsed, 3),
               "final_loss_ema": running, "amp": amp}
    if cfg.keep_best:
        summary.update(best_heldout_loss=best["loss"], best_step=best["step"])
    save_component(directory, name, module, {**(meta or {}), "training": summary})
    if ckpt.exists():
        ckpt.unlink()
    return summary
