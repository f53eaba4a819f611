"""TargetFinding (the paper's Go2 target search), exactly as ``shared/specs/target_finding.md``.

A disc robot (radius 0.25 m) in a 4.9 x 3.6 m room with a pillar, a bench and two cardboard
boxes at uncertain positions looks for an asset hidden behind one of the boxes, with a
front-facing lidar of 36 bins. State (12-D, the spec's order)::

    0 x, 1 y, 2 cos(theta), 3 sin(theta), 4 v, 5 omega,          (continuous)
    6 asset x, 7 asset y                                           (static: one of two places)
    8 box 1 x, 9 box 1 y, 10 box 2 x, 11 box 2 y                   (parameter: constants the lidar refines)

Heading: theta = atan2(sin, cos), so (cos, sin) need not be a unit vector (a filter's jitter);
next states carry cos(theta'), sin(theta') exactly.

Actions (v m/s, omega rad/s), each held 2 s in 20 sub-steps of 0.1 s: the velocities track
the action's target first-order, v <- v_t + (v - v_t) exp(-0.1 / 0.3) (omega likewise), then
x += v cos(theta) 0.1, y += v sin(theta) 0.1, theta += omega 0.1 (semi-implicit Euler). Target
per action: with probability 0.9 v_t = v_a (1 + N(0, 0.08^2)), omega_t = omega_a + N(0, 0.08^2);
otherwise a slip, v_t = v_a U(0.5, 0.9), omega_t = omega_a + N(0, 0.2^2).

Termination from s' alone (so R(s, a, s') and the end test need no hidden flag): after every
sub-step the pose is tested, first for reaching the asset (centre within 0.45 m of the asset's
centre), then for a collision (the disc overlaps a wall, the pillar, the bench or a box: the
asset is no obstacle); the first sub-step that does either ends the motion and the robot stays
at that pose. So s' is terminal iff its pose reaches the asset (+100, a success) or else overlaps
an obstacle (-500); other steps cost -1. Poses that do neither never overlap an obstacle, so the
test on s' is exact. A terminal input state does not move (absorbing).

The "reality" world (``world_variants["reality"]``; never used for training, never the agent's
model) changes only: velocity gain 0.85 on both targets (after the tracking error); 0.2 s
latency (the first 2 sub-steps track the previous command, taken to be the velocity (v, omega)
at the start of the action: velocities stay put, the pose moves with them; after a 2 s action
with a 0.3 s time constant they are within 0.13% of the command they tracked); lidar noise 0.04
m and dropout 0.05; box sizes U[0.4, 0.6] per side per episode. The sizes are held exactly as 4
hidden state dimensions: the reality world's states are 16-D, the 12 above then box 1 x size,
box 1 y size, box 2 x size, box 2 y size (drawn by ``sample_start(..., hidden_box_sizes=True)``,
its splits' start option). The task reads the first 12 and, on a 16-D state, its box sizes for
the collision test (12-D states have the nominal 0.45 x 0.6 m boxes).

All computations run in the dtype and on the device of the input states; observations are
float32.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch

from voila.ops import select
from voila.pomdp import Task, WorldModel, check_actions, check_observations, check_states, default_device, goal_return

# Room and obstacles (metres). Rectangles are axis-aligned: (centre x, centre y, half width, half height).
ROOM_X = (-2.45, 2.45)
ROOM_Y = (-1.8, 1.8)
PILLAR = (0.2, 0.9, 0.15, 0.15)  # 0.3 x 0.3 centred at (0.2, 0.9)
BENCH = (0.5, -1.65, 0.5, 0.15)  # x in [0.0, 1.0], y in [-1.8, -1.5]
BOX_SIZE = (0.45, 0.6)  # x, y
BOX_CENTRES = ((-0.7, 0.85), (-0.85, -1.05))  # nominal centres of box 1, box 2
BOX_SHIFT = (0.5, 0.25)  # uniform displacement up to +- this in x (longitudinal), y (lateral)
ASSET_SIZE = (0.3, 0.2)  # x, y; seen by the lidar, not an obstacle
ASSET_LOCATIONS = ((-1.65, 0.92), (-1.80, -1.15))  # behind box 1, behind box 2

# Robot and actions
ROBOT_RADIUS = 0.25
REACH_RADIUS = 0.45  # the asset is reached when the robot's centre is within this of the asset's
ACTIONS = ((0.25, 0.0), (0.12, 0.0), (0.0, 0.4), (0.0, -0.4), (0.2, 0.3), (0.2, -0.3))  # (v, omega)
ACTION_NAMES = ("forward", "slow forward", "turn left", "turn right", "arc left", "arc right")
NUM_ACTIONS = 6
ACTION_TIME = 2.0  # s each action is held
SUB_STEP = 0.1  # s
NUM_SUB_STEPS = 20
TIME_CONSTANT = 0.3  # s, first-order velocity tracking
TRACK_PROB = 0.9  # share of actions tracked without a slip
V_SCALE_SD = 0.08  # v scaled by 1 + N(0, 0.08^2)
OMEGA_SD = 0.08  # omega offset by N(0, 0.08^2)
SLIP_V_SCALE = (0.5, 0.9)  # a slip scales v by U(0.5, 0.9)
SLIP_OMEGA_SD = 0.2  # and offsets omega by N(0, 0.2^2)

# Task
GOAL_REWARD = 100.0
COLLISION_REWARD = -500.0
STEP_REWARD = -1.0
DISCOUNT = 0.99
MAX_STEPS = 60

# Lidar
NUM_BINS = 36
RAYS_PER_BIN = 3
FIELD_OF_VIEW = (-90.0, 90.0)  # degrees around theta; bin 0 is the rightmost (-90 to -85 degrees)
RANGE_SD = 0.02  # m
DROPOUT = 0.02  # a bin reads max range with this probability
MAX_RANGE = 2.0  # m; readings are range / MAX_RANGE clipped to [0, 1]

# Initial belief b_0
START_X = (0.7, 2.2)
START_Y = (-0.5, 0.5)
START_HEADING = math.pi  # theta = pi + U(-pi/8, pi/8)
START_HEADING_SPREAD = math.pi / 8

# The reality variant (never used for training)
REALITY = {"gain": 0.85, "latency_s": 0.2, "range_sd": 0.04, "dropout": 0.05, "hidden_box_sizes": True}
REALITY_BOX_SIDE = (0.4, 0.6)  # every side of either box ~ U[0.4, 0.6] per episode

STATE_DIM = 12
REALITY_STATE_DIM = 16  # STATE_DIM + box 1 x size, box 1 y size, box 2 x size, box 2 y size
HEURISTIC_STEP = ACTIONS[0][0] * (1 + 3 * V_SCALE_SD) * ACTION_TIME  # m per action, see heuristic_value
_TINY = 1e-30  # a ray direction component of exactly 0 is taken as this (no 0 * inf in the slab test)
_MISS = 1e3  # added to a missed rectangle's range: beyond any range in the room (its diagonal is 6.1 m)


@functools.lru_cache(maxsize=64)
def action_table(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(v, omega) of every action: ``[6, 2]``. Cached per (dtype, device): callers must not write to it."""
    return torch.tensor(ACTIONS, dtype=dtype, device=device)


