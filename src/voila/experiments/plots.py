"""Figures a person can read without the code: a belief's evolution over an episode, a
problem's image observations at start states of its evaluation splits, and the learning curves
of a trained model.

Nothing here names a problem: what the world looks like (``ProblemSpec.draw_world``, its
artists' ``label``s entering the legend), which state dimensions are drawn (``plot_dims``), the
actions' names (``action_name``), whether observations are images (``obs_dtype == "uint8"``,
laid out ``[C, H, W]``), an optional one-line summary of a belief
(``belief_caption(problem, particles [N, S], weights [N]) -> str``), further particle clouds
(``plot_more_dims``) and a drawing of o_t at the true state (``draw_observation``) come from the
problem.
"""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path

import numpy as np
import torch

from voila.agent import EpisodeResult
from voila.problems import Problem, make, spec

# what each component's loss is (voila.learning: diffusion.py, distill.py, likelihood.py, autoencoder.py)
LOSS_CAPTIONS = {
    "transition_diffusion": "v_T, the transition denoiser: v-prediction MSE on normalised s' - s (1: predicting 0)",
    "transition_distilled": "f_T, one-step transitions: MSE to the teacher's ODE sample from the same noise",
    "observation_mean": "mu, the observation mean: MSE on normalised o (or z; 1: predicting the data's mean)",
    "observation_diffusion": "v_Z, the observation denoiser: v-prediction MSE on normalised o - mu (or o, z; 1: predicting 0)",
    "observation_distilled": "f_Z, one-step observations: MSE to the teacher's ODE sample from the same noise",
    "likelihood": "l, the likelihood: InfoNCE cross-entropy of each true (s', o) pair among the batch's B (chance: log B)",
    "autoencoder": "E and D, the image autoencoder: mean squared pixel error (pixels in [0, 1])",
}


MORE_COLOURS = ("tab:green", "tab:purple", "tab:cyan", "tab:olive", "tab:pink")  # particles of ProblemSpec.plot_more_dims


