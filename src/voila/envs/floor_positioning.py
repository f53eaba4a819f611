"""FloorPositioning (the paper's simple benchmark), exactly as ``shared/specs/floor_positioning.md``.

A point robot in a 2 m x 1 m arena split by a horizontal middle wall into a lower and an upper
floor. State (x, y); 9 actions, action k moves by 0.05 * ((k % 3) - 1, (k // 3) - 1) (k = 4 is
STAY); observations are the 4 distances [left, down, right, up] to the nearest wall or border
with N(0, 0.01^2) noise. The vertical readings are identical on both floors; only within 0.1 m
of a floor's bottom or top does a short vertical wall reveal which floor the robot is on.

All computations run in the dtype and on the device of the input states. The hot functions
(transition, readings, reward, heuristic) compute on CPU tensors through numpy's kernels, the same
code on torch's elsewhere (:func:`voila.ops.array_namespace`), with the same values.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy
import torch

from voila.ops import array_namespace, as_arrays, as_tensor, astype, torch_dtype, transposed
from voila.pomdp import Task, WorldModel, check_actions, check_observations, check_states, default_device, goal_return

ARENA_WIDTH = 2.0
ARENA_HEIGHT = 1.0
MIDDLE_WALL_Y = 0.5
# Short vertical walls (x, y_lo, y_hi): two on the lower floor, two on the upper floor.
SHORT_WALLS = ((0.4, 0.0, 0.1), (0.4, 0.4, 0.5), (1.2, 0.5, 0.6), (1.2, 0.9, 1.0))
STEP = 0.05
NUM_ACTIONS = 9
STAY = 4
OBS_STD = 0.01
GOAL_RADIUS_SQ = 0.01  # goal test: squared distance + GOAL_EPS <= GOAL_RADIUS_SQ (radius 0.1 m)
GOAL_EPS = 1e-6
# Goal centres (lower floor, upper floor). The true goals are also part of the world: a move
# whose end point lies in the true goal of the robot's floor is never blocked.
TRUE_GOALS = ((2.0, 0.25), (0.0, 0.75))
FALSE_GOALS = ((0.0, 0.25), (2.0, 0.75))


@functools.lru_cache(maxsize=64)
def action_deltas(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """The displacement of each action as two columns ``[9], [9]``: 0.05 * ((k % 3) - 1) and
    0.05 * ((k // 3) - 1).

    Cached per (dtype, device), like the other constant tables here: callers must not write to it.
    """
    k = torch.arange(NUM_ACTIONS, device=device)
    return ((k % 3) - 1).to(dtype) * STEP, ((k // 3) - 1).to(dtype) * STEP


def attempted_moves(x, y, actions):
    """The end point of each move before any blocking: ``[B], [B], [B] -> [B], [B]``, tensors or
    numpy arrays (:func:`voila.ops.array_namespace`), the kind given."""
    if isinstance(x, numpy.ndarray):
        dx, dy = (d.numpy() for d in action_deltas(torch_dtype(x), torch.device("cpu")))
    else:
        dx, dy = action_deltas(x.dtype, x.device)
    return x + dx[actions], y + dy[actions]


def columns(states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """x and y of ``states [B, 2]`` as two ``[B]`` views (strided, no copy; the hot functions,
    which run many tests on them, take contiguous copies instead, :func:`voila.ops.transposed`)."""
    return states[:, 0], states[:, 1]


def goal_offsets(x, y, lower_floor, goals: Sequence[Sequence[float]]):
    """(x, y) minus the centre of each point's floor's goal, in ``x``'s dtype: ``[B] x 3 -> [B], [B]``
    (``lower_floor`` bool), tensors or numpy arrays, the kind given.

    ``goals`` is ((x, y) of the lower floor's goal, (x, y) of the upper's).
    """
    xp = numpy if isinstance(x, numpy.ndarray) else torch
    (lower_x, lower_y), (upper_x, upper_y) = goals
    return xp.where(lower_floor, x - lower_x, x - upper_x), xp.where(lower_floor, y - lower_y, y - upper_y)


def in_goal(x, y, lower_floor, goals: Sequence[Sequence[float]]):
    """Goal test of the points (x, y) against the goal of each point's floor: ``[B] x 3 -> [B]``
    bool, of the kind given. ``goals`` as in :func:`goal_offsets`."""
    dx, dy = goal_offsets(x, y, lower_floor, goals)
    return dx * dx + dy * dy + GOAL_EPS <= GOAL_RADIUS_SQ


def _in_own_floors_goal(states, goals: Sequence[Sequence[float]]):
    """:func:`in_goal` of ``states [B, 2]`` (a tensor or a numpy array) against the goal of each
    state's own floor: ``-> [B]`` bool, of the kind given."""
    x, y = transposed(states)
    return in_goal(x, y, y <= MIDDLE_WALL_Y, goals)


def _walls_by_x() -> tuple[tuple[float, tuple[tuple[float, float], ...]], ...]:
    """SHORT_WALLS grouped by their x: ((x, ((y_lo, y_hi), ...)), ...), checked to be taller than
    a move's vertical step (:func:`next_states_of` relies on it)."""
    if any(hi - lo <= STEP + 1e-6 for _, lo, hi in SHORT_WALLS):  # (1e-6: y + STEP's rounding in float32)
        raise ValueError("next_states_of assumes short walls taller than a move's vertical step")
    xs = sorted({wx for wx, _, _ in SHORT_WALLS})
    return tuple((wx, tuple((lo, hi) for x, lo, hi in SHORT_WALLS if x == wx)) for wx in xs)


WALLS_BY_X = _walls_by_x()


def next_states_of(states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """The deterministic transition: ``[B, 2], [B] -> [B, 2]``.

    A move is blocked (state unchanged) if its end point leaves the arena, crosses the middle
    wall, or crosses a short wall's x while the start or end y lies strictly inside that wall's
    band; a move whose end point is in the true goal of the robot's floor is never blocked.
    (The tests run on contiguous [B] columns against Python constants, a loop over the walls' x
    positions: broadcasting [B, 4] comparisons is several times slower on CPU. "The start or end y
    strictly inside (lo, hi)" is tested as max(y, y') > lo and min(y, y') < hi, the same for bands
    taller than a move's vertical step, which ``_walls_by_x`` checks.)
    """
    xp = array_namespace(states, actions)
    s, a = as_arrays(xp, states, actions)
    cx, cy = transposed(s)
    nx, ny = attempted_moves(cx, cy, a)
    lower = cy <= MIDDLE_WALL_Y
    blocked = (nx < 0.0) | (nx > ARENA_WIDTH) | (ny < 0.0) | (ny > ARENA_HEIGHT)
    blocked |= (lower & (ny > MIDDLE_WALL_Y)) | ((cy >= MIDDLE_WALL_Y) & (ny < MIDDLE_WALL_Y))
    y_low, y_high = xp.minimum(cy, ny), xp.maximum(cy, ny)
    for wx, bands in WALLS_BY_X:
        crosses_x = ((cx <= wx) & (nx > wx)) | ((cx >= wx) & (nx < wx))
        (lo, hi), *others = bands
        in_band = (y_high > lo) & (y_low < hi)
        for lo, hi in others:
            in_band |= (y_high > lo) & (y_low < hi)
        blocked |= crosses_x & in_band
    stays = blocked & ~in_goal(nx, ny, lower, TRUE_GOALS)
    out = torch.empty_like(states)
    (rows,) = as_arrays(xp, out)
    rows[:, 0], rows[:, 1] = xp.where(stays, cx, nx), xp.where(stays, cy, ny)
    return out


def _disjoint_bands() -> tuple[tuple[float, float, float], ...]:
    """SHORT_WALLS as (y_lo, y_hi, x), checked to have pairwise disjoint y bands: a reading then
    meets at most one short wall, the one whose band holds the robot's y."""
    bands = sorted((lo, hi, wx) for wx, lo, hi in SHORT_WALLS)
    if any(hi > next_lo for (_, hi, _), (next_lo, _, _) in zip(bands, bands[1:])):
        raise ValueError("observation_means assumes short walls with disjoint y bands")
    return tuple(bands)


BANDS = _disjoint_bands()


def observation_means(states: torch.Tensor) -> torch.Tensor:
    """Noise-free readings [left, down, right, up] of ``states [B, 2] -> [B, 4]`` (strict tests).

    The horizontal readings see the one short wall whose y band holds y, if any (the bands are
    disjoint): its x is gathered per point as a sum over the bands (one term non-zero), so each
    reading takes one test instead of one per wall.
    """
    xp = array_namespace(states)
    (s,) = as_arrays(xp, states)
    x, y = transposed(s)  # contiguous columns: these many tests are faster on them
    readings = torch.empty(states.shape[0], 4, dtype=states.dtype, device=states.device)  # stack() is 10x slower
    (out,) = as_arrays(xp, readings)
    seen = wall_x = None  # where y lies in some wall's band; that wall's x (0 elsewhere)
    for lo, hi, wx in BANDS:
        inside = (y > lo) & (y < hi)
        seen = inside if seen is None else seen | inside
        wall_x = astype(inside, x) * wx if wall_x is None else wall_x + astype(inside, x) * wx
    out[:, 0] = xp.where(seen & (x > wall_x), x - wall_x, x)
    out[:, 2] = xp.where(seen & (x < wall_x), wall_x - x, ARENA_WIDTH - x)
    under_middle_wall = (x > 0) & (x < ARENA_WIDTH)
    out[:, 1] = xp.where(under_middle_wall & (y > MIDDLE_WALL_Y), xp.minimum(y, y - MIDDLE_WALL_Y), y)
    out[:, 3] = xp.where(
        under_middle_wall & (y < MIDDLE_WALL_Y), xp.minimum(ARENA_HEIGHT - y, MIDDLE_WALL_Y - y), ARENA_HEIGHT - y
    )
    return readings


class FloorPositioningWorld(WorldModel):
    """The true world model of FloorPositioning: deterministic T, Gaussian Z (exact log-density)."""

    state_dim = 2
    obs_shape = (4,)
    num_actions = NUM_ACTIONS

    def sample_next_states(
        self, states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """s' = T(s, a) (deterministic): ``[B, 2], [B] -> [B, 2]``."""
        check_states(states, 2)
        check_actions(actions, NUM_ACTIONS, states.shape[0])
        return next_states_of(states, actions)

    def observation_means(self, next_states: torch.Tensor) -> torch.Tensor:
        """The noise-free readings [left, down, right, up] of s': ``[B, 2] -> [B, 4]``."""
        check_states(next_states, 2, "next_states")
        return observation_means(next_states)

    def sample_observations(
        self, next_states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """o = readings(s') + N(0, 0.01^2 I): ``[B, 2], [B] -> [B, 4]``."""
        check_states(next_states, 2, "next_states")
        check_actions(actions, NUM_ACTIONS, next_states.shape[0])
        means = observation_means(next_states)
        noise = torch.randn(means.shape, generator=generator, dtype=means.dtype, device=means.device)
        return torch.add(means, noise, alpha=OBS_STD)

    def log_likelihood(
        self, next_states: torch.Tensor, actions: torch.Tensor, observations: torch.Tensor
    ) -> torch.Tensor:
        """Exact Gaussian log-density log Z(s', a, o): ``[B, 2], [B], [B, 4] -> [B]``."""
        check_states(next_states, 2, "next_states")
        check_actions(actions, NUM_ACTIONS, next_states.shape[0])
        check_observations(observations, self.obs_shape, next_states.shape[0])
        xp = array_namespace(next_states, observations)
        means, o = as_arrays(xp, observation_means(next_states), observations)
        z = (o - astype(means, o)) / OBS_STD
        return as_tensor(-0.5 * (z * z).sum(axis=1) - 4 * math.log(OBS_STD * math.sqrt(2 * math.pi)))


@dataclass(frozen=True)
class FloorPositioningTask(Task):
    """The paper's task over the FloorPositioning world; goals and rewards may be varied.

    Rewards: ``goal_reward`` on reaching the true goal of the robot's floor (terminal);
    ``step_reward`` on every non-terminal step, plus ``false_goal_reward`` on a step whose
    attempted end point (s + move, before any blocking) enters the false goal's radius from
    outside it. A variant's goals change reward and termination only: the world (and so any
    world model, true or learned) stays the same.
    """

    true_goals: tuple[tuple[float, float], tuple[float, float]] = TRUE_GOALS  # (lower-floor, upper-floor) centres
    false_goals: tuple[tuple[float, float], tuple[float, float]] = FALSE_GOALS  # (lower-floor, upper-floor) centres
    goal_reward: float = 100.0  # on reaching the true goal
    false_goal_reward: float = -100.0  # on entering the false goal's radius
    step_reward: float = -1.0  # on every non-terminal step
    discount: float = 0.99  # gamma
    max_steps: int = 200  # episode length limit
    num_actions: int = NUM_ACTIONS  # 8 compass moves and STAY

    def sample_initial_states(
        self, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """b_0: x ~ U[0.8, 1.2], y ~ U[0.1, 0.4] or U[0.6, 0.9] with probability 1/2 each: ``-> [n, 2]``."""
        device = default_device(generator, device)
        u = torch.rand(n, 3, generator=generator, device=device)
        x = 0.8 + 0.4 * u[:, 0]
        y = 0.1 + 0.3 * u[:, 1] + 0.5 * (u[:, 2] < 0.5)
        return torch.stack([x, y], dim=1)

    def is_terminal(self, next_states: torch.Tensor) -> torch.Tensor:
        """In the true goal of the state's floor: ``[B, 2] -> [B]`` bool."""
        check_states(next_states, 2, "next_states")
        (s_next,) = as_arrays(array_namespace(next_states), next_states)
        return as_tensor(_in_own_floors_goal(s_next, self.true_goals))

    def reward_and_terminal(
        self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """R(s, a, s') and the goal test of s' (the reward's own): ``[B, 2], [B], [B, 2] -> [B], [B] bool``."""
        check_states(states, 2)
        check_actions(actions, NUM_ACTIONS, states.shape[0])
        check_states(next_states, 2, "next_states")
        xp = array_namespace(states, actions, next_states)
        s, a, s_next = as_arrays(xp, states, actions, next_states)
        x, y = transposed(s)
        lower = y <= MIDDLE_WALL_Y
        attempted_x, attempted_y = attempted_moves(x, y, a)
        entered_false = in_goal(attempted_x, attempted_y, lower, self.false_goals)
        entered_false &= ~in_goal(x, y, lower, self.false_goals)
        ongoing = self.step_reward + self.false_goal_reward * astype(entered_false, x)
        terminal = _in_own_floors_goal(s_next, self.true_goals)  # is_terminal's test
        reward = xp.where(terminal, xp.full_like(ongoing, self.goal_reward), ongoing)
        return as_tensor(reward), as_tensor(terminal)

    def reward(self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        """R(s, a, s'): ``[B, 2], [B], [B, 2] -> [B]``."""
        return self.reward_and_terminal(states, actions, next_states)[0]

    def heuristic_value(self, states: torch.Tensor) -> torch.Tensor:
        """An optimistic value of a known state, walls ignored: ``[B, 2] -> [B]``.

        n = the fewest 8-compass moves after which the goal's disc can be reached: the least n
        whose square of half-width h = 0.05 n around the state touches the disc (at least 1).
        Value = n - 1 step rewards, then the goal reward, discounted; terminal states are worth 0.
        """
        xp = array_namespace(states)
        x, y = transposed(*as_arrays(xp, states))
        dx, dy = goal_offsets(x, y, y <= MIDDLE_WALL_Y, self.true_goals)
        terminal = dx * dx + dy * dy + GOAL_EPS <= GOAL_RADIUS_SQ  # in_goal, from the same offsets
        dx, dy = xp.abs(dx), xp.abs(dy)
        a, b = xp.maximum(dx, dy), xp.minimum(dx, dy)
        r = math.sqrt(GOAL_RADIUS_SQ - GOAL_EPS)
        # h >= b: the square's nearest point differs from the centre in one axis only: h = a - r;
        # h < b: it is the square's corner: (a - h)^2 + (b - h)^2 = r^2.
        corner = ((a + b) - xp.sqrt((2 * r**2 - (a - b) ** 2).clip(min=0))) / 2
        h = xp.where(a - r >= b, a - r, corner)
        n = xp.ceil(h / STEP - 1e-6).clip(min=1)
        value = goal_return(n, self.step_reward, self.goal_reward, self.discount)
        return as_tensor(xp.where(terminal, xp.zeros_like(value), value))


def draw_world(ax, problem) -> None:
    """Arena, middle wall, short walls, the task's true goals (green) and false goals (red), in metres."""
    import matplotlib.patches as patches

    task = problem.task
    ax.add_patch(patches.Rectangle((0, 0), ARENA_WIDTH, ARENA_HEIGHT, fill=False, lw=2, color="k"))
    ax.plot([0, ARENA_WIDTH], [MIDDLE_WALL_Y] * 2, color="k", lw=2)
    for x, lo, hi in SHORT_WALLS:
        ax.plot([x, x], [lo, hi], color="k", lw=3)
    radius = GOAL_RADIUS_SQ**0.5
    goals = [*((g, "tab:green", "true goal") for g in task.true_goals), *((g, "tab:red", "false goal") for g in task.false_goals)]
    for i, ((gx, gy), colour, label) in enumerate(goals):
        first_of_its_kind = i in (0, len(task.true_goals))
        ax.add_patch(patches.Circle((gx, gy), radius, color=colour, alpha=0.35, label=label if first_of_its_kind else None))
    ax.set_xlim(-0.05, ARENA_WIDTH + 0.05)
    ax.set_ylim(-0.05, ARENA_HEIGHT + 0.05)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("y (m)", fontsize=7)
    ax.tick_params(labelsize=6)


def belief_caption(problem, particles: torch.Tensor, weights: torch.Tensor) -> str:
    """The belief's probability of the upper floor: ``[N, 2], [N] -> str``."""
    return f"P(upper floor) = {float((weights * (particles[:, 1] > MIDDLE_WALL_Y)).sum()):.2f}"


def held_moves(world: WorldModel) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """The moves a wall holds, for ``voila assess``'s leak check: ``{"short walls": (states [M, 2],
    actions [M]), "middle wall": ...}``. A 1 cm grid of the short walls' bands (x in [0.30, 1.30])
    and of the middle wall's 5 cm either side, each with every action whose move crosses that
    wall on the same floor (short walls) or to the other floor (middle wall) and that ``world``
    holds in place; moves out of the arena are left out (the border holds them)."""
    xs = torch.arange(0.30, 1.305, 0.01, dtype=torch.float64)
    bands = torch.cat([torch.arange(lo + 0.005, hi, 0.01, dtype=torch.float64) for _, lo, hi in SHORT_WALLS])
    near_middle = torch.arange(MIDDLE_WALL_Y - 0.045, MIDDLE_WALL_Y + 0.05, 0.01, dtype=torch.float64)
    out = {}
    for name, grid in (("short walls", torch.cartesian_prod(xs, bands)),
                       ("middle wall", torch.cartesian_prod(torch.arange(0.05, 1.955, 0.01, dtype=torch.float64),
                                                            near_middle))):
        states = grid.repeat_interleave(NUM_ACTIONS, 0)
        actions = torch.arange(NUM_ACTIONS).repeat(grid.shape[0])
        x, y = columns(states)
        nx, ny = attempted_moves(x, y, actions)
        inside = (nx > 0) & (nx < ARENA_WIDTH) & (ny > 0) & (ny < ARENA_HEIGHT)
        same_floor = (ny < MIDDLE_WALL_Y) == (y < MIDDLE_WALL_Y)
        if name == "short walls":
            crosses = torch.zeros_like(inside)
            for wx, _ in WALLS_BY_X:
                crosses |= (x - wx) * (nx - wx) < 0
            crosses &= same_floor
        else:
            crosses = ~same_floor
        held = (world.sample_next_states(states, actions) == states).all(dim=1) & (actions != STAY)
        keep = held & crosses & inside
        out[name] = (states[keep], actions[keep])
    return out


def observation_twin(states: torch.Tensor) -> torch.Tensor:
    """The same place on the other floor, (x, y +- 0.5): ``[B, 2] -> [B, 2]``. Outside the short
    walls' bands it has the same readings, so no observation tells the two apart."""
    x, y = columns(states)
    other = torch.where(y < MIDDLE_WALL_Y, y + MIDDLE_WALL_Y, y - MIDDLE_WALL_Y)
    return torch.stack([x, other], dim=1)


# VTS (the reference's training-state samplers and rollout heuristic, `voila baseline vts`)
VTS_WALL_BANDS = ((0.0, 0.1), (0.4, 0.5), (0.5, 0.6), (0.9, 1.0))  # y bands where a short wall is in view
VTS_GENERATOR_WALL_STEP = 70_000  # G's batches come from wall bands too from this step of its phase on


def vts_training_states(network: str, step: int, n: int, generator: torch.Generator) -> torch.Tensor:
    """The reference's training states (its ``make_batch_multiple_walls`` / ``make_batch_wall``):
    ``-> [n, 2]`` float64, x ~ U[0, 2] throughout.

    ``"discriminator"`` (Z and P), n i.i.d. states: y ~ U[0, 1] half the time, otherwise uniform in
    one of the four wall bands (each 1/8). ``"generator"`` (G), one state repeated n times (G's
    batch is n noisy readings of it): before ``VTS_GENERATOR_WALL_STEP`` y is uniform off the
    bands, on (0.1, 0.4) or (0.6, 0.9); from then on one of eight cases, each 1/8: a band (four),
    off the bands (three), y ~ U[0, 1] (one).
    """
    device = generator.device
    if network == "discriminator":
        u = torch.rand(n, 3, generator=generator, dtype=torch.float64, device=device)
        case = (8 * u[:, 2]).long()  # 0..3: a band, 4..7: anywhere
        lows = torch.tensor([lo for lo, _ in VTS_WALL_BANDS], dtype=torch.float64, device=device)
        y = torch.where(case < 4, lows[case.clamp(max=3)] + 0.1 * u[:, 1], u[:, 1])
        return torch.stack([ARENA_WIDTH * u[:, 0], y], dim=1)
    if network == "generator":
        u = torch.rand(4, generator=generator, dtype=torch.float64, device=device).tolist()
        case = int(8 * u[2]) if step >= VTS_GENERATOR_WALL_STEP else 4
        if case < 4:
            y = VTS_WALL_BANDS[case][0] + 0.1 * u[1]
        elif case < 7:
            y = 0.1 + 0.3 * u[1] + MIDDLE_WALL_Y * (u[3] < 0.5)
        else:
            y = u[1]
        return torch.tensor([[ARENA_WIDTH * u[0], y]], dtype=torch.float64, device=device).expand(n, 2).clone()
    raise ValueError(f"unknown VTS network {network!r}; networks: discriminator, generator")


def vts_rollout_value(task: FloorPositioningTask, state: torch.Tensor, particles: torch.Tensor,
                      weights: torch.Tensor) -> float:
    """The reference's rollout heuristic of a belief: ``[2], [N, 2], [N] -> float``.

    From the particle ``state`` (drawn by weight): k = floor(distance to its floor's true goal /
    0.05) steps of ``step_reward``, then ``goal_reward`` signed by the belief's agreement on the
    floor: sum_i w_i (+1 if particle i is on ``state``'s floor, else -1).
    """
    x, y = float(state[0]), float(state[1])
    lower = y <= MIDDLE_WALL_Y
    goal_x, goal_y = task.true_goals[0 if lower else 1]
    k = math.floor(math.hypot(x - goal_x, y - goal_y) / STEP)
    gamma_k = task.discount**k
    same_floor = (particles[:, 1] <= MIDDLE_WALL_Y) == lower
    agreement = float((weights * (2 * same_floor.to(weights.dtype) - 1)).sum())
    return task.step_reward * (1 - gamma_k) / (1 - task.discount) + gamma_k * task.goal_reward * agreement


def _spec():
    from voila.problems import ProblemSpec

    return ProblemSpec(
        name="floor-positioning",
        env_id="voila/FloorPositioning-v0",
        make_world=FloorPositioningWorld,
        make_task=FloorPositioningTask,
        state_kinds=("continuous", "continuous"),
        null_action=STAY,
        action_names=("SW", "S", "SE", "W", "STAY", "E", "NW", "N", "NE"),
        observation_names=("left", "down", "right", "up"),
        task_variants={"swapped goals": {"true_goals": ((0.0, 0.25), (2.0, 0.75)),
                                         "false_goals": ((2.0, 0.25), (0.0, 0.75))}},
        collect_envs=50,  # 50 random walks of 1,000 steps: long ones reach the arena's edges
        collect_episode_length=1000,
        assess_radii=(0.01, 0.025, 0.05),  # a fifth of a step, half a step, one step
        # f_T's walls (README, "Learned models"): smoother transition features (axes, 0.25 to 0.5
        # cycles per unit); a student trained 2x as long at 2x the rate, half its targets at states
        # ~1 cm from the data's rows, so that it follows its teacher between them
        train_override={"fast": {"fourier_scale": 0.5, "transition_distilled": {"steps": 32000, "lr": 2e-3},
                                 "transition_distill_jitter": 0.03}},
        held_moves=held_moves,
        observation_twin=observation_twin,
        rsac_options={"reward_embedding": 0},  # the authors' configs/pomdp/vts_floor/rnn.yaml
        vts_training_states=vts_training_states,
        vts_rollout_value=vts_rollout_value,
        vts_state_bounds=((0.0, 0.0), (ARENA_WIDTH, ARENA_HEIGHT)),  # the reference clamps its proposals into the arena
        paper_columns={"default": {  # the paper's table 1 (100 test runs)
            "paper VOiLA": {"success_rate": 1.00, "return": "57.7 +- 2.2", "transitions": "50K",
                            "collection_time_s": 1.9, "training_time_s": 2207, "planning_time_s": 1.0},
            "paper recurrent SAC": {"success_rate": 1.00, "return": "63.8 +- 1.0", "transitions": "2.6M",
                                    "collection_time_s": 84.2, "training_time_s": 2348, "planning_time_s": 0.01},
            "paper VTS": {"success_rate": 0.91, "return": "34.9 +- 13.7", "transitions": "32M",
                          "collection_time_s": 494.1, "training_time_s": 3724, "planning_time_s": 1.0},
        }},
        draw_world=draw_world,
        belief_caption=belief_caption,
        optimum="voila.experiments.optimum:optimum_report",
        planning_reference="voila.envs.floor_positioning_pomdp_py:pomdp_py_model",
    )


SPEC = _spec()
