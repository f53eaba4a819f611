"""Figures a person would rather look at than read: belief evolution over an episode."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from voila.agent import EpisodeResult
from voila.problems import Problem


def plot_belief_evolution(
    problem: Problem, result: EpisodeResult, path: str | Path, max_panels: int = 12, title: str = ""
) -> Path:
    """One panel per step (evenly thinned to ``max_panels``): particles (blue), the true state
    (black star) and the path so far. Needs an episode run with ``record_particles=True``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if result.initial_particles is None or any(s.particles is None for s in result.steps):
        raise ValueError("the episode has no recorded particles: run it with record_particles=True")
    frames = [(0, result.initial_particles, result.steps[0].state if result.steps else None)]
    frames += [(s.t + 1, s.particles, s.next_state) for s in result.steps]
    if len(frames) > max_panels:
        keep = np.unique(np.linspace(0, len(frames) - 1, max_panels).round().astype(int))
        frames = [frames[i] for i in keep]
    cols = min(4, len(frames))
    rows = math.ceil(len(frames) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 1.9 * rows), squeeze=False)
    trajectory = np.array([result.steps[0].state] + [s.next_state for s in result.steps]) if result.steps else None
    i, j = problem.spec.plot_dims
    for ax, (t, particles, state) in zip(axes.flat, frames):
        if problem.spec.draw_world is not None:
            problem.spec.draw_world(ax, problem)
        p = np.asarray(particles)
        ax.scatter(p[:, i], p[:, j], s=1, alpha=0.3, color="tab:blue", linewidths=0)
        if trajectory is not None:
            ax.plot(trajectory[: t + 1, i], trajectory[: t + 1, j], color="k", lw=0.8)
            ax.plot(trajectory[t, i], trajectory[t, j], marker="*", color="k", markersize=8)
        ax.set_title(f"t = {t}", fontsize=9)
    outcome = "success" if result.success else "failure"
    fig.suptitle(title or f"{problem.name}: belief evolution ({outcome}, {result.num_steps} steps, "
                 f"discounted return {result.discounted_return:.1f})", fontsize=10)
    return _save(fig, axes, len(frames), path)


def plot_learning_curves(model_dir: str | Path, path: str | Path) -> Path:
    """One panel per trained component: its loss (from ``MODEL_DIR/logs/NAME.jsonl``) vs step."""
    import json

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    logs = sorted((Path(model_dir) / "logs").glob("*.jsonl"))
    if not logs:
        raise FileNotFoundError(f"no loss logs (logs/*.jsonl) in {model_dir}: train a model there first")
    cols = min(3, len(logs))
    rows = math.ceil(len(logs) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    for ax, log in zip(axes.flat, logs):
        entries = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        steps = [e["step"] for e in entries if "loss" in e]
        losses = [e["loss"] for e in entries if "loss" in e]
        ax.plot(steps, losses, lw=1)
        if losses and min(losses) > 0:
            ax.set_yscale("log")
        ax.set_title(log.stem, fontsize=9)
        ax.set_xlabel("step")
        ax.set_ylabel("loss")
        ax.grid(alpha=0.3)
    return _save(fig, axes, len(logs), path)


def _save(fig, axes, used: int, path: str | Path) -> Path:
    """Hide the grid's unused panels, lay out, write a PNG (folders created), close."""
    import matplotlib.pyplot as plt

    for ax in list(axes.flat)[used:]:
        ax.axis("off")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