@functools.lru_cache(maxsize=64)
def ray_angles(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The 108 rays' angles relative to theta (radians), 3 per bin at the centres of the bin's
    thirds, bin by bin from -90 degrees: ``[108]``. Cached: callers must not write to it."""
    lo, hi = FIELD_OF_VIEW
    width = (hi - lo) / (NUM_BINS * RAYS_PER_BIN)
    degrees = lo + width * (torch.arange(NUM_BINS * RAYS_PER_BIN, dtype=torch.float64) + 0.5)
    return torch.deg2rad(degrees).to(dtype=dtype, device=device)


def box_half_sizes(states: torch.Tensor) -> tuple:
    """Half sides (box 1 x, box 1 y, box 2 x, box 2 y) of the boxes of ``states``: the nominal
    floats for 12-D states, ``[B]`` columns of the hidden sizes for the reality world's 16-D ones."""
    if states.shape[1] == REALITY_STATE_DIM:
        return tuple(states[:, j] / 2 for j in range(STATE_DIM, REALITY_STATE_DIM))
    return BOX_SIZE[0] / 2, BOX_SIZE[1] / 2, BOX_SIZE[0] / 2, BOX_SIZE[1] / 2


def obstacles(states: torch.Tensor) -> tuple:
    """The rectangles the robot collides with: pillar, bench, box 1, box 2, each (centre x,
    centre y, half width, half height) as floats or ``[B]`` columns of ``states [B, 12 or 16]``."""
    h1x, h1y, h2x, h2y = box_half_sizes(states)
    return PILLAR, BENCH, (states[:, 8], states[:, 9], h1x, h1y), (states[:, 10], states[:, 11], h2x, h2y)


def asset_rectangle(states: torch.Tensor) -> tuple:
    """The asset as a rectangle (centre x, centre y, half width, half height), centres ``[B]``."""
    return states[:, 6], states[:, 7], ASSET_SIZE[0] / 2, ASSET_SIZE[1] / 2


def reaches_asset(x: torch.Tensor, y: torch.Tensor, states: torch.Tensor) -> torch.Tensor:
    """Whether a robot at (x, y) ``[B]`` is within REACH_RADIUS of the asset of ``states``: ``-> [B]`` bool."""
    dx, dy = x - states[:, 6], y - states[:, 7]
    return dx * dx + dy * dy <= REACH_RADIUS**2


def overlaps_obstacle(x: torch.Tensor, y: torch.Tensor, states: torch.Tensor, margin: float = 0.0) -> torch.Tensor:
    """Whether the robot's disc at (x, y) ``[B]``, its radius grown by ``margin`` (m), overlaps a
    wall, the pillar, the bench or a box of ``states`` (strictly: touching is no collision): ``-> [B]`` bool."""
    r = ROBOT_RADIUS + margin
    hit = (x < ROOM_X[0] + r) | (x > ROOM_X[1] - r) | (y < ROOM_Y[0] + r) | (y > ROOM_Y[1] - r)
    for cx, cy, hx, hy in obstacles(states):
        dx = ((x - cx).abs() - hx).clamp(min=0)
        dy = ((y - cy).abs() - hy).clamp(min=0)
        hit |= dx * dx + dy * dy < r * r
    return hit


def tracking_noise(n: int, generator: torch.Generator | None, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The raw draws of one action's tracking error: ``[n, 4]`` columns (u_slip ~ U(0, 1), z_v ~
    N(0, 1), u_v ~ U(0, 1), z_omega ~ N(0, 1)); :func:`transition` maps them to the spec's."""
    u = torch.rand(n, 2, generator=generator, dtype=dtype, device=device)
    z = torch.randn(n, 2, generator=generator, dtype=dtype, device=device)
    return torch.stack([u[:, 0], z[:, 0], u[:, 1], z[:, 1]], dim=1)


def transition(
    states: torch.Tensor, actions: torch.Tensor, noise: torch.Tensor, gain: float = 1.0, latency_steps: int = 0
) -> torch.Tensor:
    """s' of ``states [B, 12 or 16]`` under ``actions [B]`` with the draws ``noise [B, 4]`` of
    :func:`tracking_noise` (see the module docstring): ``-> [B, 12 or 16]``.

    Slip iff u_slip >= 0.9; v_t = gain v_a (1 + 0.08 z_v), omega_t = gain (omega_a + 0.08 z_omega)
    (a slip: gain v_a (0.5 + 0.4 u_v) and gain (omega_a + 0.2 z_omega)). The first
    ``latency_steps`` sub-steps track the velocities the action starts with. Columns 6 onwards
    are copied.
    """
    x, y, c, s, v, w = (states[:, j] for j in range(6))
    theta = torch.atan2(s, c)
    command = action_table(states.dtype, states.device).index_select(0, actions)
    slip = noise[:, 0] >= TRACK_PROB
    lo, hi = SLIP_V_SCALE
    v_scale = select(slip, lo + (hi - lo) * noise[:, 2], 1 + V_SCALE_SD * noise[:, 1])
    omega_offset = select(slip, SLIP_OMEGA_SD * noise[:, 3], OMEGA_SD * noise[:, 3])
    v_target, w_target = gain * command[:, 0] * v_scale, gain * (command[:, 1] + omega_offset)
    v_held, w_held = v, w
    decay = math.exp(-SUB_STEP / TIME_CONSTANT)
    moving = ~(reaches_asset(x, y, states) | overlaps_obstacle(x, y, states))
    for k in range(NUM_SUB_STEPS):
        vt, wt = (v_held, w_held) if k < latency_steps else (v_target, w_target)
        nv, nw = vt + (v - vt) * decay, wt + (w - wt) * decay
        nx, ny = x + nv * torch.cos(theta) * SUB_STEP, y + nv * torch.sin(theta) * SUB_STEP
        ntheta = theta + nw * SUB_STEP
        x, y, theta = select(moving, nx, x), select(moving, ny, y), select(moving, ntheta, theta)
        v, w = select(moving, nv, v), select(moving, nw, w)
        moving = moving & ~(reaches_asset(x, y, states) | overlaps_obstacle(x, y, states))
    pose = torch.stack([x, y, torch.cos(theta), torch.sin(theta), v, w], dim=1)
    return torch.cat([pose, states[:, 6:]], dim=1)


def _slab(ox, oy, inv_x, inv_y, abs_x, abs_y, rectangle):
    """Range along each ray to an axis-aligned rectangle (slab test; 0 from inside, at least
    _MISS on a miss): origins ``[B, 1]``, inverse directions and their magnitudes ``[B, R]`` -> ``[B, R]``.

    Along axis x the ray is inside the rectangle's slab for ray parameters mx -+ ex, mx the
    parameter of the centre's x and ex = half width / |direction x|; likewise in y.
    """
    cx, cy, hx, hy = (t[:, None] if isinstance(t, torch.Tensor) else t for t in rectangle)
    mx, my = (cx - ox) * inv_x, (cy - oy) * inv_y
    ex, ey = hx * abs_x, hy * abs_y
    near = torch.maximum(mx - ex, my - ey)
    far = torch.minimum(mx + ex, my + ey)
    miss = (near > far) | (far < 0)
    return near.clamp_(min=0).add_(miss.to(near.dtype), alpha=_MISS)  # arithmetic: torch.where is slow on CPU


def lidar_ranges(states: torch.Tensor) -> torch.Tensor:
    """Noise-free ranges (metres, not clipped) of the 36 bins: the minimum over each bin's 3 rays
    from the robot's centre to the walls, pillar, bench, boxes and asset: ``[B, 12 or 16] -> [B, 36]``."""
    ox, oy = states[:, 0:1], states[:, 1:2]
    angles = torch.atan2(states[:, 3], states[:, 2])[:, None] + ray_angles(states.dtype, states.device)
    dx, dy = torch.cos(angles), torch.sin(angles)
    inv_x, inv_y = 1 / dx.masked_fill_(dx == 0, _TINY), 1 / dy.masked_fill_(dy == 0, _TINY)
    abs_x, abs_y = inv_x.abs(), inv_y.abs()
    # inside the room, the exit through an axis's walls is the larger of their two ray parameters
    exit_x = torch.maximum((ROOM_X[0] - ox) * inv_x, (ROOM_X[1] - ox) * inv_x)
    exit_y = torch.maximum((ROOM_Y[0] - oy) * inv_y, (ROOM_Y[1] - oy) * inv_y)
    ranges = torch.minimum(exit_x, exit_y).clamp_(min=0)
    for rectangle in (*obstacles(states), asset_rectangle(states)):
        torch.minimum(ranges, _slab(ox, oy, inv_x, inv_y, abs_x, abs_y, rectangle), out=ranges)
    return ranges.view(states.shape[0], NUM_BINS, RAYS_PER_BIN).amin(dim=2)


class TargetFindingWorld(WorldModel):
    """The true world model of TargetFinding (the training simulator with the defaults; the
    reality variant with :data:`REALITY`'s options).

    ``gain`` multiplies both velocity targets; ``latency_s`` (a multiple of 0.1 s in [0, 2]) is
    how long each action keeps the previous command; ``range_sd`` (m) and ``dropout`` are the
    lidar's; ``hidden_box_sizes`` makes states 16-D with the boxes' sides in columns 12-15.
    """

    obs_shape = (NUM_BINS,)
    num_actions = NUM_ACTIONS

    def __init__(self, gain: float = 1.0, latency_s: float = 0.0, range_sd: float = RANGE_SD,
                 dropout: float = DROPOUT, hidden_box_sizes: bool = False):
        latency_steps = round(latency_s / SUB_STEP)
        if not 0 <= latency_steps <= NUM_SUB_STEPS or not math.isclose(latency_steps * SUB_STEP, latency_s,
                                                                          abs_tol=1e-9):
            raise ValueError(f"latency_s must be a multiple of the {SUB_STEP} s sub-step in [0, {ACTION_TIME}], "
                             f"got {latency_s}")
        if not range_sd > 0:
            raise ValueError(f"range_sd must be positive (metres), got {range_sd}")
        if not 0 < dropout < 1:
            raise ValueError(f"dropout must lie in (0, 1) (the likelihood needs both outcomes), got {dropout}")
        self.gain, self.latency_s, self.latency_steps = float(gain), float(latency_s), latency_steps
        self.range_sd, self.dropout, self.hidden_box_sizes = float(range_sd), float(dropout), bool(hidden_box_sizes)
        self.state_dim = REALITY_STATE_DIM if hidden_box_sizes else STATE_DIM

    def _check_states(self, states: torch.Tensor, name: str) -> None:
        if self.hidden_box_sizes and isinstance(states, torch.Tensor) and states.ndim == 2 \
                and states.shape[1] == STATE_DIM:
            raise ValueError(f"{name} must have shape [B, {REALITY_STATE_DIM}] in this world: the 12 task "
                             f"dimensions, then the 4 box sides; draw them with sample_start(..., "
                             f"hidden_box_sizes=True)")
        check_states(states, self.state_dim, name)

    def sample_next_states(
        self, states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """s' ~ T(s, a, .): :func:`transition` with fresh draws: ``[B, S], [B] -> [B, S]``."""
        self._check_states(states, "states")
        check_actions(actions, NUM_ACTIONS, states.shape[0])
        noise = tracking_noise(states.shape[0], generator, states.dtype, states.device)
        return transition(states, actions, noise, self.gain, self.latency_steps)

    def observation_means(self, next_states: torch.Tensor) -> torch.Tensor:
        """Noise-free readings range / 2 m of s' (not clipped): ``[B, S] -> [B, 36]``."""
        self._check_states(next_states, "next_states")
        return lidar_ranges(next_states) / MAX_RANGE

    def sample_observations(
        self, next_states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """o = clip((range + N(0, range_sd^2)) / 2, 0, 1) per bin, 1 where it drops out:
        ``[B, S], [B] -> [B, 36]`` float32."""
        self._check_states(next_states, "next_states")
        check_actions(actions, NUM_ACTIONS, next_states.shape[0])
        ranges = lidar_ranges(next_states)
        z = torch.randn(ranges.shape, generator=generator, dtype=ranges.dtype, device=ranges.device)
        dropped = torch.rand(ranges.shape, generator=generator, dtype=ranges.dtype, device=ranges.device) < self.dropout
        readings = ((ranges + self.range_sd * z) / MAX_RANGE).clamp(0, 1)
        return readings.masked_fill(dropped, 1.0).to(torch.float32)

    def log_likelihood(
        self, next_states: torch.Tensor, actions: torch.Tensor, observations: torch.Tensor
    ) -> torch.Tensor:
        """Exact log Z(s', a, o) (:func:`lidar_log_likelihood` summed over the bins):
        ``[B, S], [B], [B, 36] -> [B]``, in the wider of the two inputs' dtypes."""
        self._check_states(next_states, "next_states")
        check_actions(actions, NUM_ACTIONS, next_states.shape[0])
        check_observations(observations, self.obs_shape, next_states.shape[0])
        dtype = torch.promote_types(next_states.dtype, observations.dtype)
        means = (lidar_ranges(next_states) / MAX_RANGE).to(dtype)
        return lidar_log_likelihood(means, observations.to(dtype), self.range_sd, self.dropout).sum(dim=1)


def lidar_log_likelihood(
    means: torch.Tensor, observations: torch.Tensor, range_sd: float, dropout: float
) -> torch.Tensor:
    """Per-bin log-likelihood of readings ``observations`` given noise-free readings ``means``
    (range / 2 m, not clipped): ``[B, 36], [B, 36] -> [B, 36]``.

    With m the mean, s = range_sd / 2 and p the dropout: a reading o in (0, 1) has density
    (1 - p) N(o; m, s^2); o = 1 (the point mass of the clip and the dropout) has probability
    p + (1 - p) P(m + s z >= 1); o = 0 has (1 - p) P(m + s z <= 0) (log_ndtr: finite however
    far m is); o outside [0, 1] never occurs (-inf). The density is with respect to Lebesgue
    measure plus atoms at 0 and 1, so it integrates to 1 over [0, 1].
    """
    m, o = means, observations
    s, p = range_sd / MAX_RANGE, dropout
    z = (o - m) / s
    inside = math.log1p(-p) - 0.5 * z * z - math.log(s * math.sqrt(2 * math.pi))
    top = torch.logaddexp(torch.full_like(m, math.log(p)), math.log1p(-p) + torch.special.log_ndtr((m - 1) / s))
    bottom = math.log1p(-p) + torch.special.log_ndtr(-m / s)
    per_bin = select(o >= 1, top, select(o <= 0, bottom, inside))
    return per_bin.masked_fill((o > 1) | (o < 0), -math.inf)


def _check_task_states(states: torch.Tensor, name: str) -> None:
    """A task state is 12-D, or 16-D (the reality world's, with its hidden box sizes)."""
    wide = isinstance(states, torch.Tensor) and states.ndim == 2 and states.shape[1] == REALITY_STATE_DIM
    check_states(states, REALITY_STATE_DIM if wide else STATE_DIM, name)


@dataclass(frozen=True)
class TargetFindingTask(Task):
    """Find and reach the asset without a collision; reward and termination from s' (module docstring).

    Accepts 12-D states and the reality world's 16-D ones (its box sizes enter the collision test).
    """

    goal_reward: float = GOAL_REWARD  # on reaching the asset (terminal, a success)
    collision_reward: float = COLLISION_REWARD  # on a collision (terminal)
    collision_margin: float = 0.0  # m added to the robot's radius in the collision test of s' (a planner's own view: --planning-task-option; README)
    step_reward: float = STEP_REWARD  # on every non-terminal step
    discount: float = DISCOUNT  # gamma
    max_steps: int = MAX_STEPS  # episode length limit
    num_actions: int = NUM_ACTIONS

    def __post_init__(self):
        if not 0 <= self.collision_margin < ROBOT_RADIUS:
            raise ValueError(f"collision_margin must be in [0, {ROBOT_RADIUS}) m, got {self.collision_margin}")

    def sample_initial_states(
        self, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """b_0 (:func:`sample_start` with both asset locations): ``-> [n, 12]``."""
        return sample_start(self, n, generator, device)

    def outcome(self, next_states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(reached the asset, collided and not reached) of s': ``[B, S] -> [B], [B]`` bool."""
        _check_task_states(next_states, "next_states")
        x, y = next_states[:, 0], next_states[:, 1]
        reached = reaches_asset(x, y, next_states)
        return reached, ~reached & overlaps_obstacle(x, y, next_states, self.collision_margin)

    def is_terminal(self, next_states: torch.Tensor) -> torch.Tensor:
        """Reached the asset or collided: ``[B, S] -> [B]`` bool."""
        reached, collided = self.outcome(next_states)
        return reached | collided

    def is_success(self, next_states: torch.Tensor) -> torch.Tensor:
        """Reached the asset: ``[B, S] -> [B]`` bool."""
        return self.outcome(next_states)[0]

    def reward_and_terminal(
        self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """R(s, a, s') and :meth:`is_terminal` of s' from one :meth:`outcome`: ``[B, S], [B], [B, S]
        -> [B], [B] bool``."""
        _check_task_states(states, "states")
        check_actions(actions, NUM_ACTIONS, states.shape[0])
        reached, collided = self.outcome(next_states)
        ongoing = torch.full_like(next_states[:, 0], self.step_reward)
        goal, collision = torch.full_like(ongoing, self.goal_reward), torch.full_like(ongoing, self.collision_reward)
        ended = reached | collided
        return select(ended, select(reached, goal, collision), ongoing), ended

    def reward(self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        """R(s, a, s') = +100 on reaching the asset, -500 on a collision, else -1: ``[B, S], [B], [B, S] -> [B]``."""
        return self.reward_and_terminal(states, actions, next_states)[0]

    def heuristic_value(self, states: torch.Tensor) -> torch.Tensor:
        """An optimistic value of a known state, obstacles and turns ignored: ``[B, S] -> [B]``.

        n = the distance the centre must cover to come within 0.45 m of the asset, in actions of
        HEURISTIC_STEP = 0.62 m (the fastest command, 0.25 m/s for 2 s, with its speed error three
        standard deviations high; only that tail moves farther), at least 1; value = n - 1 step
        rewards, then the goal reward, discounted. n is not rounded up to whole actions (that
        bounds the value too, a little more loosely): every move towards the asset is worth
        something, where whole actions leave plateaus 0.62 m wide on which turning in place scores
        as well as driving. Terminal states are worth 0.
        """
        reached, collided = self.outcome(states)
        distance = torch.hypot(states[:, 0] - states[:, 6], states[:, 1] - states[:, 7])
        n = ((distance - REACH_RADIUS) / HEURISTIC_STEP).clamp(min=1)
        value = goal_return(n, self.step_reward, self.goal_reward, self.discount)
        return select(reached | collided, torch.zeros_like(value), value)


def sample_start(task, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None,
                 asset: int | None = None, hidden_box_sizes: bool = False) -> torch.Tensor:
    """True start states: b_0 with the asset behind box ``asset`` (1 or 2; None: either with
    probability 1/2); ``hidden_box_sizes`` appends the reality world's 4 box sides ~ U[0.4, 0.6]:
    ``-> [n, 12]`` (``[n, 16]``).

    b_0: x ~ U[0.7, 2.2], y ~ U[-0.5, 0.5], theta = pi + U(-pi/8, pi/8), v = omega = 0, each box
    centre its nominal one plus U(-0.5, 0.5) in x and U(-0.25, 0.25) in y.
    """
    if asset not in (None, 1, 2):
        raise ValueError(f"asset must be 1 (behind box 1), 2 (behind box 2) or None (either), got {asset!r}")
    device = default_device(generator, device)
    u = torch.rand(n, 8 + 4 * hidden_box_sizes, generator=generator, device=device)
    x = START_X[0] + (START_X[1] - START_X[0]) * u[:, 0]
    y = START_Y[0] + (START_Y[1] - START_Y[0]) * u[:, 1]
    theta = START_HEADING + START_HEADING_SPREAD * (2 * u[:, 2] - 1)
    behind_box_1 = u[:, 3] < 0.5 if asset is None else torch.full((n,), asset == 1, device=device)
    (a1x, a1y), (a2x, a2y) = ASSET_LOCATIONS
    asset_x = torch.where(behind_box_1, a1x, a2x)
    asset_y = torch.where(behind_box_1, a1y, a2y)
    boxes = [centre + shift * (2 * u[:, 4 + 2 * i + j] - 1)
             for i, box in enumerate(BOX_CENTRES) for j, (centre, shift) in enumerate(zip(box, BOX_SHIFT))]
    zero = torch.zeros_like(x)
    columns = [x, y, torch.cos(theta), torch.sin(theta), zero, zero, asset_x, asset_y, *boxes]
    if hidden_box_sizes:
        lo, hi = REALITY_BOX_SIDE
        columns += [lo + (hi - lo) * u[:, 8 + j] for j in range(4)]
    return torch.stack(columns, dim=1)


def draw_world(ax, problem) -> None:
    """Room, pillar, bench (grey), the boxes at their nominal centres (brown) with the area their
    displaced footprints may cover (dashed), the two asset locations (orange) with their reach
    circles, in metres."""
    import matplotlib.patches as patches

    (x0, x1), (y0, y1) = ROOM_X, ROOM_Y
    ax.add_patch(patches.Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=2, color="k"))
    for cx, cy, hx, hy in (PILLAR, BENCH):
        ax.add_patch(patches.Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color="0.5"))
    hx, hy = BOX_SIZE[0] / 2, BOX_SIZE[1] / 2
    sx, sy = BOX_SHIFT
    for cx, cy in BOX_CENTRES:
        ax.add_patch(patches.Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color="tab:brown", alpha=0.5))
        ax.add_patch(patches.Rectangle((cx - hx - sx, cy - hy - sy), 2 * (hx + sx), 2 * (hy + sy), fill=False,
                                       ls="--", lw=0.8, color="tab:brown"))
    for cx, cy in ASSET_LOCATIONS:
        w, h = ASSET_SIZE
        ax.add_patch(patches.Rectangle((cx - w / 2, cy - h / 2), w, h, color="tab:orange"))
        ax.add_patch(patches.Circle((cx, cy), REACH_RADIUS, fill=False, lw=0.8, color="tab:orange"))
    ax.set_xlim(x0 - 0.1, x1 + 0.1)
    ax.set_ylim(y0 - 0.1, y1 + 0.1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("y (m)", fontsize=7)
    ax.tick_params(labelsize=6)


def draw_lidar(ax, problem, state, observation) -> None:
    """The lidar's 36 bins as rays from the true pose ``state [S]``, each as long as its reading
    ``observation [36]`` (x 2 m): red, and faint where the bin reads the maximum range."""
    x, y, theta = state[0], state[1], math.atan2(state[3], state[2])
    angles = theta + ray_angles(torch.float64, torch.device("cpu"))[1::RAYS_PER_BIN]  # each bin's middle ray
    for angle, reading in zip(angles.tolist(), observation):
        length = float(reading) * MAX_RANGE
        ax.plot([x, x + length * math.cos(angle)], [y, y + length * math.sin(angle)], color="tab:red",
                lw=0.4, alpha=0.25 if reading >= 1 else 0.8, zorder=1)


def belief_caption(problem, particles: torch.Tensor, weights: torch.Tensor) -> str:
    """P(the asset is behind box 1) under the belief ``particles [N, S]``, ``weights [N]``."""
    behind_box_1 = (particles[:, 7] - ASSET_LOCATIONS[0][1]).abs() < 1e-3
    return f"P(asset behind box 1) = {float(weights[behind_box_1].sum()):.2f}"


def _spec():
    from voila.problems import ProblemSpec, Split

    reality = ("the reality world (gain 0.85, 0.2 s latency, lidar noise 0.04 m and dropout 0.05, box sides "
               "U[0.4, 0.6]), the asset behind box {}")
    paper_reality = {"paper VOiLA (physical Go2, 5 of its 10 runs)": {
        "success_rate": 1.0, "return": "-", "transitions": "50K", "collection_time_s": None,
        "training_time_s": None, "planning_time_s": 1.5}}
    return ProblemSpec(
        name="target-finding",
        env_id="voila/TargetFinding-v0",
        make_world=TargetFindingWorld,
        make_task=TargetFindingTask,
        # asset coordinates: one of two locations (static); box coordinates: unknown continuous
        # constants the lidar refines (parameter: jittered by the filter, 3 cm, 1.5 lidar noise sd)
        state_kinds=("continuous",) * 6 + ("static",) * 2 + ("parameter",) * 4,
        # 36 bins at 2 cm noise pin the pose and the boxes to centimetres, far inside the spread
        # of 5,000 predicted particles over 12 dimensions: plain SIR leaves one particle, rarely
        # near the truth; progressive correction climbs to the peak in 5-10 tempered stages.
        # The static floor (10 of 5,000 particles propose b_0's asset location after each
        # resampling, kept by a Metropolis test against the scan) brings back the asset location
        # a misleading scan made every particle drop, which no kernel would (README, TargetFinding)
        filter_options={"parameter_jitter": 0.03, "max_stages": 40, "static_floor": 0.002},
        # the learned l, fitted on 50K random-walk rows that rarely reach the assets, is surer than
        # it should be there: at lambda 1 the fast model's beliefs at its collisions put the pose and
        # the boxes 10-40 cm (3-9 sd) off; lambda 2 and 3 cut its failures from 9 to 4 and 1 (README)
        learned_lam=3.0,
        null_action=0,  # the lidar does not depend on the action
        action_names=ACTION_NAMES,
        world_variants={"default": {}, "reality": REALITY},
        reference_world="default",
        sample_start=sample_start,
        splits={
            "default": Split("b_0 in the training simulator"),
            "reality": Split(reality.format("1 or 2"), world="reality", episodes=10,
                             start_options={"hidden_box_sizes": True}),
            "reality-1": Split(reality.format(1), world="reality", episodes=5,
                               start_options={"asset": 1, "hidden_box_sizes": True}),
            "reality-2": Split(reality.format(2), world="reality", episodes=5,
                               start_options={"asset": 2, "hidden_box_sizes": True}),
        },
        data_split="default",
        eval_splits=("default", "reality-1", "reality-2"),
        collect_envs=500,  # 100 rounds of 500 parallel random episodes for 50K transitions
        # The paper planned 1.5 s per step (the experiment's --planning-time). The asset lies 6-8
        # actions from b_0 (3-4 m at 0.5 m per action); 20 levels leave room for a detour. The
        # learned model plans worse with batches down to 512 (README: 94% against 100% on 50 seeds).
        planner_options={"vopp": {"max_depth": 20, "min_parallel_sims": 2048}},
        assess_radii=(0.05, 0.1),  # 2.5 lidar noise sd; a fifth of a forward action (0.5 m)
        paper_columns={"reality-1": paper_reality, "reality-2": paper_reality},
        plot_dims=(0, 1),
        plot_more_dims=((6, 7, "asset"), (8, 9, "box 1 centre"), (10, 11, "box 2 centre")),
        draw_observation=draw_lidar,
        draw_world=draw_world,
        belief_caption=belief_caption,
    )


SPEC = _spec()