def belief_figure(problem: Problem, result: EpisodeResult, max_panels: int = 12, title: str = ""):
    """The figure of :func:`plot_belief_evolution` (a matplotlib ``Figure``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    if result.initial_particles is None or any(s.particles is None for s in result.steps):
        raise ValueError("the episode has no recorded particles: run it with record_particles=True")
    spec = problem.spec
    # panel t: the belief the plan at t starts from (after o_t), the true state s_t, the action taken at t
    frames = [(0, result.initial_particles, result.initial_observation)]
    frames += [(s.t + 1, s.particles, s.observation) for s in result.steps]
    if len(frames) > max_panels:
        keep = np.unique(np.linspace(0, len(frames) - 1, max_panels).round().astype(int))
        frames = [frames[k] for k in keep]
    cols = min(4, len(frames))
    rows = math.ceil(len(frames) / cols)
    height = 2.4 * rows + 0.6
    if spec.image:  # each panel: the world and, in a narrow axis right of it, o_t
        fig = plt.figure(figsize=(3.9 * cols, height))
        grid = fig.add_gridspec(rows, cols)
        pairs = np.array([grid[k].subgridspec(1, 2, width_ratios=[2.4, 1], wspace=0.05).subplots()
                          for k in range(rows * cols)])  # [rows * cols, 2]
        axes, images = pairs[:, 0].reshape(rows, cols), pairs[:, 1]
        for ax in images[len(frames):]:
            ax.axis("off")
    else:
        fig, axes = plt.subplots(rows, cols, figsize=(3.4 * cols, height), squeeze=False)
        images = np.full(axes.shape, None)
    trajectory = np.array([result.steps[0].state] + [s.next_state for s in result.steps]) if result.steps else None
    i, j = spec.plot_dims
    caption = spec.belief_caption
    for ax, image_ax, (t, particles, observation) in zip(axes.flat, images.flat, frames):
        if spec.draw_world is not None:
            spec.draw_world(ax, problem)
        else:
            ax.set_xlabel(f"state dimension {i}", fontsize=7)
            ax.set_ylabel(f"state dimension {j}", fontsize=7)
            ax.tick_params(labelsize=6)
        p = np.asarray(particles)
        if trajectory is not None:
            ax.plot(trajectory[: t + 1, i], trajectory[: t + 1, j], color="k", lw=0.8, zorder=2)
            # hollow, under the particles: a belief collapsed onto the true state stays visible
            ax.plot(trajectory[t, i], trajectory[t, j], marker="*", markersize=13, markerfacecolor="none",
                    markeredgecolor="k", markeredgewidth=1.0, linestyle="none", zorder=3)
        ax.scatter(p[:, i], p[:, j], s=2, alpha=0.3, color="tab:blue", linewidths=0, zorder=4)
        for k, (more_i, more_j, label) in enumerate(spec.plot_more_dims):
            color = MORE_COLOURS[k % len(MORE_COLOURS)]
            ax.scatter(p[:, more_i], p[:, more_j], s=3, alpha=0.3, color=color, linewidths=0, zorder=4)
        if spec.draw_observation is not None and observation is not None and trajectory is not None:
            spec.draw_observation(ax, problem, trajectory[t], observation)
        action = f"action {spec.action_name(result.steps[t].action)}" if t < result.num_steps else "episode over"
        lines = [f"t = {t}: {action}"]
        if caption is not None:  # run_episode records the particles, not their weights: each counts alike
            lines.append(caption(problem, torch.as_tensor(p, dtype=torch.float64), torch.full((len(p),), 1 / len(p))))
        ax.set_title("\n".join(lines), fontsize=8)
        if image_ax is not None:
            ax.set_anchor("E")  # the world next to its o_t
            image_ax.set_anchor("W")
            if observation is None:  # o_0 of an episode that did not observe its start
                image_ax.axis("off")
            else:
                _show_image(image_ax, observation)
                image_ax.set_title(f"observation o_{t}", fontsize=7)
    handles = [Line2D([], [], marker="o", color="tab:blue", alpha=0.6, linestyle="none", markersize=4,
                      label="belief particles"),
               Line2D([], [], marker="*", markersize=10, markerfacecolor="none", markeredgecolor="k",
                      linestyle="none", label="true state"),
               Line2D([], [], color="k", lw=0.8, label="true path")]
    handles += [Line2D([], [], marker="o", color=MORE_COLOURS[k % len(MORE_COLOURS)], alpha=0.6, linestyle="none",
                       markersize=4, label=f"belief: {label}") for k, (_, _, label) in enumerate(spec.plot_more_dims)]
    for handle, label in zip(*axes.flat[0].get_legend_handles_labels()):  # what the problem's drawing labels
        if label not in [h.get_label() for h in handles]:
            handles.append(handle)
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    outcome = "success" if result.success else "failure"
    fig.suptitle(title or f"{problem.name}: belief evolution ({outcome}, {result.num_steps} steps, "
                 f"discounted return {result.discounted_return:.1f})", fontsize=10)
    _tidy(fig, axes, len(frames), bottom=0.5 / height)
    return fig


def plot_belief_evolution(
    problem: Problem, result: EpisodeResult, path: str | Path, max_panels: int = 12, title: str = ""
) -> Path:
    """One panel per step (evenly thinned to ``max_panels``) of an episode run with
    ``record_particles=True``: the world as the problem draws it, the belief's particles (blue,
    drawn over the hollow star of the true state, so a collapsed belief stays visible), the path so
    far, the problem's further particle clouds (``plot_more_dims``) and o_t drawn at the true
    state (``draw_observation``), and in each panel's title the action taken and the problem's
    ``belief_caption`` where it has one; a legend names every mark. Where observations are images, the observation o_t the
    belief of panel t has taken in is shown beside it. Writes a PNG to ``path`` (folders created)."""
    return _save(belief_figure(problem, result, max_panels, title), path)


def observation_strip_figure(problem_name: str, per_split: int = 6, seed: int = 0):
    """The figure of :func:`plot_observation_strip` (a matplotlib ``Figure``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    problem_spec = spec(problem_name)
    if not problem_spec.image:
        raise ValueError(f"{problem_name}'s observations are {problem_spec.obs_dtype} vectors, not images: "
                         "it has no observation strip")
    splits = problem_spec.eval_splits
    label_width = 2.2  # inches of the column naming each split, beside images 1.25 wide
    fig, axes = plt.subplots(len(splits), per_split + 1, squeeze=False,
                             figsize=(label_width + 1.25 * per_split, 1.45 * len(splits) + 0.5),
                             width_ratios=[label_width / 1.25] + [1] * per_split)
    i, j = problem_spec.plot_dims
    for row, split in zip(axes, splits):
        problem = make(problem_name, split=split)
        generator = torch.Generator().manual_seed(seed)
        states = problem.sample_start_states(per_split, generator=generator).double()  # [per_split, S]
        actions = torch.full((per_split,), problem.null_action)
        observations = problem.simulator.sample_observations(states, actions, generator=generator)  # [n, C, H, W]
        label = "\n".join(textwrap.wrap(f"{split}: {problem_spec.splits[split].description}", 30))
        row[0].text(0, 0.5, label, fontsize=7, va="center", ha="left", transform=row[0].transAxes)
        row[0].axis("off")
        for ax, state, observation in zip(row[1:], states.tolist(), observations):
            _show_image(ax, observation)
            ax.set_xlabel(f"s[{i}], s[{j}] = {state[i]:.1f}, {state[j]:.1f}", fontsize=6)
    fig.suptitle(f"{problem_name}: the observation of {per_split} start states per evaluation split "
                 f"(action {problem_spec.action_name(problem_spec.null_action)}, seed {seed})", fontsize=9)
    _tidy(fig, axes, axes.size)
    return fig


def plot_observation_strip(problem_name: str, path: str | Path, per_split: int = 6, seed: int = 0) -> Path:
    """For an image-observation problem, one row per evaluation split (named and described):
    the simulator's observations (with the null action, as reset takes o_0) of ``per_split``
    start states drawn from the split (generator seeded with ``seed`` in every split, so splits
    that share a start distribution show the same positions), each above its plotted state
    coordinates. Other problems raise ``ValueError``. Writes a PNG to ``path`` (folders created)."""
    return _save(observation_strip_figure(problem_name, per_split, seed), path)


def learning_curves_figure(model_dir: str | Path):
    """The figure of :func:`plot_learning_curves` (a matplotlib ``Figure``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    logs = sorted((Path(model_dir) / "logs").glob("*.jsonl"))
    if not logs:
        raise FileNotFoundError(f"no loss logs (logs/*.jsonl) in {model_dir}: train a model there first")
    cols = min(3, len(logs))
    rows = math.ceil(len(logs) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 3.2 * rows), squeeze=False)
    for ax, log in zip(axes.flat, logs):
        entries = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        steps = [e["step"] for e in entries]
        ax.plot(steps, [e["loss"] for e in entries], lw=0.8, alpha=0.3, color="tab:blue", label="loss of a batch")
        ax.plot(steps, [e["loss_ema"] for e in entries], lw=1.5, color="tab:blue", label="smoothed (EMA, 0.98)")
        held = [(e["step"], e["heldout_loss"]) for e in entries if "heldout_loss" in e]
        if held:
            ax.plot(*zip(*held), lw=1.5, color="tab:orange", marker=".", label="held-out rows")
        losses = [e["loss"] for e in entries] + [loss for _, loss in held]
        if min(losses) > 0 and max(losses) > 10 * min(losses):
            ax.set_yscale("log")
        ax.set_title("\n".join([log.stem, *textwrap.wrap(LOSS_CAPTIONS.get(log.stem, ""), 62)]), fontsize=7)
        ax.set_xlabel("optimiser step", fontsize=8)
        ax.set_ylabel("loss", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    _tidy(fig, axes, len(logs))
    return fig


def plot_learning_curves(model_dir: str | Path, path: str | Path) -> Path:
    """One panel per trained component (from ``MODEL_DIR/logs/NAME.jsonl``): its loss per batch
    (faint), smoothed, on held-out rows where the training logged it, against the optimiser step,
    with a line saying what the loss is. Writes a PNG to ``path`` (folders created)."""
    return _save(learning_curves_figure(model_dir), path)


def _show_image(ax, observation) -> None:
    """Draw an image observation ``[C, H, W]`` (uint8, a tensor or nested lists; C = 1 grey) on
    ``ax``, pixel for pixel, without ticks."""
    image = np.asarray(observation, dtype=np.uint8).transpose(1, 2, 0)  # [H, W, C]
    if image.shape[2] == 1:
        ax.imshow(image[..., 0], cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    else:
        ax.imshow(image, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])


def _tidy(fig, axes, used: int, bottom: float = 0.0) -> None:
    """Hide the grid's unused panels and lay out, keeping ``bottom`` (a figure fraction) free."""
    for ax in list(axes.flat)[used:]:
        ax.axis("off")
    fig.tight_layout(rect=(0, bottom, 1, 1))


def _save(fig, path: str | Path) -> Path:
    """Write ``fig`` as a PNG (folders created) and close it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
