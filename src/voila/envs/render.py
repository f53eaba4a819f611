"""Drawing a problem's world on a matplotlib axis (for belief-evolution figures)."""

from __future__ import annotations

from voila.envs import floor_positioning as fp
from voila.problems import Problem


def draw_floor_positioning(ax, task: fp.FloorPositioningTask) -> None:
    """Arena, middle wall, short walls, true goals (green) and false goals (red)."""
    import matplotlib.patches as patches

    ax.add_patch(patches.Rectangle((0, 0), fp.ARENA_WIDTH, fp.ARENA_HEIGHT, fill=False, lw=2, color="k"))
    ax.plot([0, fp.ARENA_WIDTH], [fp.MIDDLE_WALL_Y] * 2, color="k", lw=2)
    for x, lo, hi in fp.SHORT_WALLS:
        ax.plot([x, x], [lo, hi], color="k", lw=3)
    radius = fp.GOAL_RADIUS_SQ**0.5
    for (gx, gy), colour in [*((g, "tab:green") for g in task.true_goals), *((g, "tab:red") for g in task.false_goals)]:
        ax.add_patch(patches.Circle((gx, gy), radius, color=colour, alpha=0.35))
    ax.set_xlim(-0.05, fp.ARENA_WIDTH + 0.05)
    ax.set_ylim(-0.05, fp.ARENA_HEIGHT + 0.05)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


DRAWERS = {"floor-positioning": draw_floor_positioning}


def draw_world(ax, problem: Problem) -> None:
    """Draw ``problem``'s world; problems without a drawer get a plain axis."""
    drawer = DRAWERS.get(problem.name)
    if drawer is not None:
        drawer(ax, problem.task)
