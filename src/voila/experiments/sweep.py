"""Sweeps: a grid of evaluation settings over the same episode seeds, every episode submitted at once.

A sweep is the cartesian product of its axes (each a field of :class:`EvaluationConfig`, or a
planner or filter option, with a list of values), every cell an evaluation of the same seeds.
All cells' episodes go to one runner together (here, or on Ray), under one progress bar; each
cell has its own episode log, ``OUT/cells/CELL.json.episodes.jsonl``, so an interrupted sweep
resumes where it stopped. ``OUT/sweep.json`` (every cell's summary), ``sweep.md`` and
``sweep.csv`` (one row per cell, returns with standard errors) are written once all are done.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import re
from dataclasses import dataclass, fields, replace
from pathlib import Path

from voila.experiments.evaluate import Evaluation, EvaluationConfig, run_evaluations
from voila.learning.io import write_text
from voila.problems import Problem

GRID_FIELDS = ("lam", "planning_time_s", "num_particles")  # EvaluationConfig fields a sweep may vary


@dataclass(frozen=True)
class Axis:
    """One axis of a sweep: ``kind`` "config" (an :class:`EvaluationConfig` field), "planner" or
    "filter" (an option of the planner's or the filter's config), its ``name`` and ``values``."""

    kind: str  # "config", "planner" or "filter"
    name: str  # the field or option name
    values: tuple  # the values the sweep takes, in order

    def __post_init__(self):
        if self.kind not in ("config", "planner", "filter"):
            raise ValueError(f"an axis is of kind config, planner or filter, not {self.kind!r}")
        if self.kind == "config" and self.name not in GRID_FIELDS:
            raise ValueError(f"a sweep varies the config fields {', '.join(GRID_FIELDS)} (and planner and filter "
                             f"options), not {self.name!r}")
        if not self.values:
            raise ValueError(f"the axis {self.name} has no values")


def parse_seeds(text: str) -> tuple[int, int]:
    """``"A-B"`` (or ``"A"``) -> (first seed, number of episodes)."""
    match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", text)
    if not match or (match.group(2) is not None and int(match.group(2)) < int(match.group(1))):
        raise ValueError(f"--seeds takes FIRST-LAST (e.g. 0-19) or one seed, got {text!r}")
    first = int(match.group(1))
    last = int(match.group(2)) if match.group(2) is not None else first
    return first, last - first + 1


def cells(base: EvaluationConfig, axes: list[Axis]) -> list[tuple[dict, EvaluationConfig]]:
    """``(labels, config)`` of every cell of the grid, the last axis varying fastest: ``labels``
    maps each axis's name to the cell's value, ``config`` is ``base`` with them set."""
    out = []
    for values in itertools.product(*(axis.values for axis in axes)):
        config, planner, filters = {}, dict(base.planner_options), dict(base.filter_options)
        for axis, value in zip(axes, values):
            {"config": config, "planner": planner, "filter": filters}[axis.kind][axis.name] = value
        out.append(({axis.name: value for axis, value in zip(axes, values)},
                    replace(base, **config, planner_options=tuple(planner.items()),
                            filter_options=tuple(filters.items()))))
    return out


def cell_name(labels: dict) -> str:
    """A file name of a cell's labels, e.g. ``lam=1.25_k_o=2``."""
    text = "_".join(f"{k}={v}" for k, v in labels.items()) or "base"
    return re.sub(r"[^A-Za-z0-9_.=+-]", "-", text)


def sweep_tables(rows: list[dict], axis_names: list[str]) -> tuple[str, str]:
    """(Markdown, CSV) of the sweep's cells: axis values, episodes, success, return +- s.e., steps, time."""
    head = [*axis_names, "episodes", "success (%)", "avg total discounted reward", "steps (mean)",
            "planning time per step (s)"]
    body = [[*(str(row["labels"][n]) for n in axis_names), str(row["episodes"]), f"{100 * row['success_rate']:.1f}",
             f"{row['discounted_return_mean']:.2f} +- {row['discounted_return_se']:.2f}", f"{row['steps_mean']:.1f}",
             f"{row['planning_time_per_step_mean']:.3f}"] for row in rows]
    md = ["| " + " | ".join(head) + " |", "|---" * len(head) + "|", *("| " + " | ".join(r) + " |" for r in body)]
    buffer = io.StringIO()
    csv.writer(buffer).writerows([head, *body])
    return "\n".join(md), buffer.getvalue()


def run_sweep(problem: Problem, base: EvaluationConfig, axes: list[Axis], out: str | Path, runner=None,
              progress: bool = True, on_episode=None) -> dict:
    """Every cell of the grid (:func:`cells`) over ``base``'s seeds, logged under ``out/cells/``;
    writes ``sweep.json``, ``sweep.md`` and ``sweep.csv`` into ``out`` and returns
    ``{"cells": [...], "markdown": ...}`` (see the module doc). ``on_episode(cell, i, episode)``
    is called as each episode is logged."""
    out = Path(out)
    names = [axis.name for axis in axes]
    if len(set(names)) != len(names):
        raise ValueError(f"an axis is given twice: {names}")
    grid = cells(base, axes)
    world_model = None
    evaluations = []
    for labels, config in grid:
        evaluation = Evaluation(problem, config, out / "cells" / f"{cell_name(labels)}.json", world_model)
        world_model = world_model or evaluation.source.world_model  # one model for every cell (same model, dtype)
        evaluations.append(evaluation)
    results = run_evaluations(evaluations, runner, progress=progress, on_episode=on_episode,
                              desc=f"sweep on {problem.name}: {len(grid)} cells x {base.episodes} episodes")
    rows = [{"labels": labels, "file": str(out / "cells" / f"{cell_name(labels)}.json"),
             **{k: v for k, v in result.items() if k not in ("config", "per_episode")}}
            for (labels, _), result in zip(grid, results)]
    md, csv_text = sweep_tables(rows, names)
    title = (f"Sweep on {problem.name} ({problem.split}): planner {base.planner}, model {base.model}, seeds "
             f"{base.seed}-{base.seed + base.episodes - 1}")
    write_text(out / "sweep.md", f"{title}\n\n{md}\n")
    write_text(out / "sweep.csv", csv_text)
    base_fields = {f.name: getattr(base, f.name) for f in fields(base)}
    write_text(out / "sweep.json", json.dumps({"problem": problem.name, "split": problem.split,
                                               "base": base_fields, "axes": [axis.__dict__ for axis in axes],
                                               "cells": rows}, indent=2, default=list))
    return {"cells": rows, "markdown": f"{title}\n\n{md}"}
