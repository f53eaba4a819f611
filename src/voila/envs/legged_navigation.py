"""LeggedNavigation (the paper's quadruped benchmark), exactly as ``shared/specs/legged_navigation.md``.

A legged robot, abstracted to the body-velocity level at which the planner acts, crosses a
20 x 20 m arena with two internal walls (each with one 3 m gap, five configurations), four
boxes and a rough strip to a goal disc, seeing the world through a 32 x 32 RGB camera.

State ``[B, 10]``: (x, y, cos theta, sin theta, v, omega, xA, gA, xB, gB); the last four (the
wall configuration) never change within an episode. Six body-velocity actions, each held for
2 s and integrated in 0.1 s sub-steps with first-order velocity tracking and a stochastic
tracking error (nominal gait or stumble, a lateral drift). Observations: uint8 images
``[B, 3, 32, 32]`` from a ray-cast pinhole camera, a global brightness factor and pixel noise.

Collision and goal are stored in s' itself, so that the task reads them from (s, a, s'): the
motion stops at the first sub-step whose pose lies in the goal disc (:func:`in_goal` of s') or
overlaps a wall, box or the boundary; a collided robot is carried on along its path for up to
``COLLISION_CARRY_SUBSTEPS`` more sub-steps while it still overlaps (:func:`collides` of s' is
true), its centre in the arena, so that s' lies inside the obstacle's contact band rather than
on its edge and a learned f_T's errors of a few centimetres do not turn a collision into a free
move. A terminal state is absorbing (s' = s). The two never coincide: every point of the goal
disc is at least 0.5 m from the boundary and 2.5 m from the nearest box.

The choices the spec leaves open are the module constants ``COLOURS``, ``DARKENING_FLOOR``,
``DARKENING_LENGTH_M`` and ``COLLISION_CARRY_SUBSTEPS``. All computations run in the dtype and on
the device of the input states.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from voila.ops import select
from voila.pomdp import (Task, WorldModel, check_actions, check_observations, check_states, default_device, goal_return,
                         linear_view)

# --- World (metres) ---
ARENA_HALF_SIZE = 10.0  # the arena is [-10, 10] x [-10, 10], bounded by walls
GOAL_CENTRE = (7.5, -7.5)
GOAL_RADIUS = 2.0
OBSTACLE_CENTRES = ((-5.0, 4.0), (0.5, -2.5), (5.5, 2.5), (6.0, -2.5))  # the same in every configuration
OBSTACLE_SIZE = 1.0  # 1 x 1 m boxes
ROUGH_STRIP = (-1.0, 1.0)  # rough terrain: ROUGH_STRIP[0] <= x <= ROUGH_STRIP[1], every y
WALL_THICKNESS = 0.3
GAP_WIDTH = 3.0
CONFIGURATIONS = {  # configuration id -> (xA, gA, xB, gB)
    1: (-2.0, 6.0, 3.0, -6.0),
    2: (-2.0, -6.0, 3.0, 6.0),
    3: (-2.0, 0.0, 3.0, 0.0),
    4: (-3.0, 4.5, 2.0, -4.5),
    5: (-2.0, -5.0, 3.5, 7.0),
}
TRAINED_CONFIGURATIONS = (1, 2)

# --- Robot ---
ROBOT_RADIUS = 0.4
STATE_DIM = 10
ACTIONS = ((1.0, 0.0), (0.5, 0.0), (0.0, 0.8), (0.0, -0.8), (0.8, 0.4), (0.8, -0.4))  # (v m/s, omega rad/s)
ACTION_NAMES = ("forward", "slow forward", "turn left", "turn right", "arc left", "arc right")
NUM_ACTIONS = len(ACTIONS)
ACTION_DURATION = 2.0  # s, each action is held this long
SUBSTEP = 0.1  # s
NUM_SUBSTEPS = 20  # ACTION_DURATION / SUBSTEP
TRACKING_TIME_CONSTANT = 0.3  # s, first-order velocity tracking
COLLISION_CARRY_SUBSTEPS = 4  # a collided robot moves on this many sub-steps while it still overlaps (0.4 m at 1 m/s)
NOMINAL_PROB = 0.85  # probability of the nominal gait off the rough strip
NOMINAL_PROB_ROUGH = 0.6  # ... and on it (where the action starts)
NOMINAL_V_SCALE_SD = 0.05  # nominal: v scaled by 1 + N(0, 0.05^2)
NOMINAL_OMEGA_SD = 0.05  # nominal: omega offset by N(0, 0.05^2)
STUMBLE_V_SCALE = (0.3, 0.7)  # stumble: v scaled by U(0.3, 0.7)
STUMBLE_OMEGA_SD = 0.3  # stumble: omega offset by N(0, 0.3^2)
DRIFT_SD = 0.05  # m/s, lateral drift N(0, 0.05^2), drawn once per action, held throughout
NOISE_DIM = 5  # transition noise per action: (u_gait, z_v, z_omega, u_stumble, z_drift), see transition()

# --- Task ---
GOAL_REWARD = 500.0
COLLISION_REWARD = -500.0
STEP_REWARD = -1.0
DISCOUNT = 0.99
MAX_STEPS = 80
START_X = (-9.0, -6.7)  # b_0: x ~ U[-9, -6.7], y ~ U[-2.625, 2.625], theta = 0, v = omega = 0
START_Y = (-2.625, 2.625)
START_REGIONS = ("start", "free")  # where sample_start puts the robot: b_0's region, or anywhere it fits
HEURISTIC_SPEED = 1.25  # m/s: the top command 1 m/s with a 4-sigma tracking error (1.2) and lateral drift (0.2)
HEURISTIC_TURN_RATE = 1.0  # rad/s: the top turn command 0.8 rad/s with a 4-sigma tracking error (0.2)

# --- Camera ---
IMAGE_SIZE = 32  # 32 x 32 pixels, one ray per column
OBS_SHAPE = (3, IMAGE_SIZE, IMAGE_SIZE)
PIXELS = IMAGE_SIZE * IMAGE_SIZE  # per channel
FIELD_OF_VIEW = math.pi / 2  # horizontal, 90 degrees
FOCAL_PX = (IMAGE_SIZE / 2) / math.tan(FIELD_OF_VIEW / 2)  # 16 px, square pixels
CAMERA_HEIGHT = 0.5
WALL_HEIGHT = 2.0  # internal walls
OBSTACLE_HEIGHT = 1.0
BOUNDARY_HEIGHT = 3.0
BRIGHTNESS = (0.9, 1.1)  # global brightness factor U(0.9, 1.1) per image
PIXEL_NOISE_SD = 4.0 / 255  # N(0, (4/255)^2) per pixel, on intensities in [0, 1]
# Surfaces and their RGB in [0, 1] (ids index COLOURS). Every channel is >= 0.2 and <= 0.88, so
# that darkened (>= 0.35 x) and brightened (<= 1.1 x) means stay about 4 noise sds inside [0, 1].
SKY, FLOOR, GOAL, BOUNDARY, WALL_A, WALL_B, OBSTACLE = range(7)
COLOURS = (
    (0.55, 0.75, 0.88),  # sky, light blue (never darkened)
    (0.80, 0.70, 0.52),  # floor, tan
    (0.20, 0.72, 0.25),  # goal floor, green
    (0.80, 0.80, 0.80),  # boundary, light grey
    (0.70, 0.25, 0.20),  # wall A, brick red
    (0.20, 0.25, 0.60),  # wall B, dark blue
    (0.50, 0.35, 0.20),  # obstacles, brown
)
# Distance darkening of every surface but the sky: factor = F + (1 - F) * exp(-d / L), d the
# horizontal distance in metres from the camera to the point seen (1 at the camera, F far away).
DARKENING_FLOOR = 0.35
DARKENING_LENGTH_M = 8.0
LIKELIHOOD_NODES = 32  # Gauss-Legendre nodes over the brightness factor
LIKELIHOOD_WINDOW_SDS = 7.0  # half-width of the quadrature window, in posterior sds of the brightness
LIKELIHOOD_NEWTON_STEPS = 8  # steps to the posterior peak of the brightness where pixels are clipped
CHUNK = 256  # rows rendered at a time (bounds the memory of B = 5000 particles; about the fastest on CPU)


def configuration_of(config: int) -> tuple[float, float, float, float]:
    """(xA, gA, xB, gB) of configuration ``config`` (1 .. 5)."""
    if config not in CONFIGURATIONS:
        raise ValueError(f"unknown LeggedNavigation configuration {config!r}; configurations: "
                         f"{', '.join(map(str, CONFIGURATIONS))}")
    return CONFIGURATIONS[config]


@functools.lru_cache(maxsize=64)
def _tables(dtype: torch.dtype, device: torch.device) -> dict[str, torch.Tensor]:
    """Constant tables in (dtype, device), cached: callers must not write to them.

    ``actions [6, 2]``, ``obstacles [4, 4]`` (boxes as lo_x, hi_x, lo_y, hi_y), ``colours [7, 3]``,
    ``alpha, cos_alpha [32]`` (column j's ray at angle alpha_j = atan((16 - (j + 0.5)) / f) from the
    optical axis, left positive), ``darkening_rate [32]`` (-1 / (L cos alpha_j): times a depth, minus
    the horizontal distance over DARKENING_LENGTH_M) and ``reach [3, 32]``: the deepest depth z (m, along the optical
    axis) at which a surface of height H (obstacle, wall, boundary) still covers the centre of row
    i, v_i = i + 0.5 - 16 px below the horizon (v_i > 0: the ground's depth f h_c / v_i; v_i < 0:
    f (H - h_c) / -v_i).
    """
    h = OBSTACLE_SIZE / 2
    obstacles = [(cx - h, cx + h, cy - h, cy + h) for cx, cy in OBSTACLE_CENTRES]
    j = torch.arange(IMAGE_SIZE, dtype=torch.float64)
    alpha = torch.atan((IMAGE_SIZE / 2 - (j + 0.5)) / FOCAL_PX)
    rows = j + 0.5 - IMAGE_SIZE / 2
    heights = torch.tensor([OBSTACLE_HEIGHT, WALL_HEIGHT, BOUNDARY_HEIGHT], dtype=torch.float64)
    ground = FOCAL_PX * CAMERA_HEIGHT / rows
    above = FOCAL_PX * (heights[:, None] - CAMERA_HEIGHT) / -rows
    reach = torch.where(rows > 0, ground, above)
    f64 = functools.partial(torch.tensor, dtype=torch.float64)
    tables = {"actions": f64(ACTIONS), "obstacles": f64(obstacles), "colours": f64(COLOURS), "alpha": alpha,
              "cos_alpha": torch.cos(alpha), "reach": reach,
              "darkening_rate": -1 / (DARKENING_LENGTH_M * torch.cos(alpha))}
    return {k: v.to(dtype=dtype, device=device) for k, v in tables.items()}


def boxes_of(walls: torch.Tensor) -> torch.Tensor:
    """The solid boxes of each state's world: ``walls [B, 4] (xA, gA, xB, gB) -> [B, 8, 4]``.

    Rows: wall A below and above its gap, wall B below and above, the four obstacles; columns
    (lo_x, hi_x, lo_y, hi_y).
    """
    B = walls.shape[0]
    t, g = WALL_THICKNESS / 2, GAP_WIDTH / 2
    xs = walls[:, [0, 0, 2, 2]]
    gaps = walls[:, [1, 1, 3, 3]]
    edge = torch.full_like(xs, ARENA_HALF_SIZE)
    sign = torch.tensor([-1.0, 1.0, -1.0, 1.0], dtype=walls.dtype, device=walls.device)
    far, near = sign * edge, gaps + sign * g  # the piece below the gap spans [-10, g - 1.5], above [g + 1.5, 10]
    wall_boxes = torch.stack([xs - t, xs + t, torch.minimum(far, near), torch.maximum(far, near)], dim=2)
    obstacles = _tables(walls.dtype, walls.device)["obstacles"].expand(B, -1, -1)
    return torch.cat([wall_boxes, obstacles], dim=1)


def collides(x: torch.Tensor, y: torch.Tensor, boxes: torch.Tensor, radius: float = ROBOT_RADIUS) -> torch.Tensor:
    """Whether a disc of ``radius`` (the robot's) at (x, y) overlaps a box or the boundary:
    ``[B], [B], [B, 8, 4] -> [B]`` bool."""
    dx = (boxes[..., 0] - x[:, None]).clamp(min=0) + (x[:, None] - boxes[..., 1]).clamp(min=0)
    dy = (boxes[..., 2] - y[:, None]).clamp(min=0) + (y[:, None] - boxes[..., 3]).clamp(min=0)
    hit = (dx * dx + dy * dy < radius**2).any(dim=1)
    limit = ARENA_HALF_SIZE - radius
    return hit | (x.abs() > limit) | (y.abs() > limit)


def in_goal(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Whether (x, y) lies in the goal disc: ``[B], [B] -> [B]`` bool."""
    dx, dy = x - GOAL_CENTRE[0], y - GOAL_CENTRE[1]
    return dx * dx + dy * dy <= GOAL_RADIUS**2


def collided_states(states: torch.Tensor) -> torch.Tensor:
    """Whether each state's robot overlaps a wall, box or the boundary: ``[B, 10] -> [B]`` bool."""
    return collides(states[:, 0], states[:, 1], boxes_of(states[:, 6:10]))


def goal_states(states: torch.Tensor) -> torch.Tensor:
    """Whether each state's robot is in the goal disc (and not colliding): ``[B, 10] -> [B]`` bool."""
    return in_goal(states[:, 0], states[:, 1]) & ~collided_states(states)


def draw_transition_noise(
    batch: int, generator: torch.Generator | None, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """The draws of one action per row, as :func:`transition` reads them: ``-> [batch, 5]``
    (u_gait, z_v, z_omega, u_stumble, z_drift): two U(0, 1) and three N(0, 1)."""
    u = torch.rand(batch, 2, generator=generator, dtype=dtype, device=device)
    z = torch.randn(batch, 3, generator=generator, dtype=dtype, device=device)
    return torch.stack([u[:, 0], z[:, 0], z[:, 1], u[:, 1], z[:, 2]], dim=1)


def transition(states: torch.Tensor, actions: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """s' = T(s, a) with explicit draws: ``[B, 10], [B], [B, 5] -> [B, 10]``.

    ``noise`` columns (u_gait, z_v, z_omega, u_stumble, z_drift). The gait is nominal if u_gait <
    0.85 (0.6 if the action starts on the rough strip): target v = v_c (1 + 0.05 z_v), target
    omega = omega_c + 0.05 z_omega; else a stumble: v = v_c (0.3 + 0.4 u_stumble), omega = omega_c +
    0.3 z_omega. Lateral (body-left) velocity u = 0.05 z_drift. Each of the 20 sub-steps (dt = 0.1):
    v <- v* + (v - v*) exp(-dt / 0.3) (exact first-order tracking, omega alike), then
    x += dt (v cos theta - u sin theta), y += dt (v sin theta + u cos theta), theta += dt omega.
    The motion stops after the first sub-step whose pose lies in the goal or collides; a
    collided pose moves on, with the same updates, for up to COLLISION_CARRY_SUBSTEPS sub-steps
    and stops before the first that no longer collides or whose centre leaves the arena. A
    terminal state is returned unchanged. theta is read as atan2(sin, cos), so
    (cos, sin) of any scale are accepted (a learned model's, a roughened particle's); s' has unit ones.
    """
    dtype = states.dtype
    tables = _tables(dtype, states.device)
    x, y, c, s, v, w = states[:, :6].unbind(dim=1)
    theta = torch.atan2(s, c)
    walls = states[:, 6:10]
    boxes = boxes_of(walls)
    v_cmd, w_cmd = tables["actions"].index_select(0, actions).unbind(dim=1)
    u_gait, z_v, z_w, u_stumble, z_drift = noise.unbind(dim=1)
    rough = (x >= ROUGH_STRIP[0]) & (x <= ROUGH_STRIP[1])
    nominal = u_gait < select(rough, torch.full_like(x, NOMINAL_PROB_ROUGH), torch.full_like(x, NOMINAL_PROB))
    lo, hi = STUMBLE_V_SCALE
    v_target = v_cmd * select(nominal, 1 + NOMINAL_V_SCALE_SD * z_v, lo + (hi - lo) * u_stumble)
    w_target = w_cmd + select(nominal, torch.full_like(x, NOMINAL_OMEGA_SD), torch.full_like(x, STUMBLE_OMEGA_SD)) * z_w
    lateral = DRIFT_SD * z_drift
    decay = math.exp(-SUBSTEP / TRACKING_TIME_CONSTANT)
    terminal = collides(x, y, boxes) | in_goal(x, y)

    def advance(x, y, theta, v, w):
        """One sub-step of every row: ``5 x [B] -> 5 x [B]``."""
        v = v_target + (v - v_target) * decay
        w = w_target + (w - w_target) * decay
        cos_t, sin_t = torch.cos(theta), torch.sin(theta)
        return (x + SUBSTEP * (v * cos_t - lateral * sin_t), y + SUBSTEP * (v * sin_t + lateral * cos_t),
                theta + SUBSTEP * w, v, w)

    done = terminal
    for _ in range(NUM_SUBSTEPS):
        pose = advance(x, y, theta, v, w)
        x, y, theta, v, w = (select(done, old, new) for old, new in zip((x, y, theta, v, w), pose))
        done = done | collides(x, y, boxes) | in_goal(x, y)
    # a collided robot stands still from its first overlapping sub-step on, so carrying it on now
    # moves it as if it had gone on then: while each next pose still overlaps, its centre in the arena
    carrying = collides(x, y, boxes) & ~terminal
    for _ in range(COLLISION_CARRY_SUBSTEPS):
        pose = advance(x, y, theta, v, w)
        px, py = pose[0], pose[1]
        carrying = (carrying & collides(px, py, boxes) & (px.abs() <= ARENA_HALF_SIZE)
                    & (py.abs() <= ARENA_HALF_SIZE))
        x, y, theta, v, w = (select(carrying, new, old) for old, new in zip((x, y, theta, v, w), pose))
    moved = torch.stack([x, y, torch.cos(theta), torch.sin(theta), v, w], dim=1)
    return torch.cat([select(terminal[:, None], states[:, :6], moved), walls], dim=1)


def _ray_hits(px: torch.Tensor, py: torch.Tensor, dx: torch.Tensor, dy: torch.Tensor,
              boxes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Ray lengths to the boxes and to the boundary: ``[B], [B], [B, W], [B, W], [B, K, 4] ->
    [B, W, K] (inf where a ray misses; 0 from inside a box), [B, W]``."""
    tiny = 1e-12
    dx = torch.where(dx.abs() < tiny, torch.full_like(dx, tiny), dx)
    dy = torch.where(dy.abs() < tiny, torch.full_like(dy, tiny), dy)
    ix, iy = (1 / dx)[:, :, None], (1 / dy)[:, :, None]
    ox, oy = px[:, None, None], py[:, None, None]
    t1, t2 = (boxes[:, None, :, 0] - ox) * ix, (boxes[:, None, :, 1] - ox) * ix
    t3, t4 = (boxes[:, None, :, 2] - oy) * iy, (boxes[:, None, :, 3] - oy) * iy
    enter = torch.maximum(torch.minimum(t1, t2), torch.minimum(t3, t4)).clamp(min=0)
    leave = torch.minimum(torch.maximum(t1, t2), torch.maximum(t3, t4))
    hits = torch.where(leave >= enter, enter, torch.full_like(enter, math.inf))
    side = ARENA_HALF_SIZE
    to_x = (side * torch.sign(dx) - px[:, None]) / dx
    to_y = (side * torch.sign(dy) - py[:, None]) / dy
    return hits, torch.minimum(to_x, to_y).clamp(min=0)


def _render_means(states: torch.Tensor) -> torch.Tensor:
    """Noise-free images (brightness 1) of ``states [B, 10] -> [B, 3, 32, 32]`` in [0, 1]."""
    tables = _tables(states.dtype, states.device)
    B, W = states.shape[0], IMAGE_SIZE
    half = IMAGE_SIZE // 2
    px, py = states[:, 0], states[:, 1]
    theta = torch.atan2(states[:, 3], states[:, 2])
    angles = theta[:, None] + tables["alpha"]  # [B, W], column j's ray
    dx, dy = torch.cos(angles), torch.sin(angles)
    hits, boundary = _ray_hits(px, py, dx, dy, boxes_of(states[:, 6:10]))
    cos_alpha = tables["cos_alpha"]
    reach = tables["reach"]  # [3, H]: obstacle, wall, boundary heights
    # Ray lengths to the nearest surface of each class per column, [B, W].
    surfaces = ((BOUNDARY, boundary, reach[2]), (WALL_A, hits[..., 0:2].amin(dim=2), reach[1]),
                (WALL_B, hits[..., 2:4].amin(dim=2), reach[1]), (OBSTACLE, hits[..., 4:].amin(dim=2), reach[0]))
    # Start from sky above the horizon and the floor below it (green where its ground point is in the goal).
    ground_depth = reach[0, half:]  # [H/2]
    ground_dist = ground_depth[:, None] / cos_alpha  # [H/2, W], horizontal distances
    gx = px[:, None, None] + ground_dist * dx[:, None, :]
    gy = py[:, None, None] + ground_dist * dy[:, None, :]
    floor_ids = in_goal(gx, gy).to(torch.uint8) + FLOOR  # GOAL = FLOOR + 1
    ids = torch.cat([torch.full_like(floor_ids, SKY), floor_ids], dim=1)  # [B, H, W]
    depth = torch.cat([torch.full((half,), math.inf, dtype=states.dtype, device=states.device), ground_depth])
    depth = depth[None, :, None].expand(B, -1, W)
    for surface, ray_length, surface_reach in surfaces:
        z = (ray_length * cos_alpha)[:, None, :]  # [B, 1, W]
        covers = (z <= surface_reach[None, :, None]) & (z < depth)
        depth = torch.where(covers, z, depth)
        ids.masked_fill_(covers, surface)
    # factor = F + (1 - F) exp(-d / L) with d = depth / cos(alpha); the sky (depth inf) is not darkened.
    factor = torch.exp(depth * tables["darkening_rate"]).mul_(1 - DARKENING_FLOOR).add_(DARKENING_FLOOR)
    flat_ids = ids.view(-1).long()
    factor = factor.masked_fill_(flat_ids.view_as(factor) == SKY, 1.0).view(B, PIXELS)
    means = torch.empty(B, 3, PIXELS, dtype=states.dtype, device=states.device)
    for channel, palette in enumerate(tables["colours"].t()):
        torch.mul(palette.index_select(0, flat_ids).view(B, PIXELS), factor, out=means[:, channel])
    return means.view(B, *OBS_SHAPE)


def observation_means(states: torch.Tensor) -> torch.Tensor:
    """Noise-free images (brightness 1, no pixel noise, not quantised) in [0, 1]:
    ``[B, 10] -> [B, 3, 32, 32]``, rendered CHUNK rows at a time."""
    if states.shape[0] <= CHUNK:
        return _render_means(states)
    return torch.cat([_render_means(chunk) for chunk in states.split(CHUNK)])


def quantise(intensities: torch.Tensor) -> torch.Tensor:
    """Intensities in [0, 1] (any float) to uint8 images: round(255 * clip(x, 0, 1))."""
    return intensities.clamp(0, 1).mul_(255).add_(0.5).floor_().to(torch.uint8)


@functools.lru_cache(maxsize=16)
def _legendre(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Gauss-Legendre nodes and log-weights on [-1, 1]: ``[Q], [Q]`` (cached: do not write)."""
    nodes, weights = np.polynomial.legendre.leggauss(LIKELIHOOD_NODES)
    return (torch.tensor(nodes, dtype=dtype, device=device), torch.tensor(np.log(weights), dtype=dtype, device=device))


def _log_likelihood_chunk(states: torch.Tensor, observations: torch.Tensor) -> torch.Tensor:
    """:meth:`LeggedNavigationWorld.log_likelihood` of one chunk: ``[B, 10], [B, 3, 32, 32] -> [B]``."""
    B, dtype = states.shape[0], states.dtype
    m = _render_means(states).view(B, 3 * PIXELS).mul_(255)  # means in grey levels
    o = observations.reshape(B, 3 * PIXELS)
    y = o.to(dtype)
    sd = 255 * PIXEL_NOISE_SD  # 4 levels
    sd_e = math.sqrt(sd**2 + 1 / 12)  # with the rounding's uniform error
    inside = (o - 1) < 254  # 1 .. 254 (uint8 arithmetic wraps 0 to 255)
    interior = inside.to(dtype)
    # Interior pixels: sum (y - b m)^2 = R + A (b - b_hat)^2 with A = sum m^2, b_hat = sum m y / A.
    masked = m * interior
    A = torch.linalg.vecdot(masked, m).clamp(min=1e-6)
    b_hat = torch.linalg.vecdot(masked, y) / A
    residual = torch.addcmul(y, b_hat[:, None], m, value=-1)
    R = torch.linalg.vecdot(residual * interior, residual)
    curvature = A / sd_e**2
    # Clipped pixels: log P(o = 0) = log Phi((0.5 - b m) / sd), log P(o = 255) = log Phi((b m - 254.5) / sd),
    # both log Phi(slope * b - offset) (concave in b).
    rows, pixels = torch.nonzero(~inside, as_tuple=True)
    top = y[rows, pixels] == 255
    sign = torch.where(top, 1.0, -1.0).to(dtype)
    slope = sign * m[rows, pixels] / sd
    offset = sign * torch.where(top, 254.5, 0.5).to(dtype) / sd
    # The peak c of the log-integrand L(b) over [0.9, 1.1] (Newton steps from b_hat, the interior's
    # peak, where pixels are clipped), L'(c) = g (0 inside, nonzero at an edge) and P = -L''(c).
    lo, hi = BRIGHTNESS

    def derivatives(centre):
        gradient, precision = -curvature * (centre - b_hat), curvature
        if rows.numel():
            z = slope * centre[rows] - offset
            mills = torch.exp(-0.5 * z * z - 0.5 * math.log(2 * math.pi) - torch.special.log_ndtr(z))  # (log Phi)'
            gradient = gradient + torch.zeros_like(centre).index_add(0, rows, mills * slope)
            precision = precision + torch.zeros_like(centre).index_add(0, rows, mills * (z + mills) * slope**2)
        return gradient, precision

    centre = b_hat.clamp(lo, hi)
    for _ in range(LIKELIHOOD_NEWTON_STEPS if rows.numel() else 0):
        gradient, precision = derivatives(centre)
        centre = (centre + gradient / precision).clamp(lo, hi)
    gradient, precision = derivatives(centre)
    # Quadrature window: where L(c) - L(c + d) = |g| d + P d^2 / 2 reaches K = 7^2 / 2 (+-7 sds
    # at an interior peak, 24.5 / |g| at an edge the integrand falls steeply from), cut to [0.9, 1.1].
    drop = LIKELIHOOD_WINDOW_SDS**2 / 2
    half_width = 2 * drop / (torch.sqrt(gradient**2 + 2 * drop * precision) + gradient.abs())
    a, b = (centre - half_width).clamp(min=lo), (centre + half_width).clamp(max=hi)
    nodes, log_weights = _legendre(dtype, states.device)
    brightness = (a + b)[:, None] / 2 + (b - a)[:, None] / 2 * nodes  # [B, Q]
    log_w = log_weights + torch.log((b - a) / 2 / (hi - lo))[:, None]  # U(0.9, 1.1) density 1 / 0.2
    terms = log_w - 0.5 * curvature[:, None] * (brightness - b_hat[:, None]) ** 2
    if rows.numel():
        clipped = torch.special.log_ndtr(slope[:, None] * brightness[rows] - offset[:, None])
        terms = terms.index_add(0, rows, clipped)
    interior_const = -0.5 * R / sd_e**2 - inside.sum(dim=1).to(dtype) * math.log(sd_e * math.sqrt(2 * math.pi))
    return torch.logsumexp(terms, dim=1) + interior_const


class LeggedNavigationWorld(WorldModel):
    """The true world model of LeggedNavigation: stochastic T (:func:`transition`), ray-cast Z."""

    state_dim = STATE_DIM
    obs_shape = OBS_SHAPE
    num_actions = NUM_ACTIONS

    def sample_next_states(
        self, states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """s' ~ T(s, a): ``[B, 10], [B] -> [B, 10]`` (:func:`transition` of fresh draws)."""
        check_states(states, STATE_DIM)
        check_actions(actions, NUM_ACTIONS, states.shape[0])
        noise = draw_transition_noise(states.shape[0], generator, states.dtype, states.device)
        return transition(states, actions, noise)

    def observation_means(self, next_states: torch.Tensor) -> torch.Tensor:
        """The noise-free image of s' (brightness 1) in [0, 1]: ``[B, 10] -> [B, 3, 32, 32]``."""
        check_states(next_states, STATE_DIM, "next_states")
        return observation_means(next_states)

    def sample_observations(
        self, next_states: torch.Tensor, actions: torch.Tensor, generator: torch.Generator | None = None
    ) -> torch.Tensor:
        """o = uint8(round(255 clip(b mu(s') + N(0, (4/255)^2), 0, 1))), b ~ U(0.9, 1.1) per image:
        ``[B, 10], [B] -> [B, 3, 32, 32]`` uint8."""
        check_states(next_states, STATE_DIM, "next_states")
        check_actions(actions, NUM_ACTIONS, next_states.shape[0])
        B, dtype, device = next_states.shape[0], next_states.dtype, next_states.device
        lo, hi = BRIGHTNESS
        brightness = lo + (hi - lo) * torch.rand(B, generator=generator, dtype=dtype, device=device)
        noise = torch.randn((B, *OBS_SHAPE), generator=generator, dtype=dtype, device=device)
        means = observation_means(next_states)
        return quantise(noise.mul_(PIXEL_NOISE_SD).addcmul_(brightness[:, None, None, None], means))

    def log_likelihood(
        self, next_states: torch.Tensor, actions: torch.Tensor, observations: torch.Tensor
    ) -> torch.Tensor:
        """log Z(s', a, o) of uint8 images: ``[B, 10], [B], [B, 3, 32, 32] -> [B]`` (finite for any image).

        Per pixel, in grey levels y = o (0 .. 255) with mean m = 255 mu(s'): given the brightness
        b, an interior value (1 .. 254) has probability N(y; b m, 4^2 + 1/12) (the continuous draw
        with the rounding's uniform error of variance 1/12 folded in, one level wide); the clipped
        ends are censored: P(0) = Phi((0.5 - b m) / 4), P(255) = Phi((b m - 254.5) / 4). The product
        over pixels is integrated over b ~ U(0.9, 1.1) by 32-node Gauss-Legendre quadrature on a
        window around the integrand's peak in [0.9, 1.1] (+-7 posterior sds of b, narrower where
        the peak is at an edge and the integrand falls steeply from it; the integrand is a spike
        about 1e-3 wide: nodes spread over [0.9, 1.1] would miss it). The interior part is an exact
        Gaussian in b (peak: the least-squares b); where pixels are clipped, Newton steps on the
        (concave) log-integrand move the peak. Computed in the states' dtype, CHUNK rows at a time.
        """
        check_states(next_states, STATE_DIM, "next_states")
        check_actions(actions, NUM_ACTIONS, next_states.shape[0])
        check_observations(observations, OBS_SHAPE, next_states.shape[0])
        if observations.dtype != torch.uint8:
            raise TypeError(f"LeggedNavigation observations must be uint8 images [B, 3, 32, 32] (as the simulator "
                            f"samples them), got dtype {observations.dtype}; convert with quantise(intensities)")
        observations = observations.to(next_states.device)
        return torch.cat([_log_likelihood_chunk(s, o) for s, o in zip(next_states.split(CHUNK),
                                                                          observations.split(CHUNK))])


def sample_start(
    task: Task, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None,
    configs: Sequence[int] = tuple(CONFIGURATIONS), region: str = "start",
) -> torch.Tensor:
    """Start states, the configuration uniform over ``configs`` (ids 1 .. 5), v = omega = 0:
    ``-> [n, 10]`` float32. ``region``: ``"start"``, b_0's x ~ U[-9, -6.7], y ~ U[-2.625, 2.625],
    theta = 0; ``"free"``, the robot anywhere in the arena it does not collide, theta ~ U[-pi, pi)
    (where task-agnostic data starts, so that random walks cover the whole arena: from b_0's region
    they end against the first wall, and none crosses wall B)."""
    if not configs:
        raise ValueError(f"configs must name at least one configuration; configurations: "
                         f"{', '.join(map(str, CONFIGURATIONS))}")
    if region not in START_REGIONS:
        raise ValueError(f"unknown start region {region!r}; regions: {', '.join(START_REGIONS)}")
    table = torch.tensor([configuration_of(c) for c in configs])  # float32, as the start states (values exact)
    device = default_device(generator, device)
    if region == "start":
        return _start_states(torch.rand(n, 3, generator=generator, device=device), table.to(device), START_X,
                             START_Y, 0.0)
    side = ARENA_HALF_SIZE - ROBOT_RADIUS
    kept = []
    while not kept or sum(map(len, kept)) < n:  # rejection: about 10% of the arena is taken by walls and boxes
        states = _start_states(torch.rand(2 * n, 4, generator=generator, device=device), table.to(device),
                               (-side, side), (-side, side), math.pi)
        kept.append(states[~collided_states(states)])
    return torch.cat(kept)[:n]


def _start_states(u: torch.Tensor, table: torch.Tensor, xs: tuple[float, float], ys: tuple[float, float],
                  theta_range: float) -> torch.Tensor:
    """States from uniform draws ``u [n, 3 or 4]`` (x, y, configuration[, theta]): x ~ U(xs),
    y ~ U(ys), the configuration a row of ``table [C, 4]``, theta ~ U[-theta_range, theta_range)."""
    x = xs[0] + (xs[1] - xs[0]) * u[:, 0]
    y = ys[0] + (ys[1] - ys[0]) * u[:, 1]
    which = (u[:, 2] * len(table)).long().clamp(max=len(table) - 1)
    theta = theta_range * (2 * u[:, 3] - 1) if u.shape[1] > 3 else torch.zeros_like(x)
    zeros = torch.zeros_like(x)
    return torch.cat([torch.stack([x, y, theta.cos(), theta.sin(), zeros, zeros], dim=1),
                      table.index_select(0, which)], dim=1)


@dataclass(frozen=True)
class LeggedNavigationTask(Task):
    """Reach the goal disc without colliding, read from s' (see the module docstring).

    R(s, a, s') = ``collision_reward`` if s' collides, else ``goal_reward`` if s' is in the goal,
    else ``step_reward``; both end the episode. Success: s' in the goal.
    """

    goal_reward: float = GOAL_REWARD  # on entering the goal disc
    collision_reward: float = COLLISION_REWARD  # on touching a wall, box or the boundary
    step_reward: float = STEP_REWARD  # on every other step
    discount: float = DISCOUNT  # gamma
    max_steps: int = MAX_STEPS  # episode length limit
    num_actions: int = NUM_ACTIONS  # the six body-velocity commands
    heuristic_speed: float = HEURISTIC_SPEED  # m/s the heuristic covers the route at
    heuristic_turn_rate: float = HEURISTIC_TURN_RATE  # rad/s it turns towards the route at (inf: heading ignored)
    heuristic_whole_actions: bool = True  # the heuristic counts whole actions (rounded up), else fractional

    def sample_initial_states(
        self, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """b_0: :func:`sample_start` over all five configurations: ``-> [n, 10]``."""
        return sample_start(self, n, generator, device)

    def is_terminal(self, next_states: torch.Tensor) -> torch.Tensor:
        """Collided or in the goal: ``[B, 10] -> [B]`` bool."""
        check_states(next_states, STATE_DIM, "next_states")
        return collided_states(next_states) | in_goal(next_states[:, 0], next_states[:, 1])

    def is_success(self, next_states: torch.Tensor) -> torch.Tensor:
        """In the goal (and not colliding): ``[B, 10] -> [B]`` bool."""
        check_states(next_states, STATE_DIM, "next_states")
        return goal_states(next_states)

    def reward_and_terminal(
        self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """R(s, a, s') and :meth:`is_terminal` of s', the collision test run once for both:
        ``[B, 10], [B], [B, 10] -> [B], [B] bool``."""
        check_states(states, STATE_DIM)
        check_actions(actions, NUM_ACTIONS, states.shape[0])
        check_states(next_states, STATE_DIM, "next_states")
        collided = collided_states(next_states)
        goal = in_goal(next_states[:, 0], next_states[:, 1])
        reward = torch.full_like(next_states[:, 0], self.step_reward)
        reward = select(goal, torch.full_like(reward, self.goal_reward), reward)
        return select(collided, torch.full_like(reward, self.collision_reward), reward), collided | goal

    def reward(self, states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        """R(s, a, s'): ``[B, 10], [B], [B, 10] -> [B]``."""
        return self.reward_and_terminal(states, actions, next_states)[0]

    def heuristic_value(self, states: torch.Tensor) -> torch.Tensor:
        """An optimistic value along the shortest route to the goal: ``[B, 10] -> [B]``; terminal
        states are worth 0.

        The route (:func:`route_length`) is the shortest path the robot fits along with a margin,
        around the walls and boxes; its time is its length at ``heuristic_speed`` plus the turn
        from the heading to the direction the route leaves in at ``heuristic_turn_rate``; n = the
        fewest actions that last as long (``heuristic_whole_actions``; else that time in actions,
        at least 1); value = n - 1 step rewards, then the goal reward, discounted.
        """
        check_states(states, STATE_DIM)
        length, bearing = route_length(states, with_bearing=True)
        turn = torch.atan2(states[:, 2] * bearing.sin() - states[:, 3] * bearing.cos(),
                           states[:, 2] * bearing.cos() + states[:, 3] * bearing.sin()).abs()
        seconds = length / self.heuristic_speed + turn / self.heuristic_turn_rate
        n = seconds / ACTION_DURATION
        n = (torch.ceil(n) if self.heuristic_whole_actions else n).clamp(min=1)
        value = goal_return(n, self.step_reward, self.goal_reward, self.discount)
        terminal = collided_states(states) | in_goal(states[:, 0], states[:, 1])  # is_terminal, checked above
        return select(terminal, torch.zeros_like(value), value)


ROUTE_CELL = 0.1  # m, the spacing of the route field's grid
# The grid moves of the route field, (rows, columns): the 16 neighbours within two cells in
# lowest terms, so a straight path at any heading is at most 2.7% longer on the grid than off it.
_ROUTE_MOVES = tuple((di, dj) for di in range(-2, 3) for dj in range(-2, 3) if math.gcd(abs(di), abs(dj)) == 1)
ROUTE_NODES = round(2 * ARENA_HALF_SIZE / ROUTE_CELL) + 1  # per side: x, y = -10, -9.9, ..., 10
ROUTE_CLEARANCE = 0.3  # m the route keeps between the robot's disc and every wall and box (a noisy gait's margin)


@functools.lru_cache(maxsize=64)
def _route_field(walls: tuple[float, float, float, float]) -> torch.Tensor:
    """The geodesic distance to the goal disc and its gradient over a grid of the arena, for one
    configuration (xA, gA, xB, gB): ``-> [3, N, N]`` float64 (distance in metres, d/dx, d/dy;
    row i is y = -10 + i ROUTE_CELL, column j is x = -10 + j ROUTE_CELL).

    The distance runs through the nodes where the robot's disc, ROUTE_CLEARANCE wider, fits
    (walls, boxes and boundary: a lane the robot only just fits through is closed) by the grid's
    16 moves, from 0 at the nodes inside the goal disc; every other node then takes the distance
    at its nearest free node plus the way there, so that a state near an obstacle, or in a closed
    lane, is valued by the free nodes beside it, not by those beyond the obstacle. Computed once
    per configuration (cached, ~0.4 s), on one thread: its ~10,000 operations on 40K nodes each
    take microseconds, and more threads only add waits (minutes on a machine whose cores are busy).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _route_field_on_one_thread(walls)
    finally:
        torch.set_num_threads(threads)


def _route_field_on_one_thread(walls: tuple[float, float, float, float]) -> torch.Tensor:
    """:func:`_route_field`, computed."""
    n = ROUTE_NODES
    line = torch.linspace(-ARENA_HALF_SIZE, ARENA_HALF_SIZE, n, dtype=torch.float64)
    y, x = torch.meshgrid(line, line, indexing="ij")
    boxes = boxes_of(torch.tensor([walls], dtype=torch.float64)).expand(n * n, -1, -1)
    free = ~collides(x.flatten(), y.flatten(), boxes, ROBOT_RADIUS + ROUTE_CLEARANCE).reshape(n, n)
    distance = torch.where(in_goal(x, y) & free, 0.0, torch.inf)

    def shifted(grid: torch.Tensor, di: int, dj: int, fill: float) -> torch.Tensor:
        """``grid[i + di, j + dj]`` at every node (i, j), ``fill`` beyond the grid."""
        padded = torch.nn.functional.pad(grid[None], (2, 2, 2, 2), mode="constant", value=fill)[0]
        return padded[2 + di : 2 + di + n, 2 + dj : 2 + dj + n]

    # a two-node move is open where both nodes beside its midpoint are free too (no hop over a
    # closed lane one node wide)
    moves = []  # (di, dj, length, [n, n] cost from each node: the length, inf where the move is closed)
    for di, dj in _ROUTE_MOVES:
        length = ROUTE_CELL * math.hypot(di, dj)
        cost = torch.full((n, n), length, dtype=torch.float64)
        if max(abs(di), abs(dj)) == 2:
            mids = ((di // 2, 0), (di // 2, dj)) if abs(di) == 2 else ((0, dj // 2), (di, dj // 2))
            beside = [shifted(free.double(), a, b, 0.0) > 0 for a, b in mids]
            cost = torch.where(beside[0] & beside[1], cost, torch.inf)
        moves.append((di, dj, length, cost))

    def relax(d: torch.Tensor) -> torch.Tensor:
        """One pass of every open move into every node."""
        best = d
        for di, dj, _, cost in moves:
            best = torch.minimum(best, shifted(d, di, dj, math.inf) + cost)
        return best

    for _ in range(n * n):  # Bellman-Ford over the free nodes: settles within n^2 passes (a few hundred in practice)
        relaxed = torch.where(free, relax(distance), torch.inf)
        if torch.equal(relaxed, distance):
            break
        distance = relaxed
    # every other node: the distance at its nearest free node (by the grid's moves), plus the way
    # there; nearest, not least, so that a node beside a wall does not take the value of the far side
    source, away = distance.clone(), torch.where(free, 0.0, torch.inf)
    for _ in range(n * n):
        nearer = away
        for di, dj, length, _ in moves:
            reach = shifted(away, di, dj, math.inf) + length
            closer = reach < nearer
            source = torch.where(closer, shifted(source, di, dj, math.inf), source)
            nearer = torch.minimum(nearer, reach)
        if torch.equal(nearer, away):
            break
        away = nearer
    distance = torch.where(free, distance, source + away)
    distance = distance.clamp(max=4 * ARENA_HALF_SIZE * n * ROUTE_CELL)  # nodes no path reaches: far, finite
    d_dy, d_dx = torch.gradient(distance, spacing=ROUTE_CELL)
    return torch.stack([distance, d_dx, d_dy])


class _RouteTables:
    """The route fields of the configurations seen so far, as one table per (dtype, device):
    ``table [K * N * N, 3]`` (distance, d/dx, d/dy per node; configuration k's nodes from k N^2)
    and ``keys [K, 4]``. A batch of states is matched against the known configurations (a few
    comparisons; sorting the batch's rows for its unique ones costs ~1.4 ms a call), and only a
    configuration not seen before rebuilds the table (at most MAX_KEYS kept)."""

    MAX_KEYS = 64

    def __init__(self):
        self.keys: list[tuple[float, ...]] = []
        self.tables: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}

    def lookup(self, walls: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``walls [B, 4] -> (table [K * N * N, 3], which [B])``: each row's configuration index k."""
        found = self._match(walls)
        if found is None:
            new = [tuple(row) for row in torch.unique(walls.to(torch.float64), dim=0).tolist()]
            self.keys = list(dict.fromkeys(self.keys + new))
            if len(self.keys) > self.MAX_KEYS:
                self.keys = new
            fields = torch.stack([_route_field(key) for key in self.keys])
            table = fields.permute(0, 2, 3, 1).reshape(-1, 3).to(dtype=walls.dtype, device=walls.device).contiguous()
            keys = torch.tensor(self.keys, dtype=torch.float64).to(dtype=walls.dtype, device=walls.device)
            self.tables = {(walls.dtype, walls.device): (table, keys)}
            found = self._match(walls)
        if found is None:
            raise ValueError("LeggedNavigation states' wall parameters (dimensions 6-9) must be finite")
        return found

    def _match(self, walls: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
        table, keys = self.tables.get((walls.dtype, walls.device), (None, None))
        if keys is None:
            return None
        match = (walls[:, None, :] == keys[None]).all(dim=2)  # [B, K]
        return (table, match.to(torch.uint8).argmax(dim=1)) if bool(match.any(dim=1).all()) else None


_ROUTE_TABLES = _RouteTables()


def route_length(states: torch.Tensor, with_bearing: bool = False):
    """Length of the shortest path from each state's (x, y) to the goal disc that the robot's
    disc fits along (around the walls, through their gaps, around the boxes): ``[B, 10] -> [B]``
    metres, interpolated bilinearly in the configuration's :func:`_route_field`; ``with_bearing``:
    also the direction the path leaves in (radians, ``[B]``: down the field's gradient).
    """
    x, y = states[:, 0], states[:, 1]
    if states.shape[0] == 0:
        return (x.clone(), x.clone()) if with_bearing else x.clone()
    table, which = _ROUTE_TABLES.lookup(states[:, 6:10])
    n = ROUTE_NODES
    u = ((x + ARENA_HALF_SIZE) / ROUTE_CELL).clamp(0, n - 1.001)
    v = ((y + ARENA_HALF_SIZE) / ROUTE_CELL).clamp(0, n - 1.001)
    j, i = u.nan_to_num(0.0).floor(), v.nan_to_num(0.0).floor()  # a NaN position: a NaN length, not a bad index
    fu, fv = (u - j)[:, None], (v - i)[:, None]
    corner = which * (n * n) + i.long() * n + j.long()
    values = ((table[corner] * (1 - fu) + table[corner + 1] * fu) * (1 - fv)
              + (table[corner + n] * (1 - fu) + table[corner + n + 1] * fu) * fv)
    if not with_bearing:
        return values[:, 0]
    return values[:, 0], torch.atan2(-values[:, 2], -values[:, 1])


def stumble_shares(states: torch.Tensor, actions: torch.Tensor, next_states: torch.Tensor) -> dict[str, float]:
    """The share of slow steps (s' ends with v below 85% of the command: a stumble, v scaled by
    U(0.3, 0.7)) among the moving commands that do not collide, for actions started on the
    rough strip and off it (the spec's 0.40 and 0.15): ``[M, 10], [M], [M, 10] -> {name: share}``
    (NaN where no such move)."""
    command_v = _tables(states.dtype, states.device)["actions"][actions, 0]
    moving = (command_v > 0) & ~collided_states(next_states)
    slow = next_states[:, 4] < 0.85 * command_v
    rough = (states[:, 0] >= ROUGH_STRIP[0]) & (states[:, 0] <= ROUGH_STRIP[1])
    share = lambda m: float(slow[m].double().mean()) if bool(m.any()) else float("nan")  # noqa: E731
    return {"slow steps on the rough strip": share(moving & rough), "slow steps off it": share(moving & ~rough)}


def draw_world(ax, problem) -> None:
    """Arena, rough strip, obstacles, goal and the walls of the split's configurations (faint when
    the split holds several), in metres."""
    import matplotlib.patches as patches

    split = problem.spec.splits[problem.split]
    configs = tuple(split.start_options.get("configs", CONFIGURATIONS))
    side = ARENA_HALF_SIZE
    ax.add_patch(patches.Rectangle((-side, -side), 2 * side, 2 * side, fill=False, lw=2, color="0.5"))
    ax.add_patch(patches.Rectangle((ROUGH_STRIP[0], -side), ROUGH_STRIP[1] - ROUGH_STRIP[0], 2 * side,
                                   color="tab:olive", alpha=0.2, lw=0))
    ax.add_patch(patches.Circle(GOAL_CENTRE, GOAL_RADIUS, color="tab:green", alpha=0.35))
    for lo_x, hi_x, lo_y, hi_y in _tables(torch.float64, torch.device("cpu"))["obstacles"].tolist():
        ax.add_patch(patches.Rectangle((lo_x, lo_y), hi_x - lo_x, hi_y - lo_y, color="saddlebrown"))
    walls = torch.tensor([configuration_of(c) for c in configs], dtype=torch.float64)
    for boxes in boxes_of(walls):
        for k, (lo_x, hi_x, lo_y, hi_y) in enumerate(boxes[:4].tolist()):
            ax.add_patch(patches.Rectangle((lo_x, lo_y), hi_x - lo_x, hi_y - lo_y, alpha=1 / len(configs),
                                           color="firebrick" if k < 2 else "navy", lw=0))
    ax.set_xlim(-side - 0.5, side + 0.5)
    ax.set_ylim(-side - 0.5, side + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)", fontsize=7)
    ax.set_ylabel("y (m)", fontsize=7)
    ax.tick_params(labelsize=6)


_ROUTES = {1: "over the top of A, down through B's bottom gap", 2: "under A, up through B's top gap, back down",
           3: "straight through the middle", 4: "like 1, different geometry", 5: "like 2, small geometric differences"}
_PAPER_TABLE_2 = {  # configuration -> (VOiLA, recurrent SAC, VTS) as (success rate, return)
    1: ((0.92, "279.6 +- 62.8"), (0.92, "342.7 +- 36.9"), (0.325, "-162.6 +- 68.7")),
    2: ((0.92, "315.3 +- 65.4"), (0.80, "299.8 +- 55.1"), (0.36, "-38.4 +- 89.5")),
    3: ((0.74, "196.8 +- 102.8"), (0.12, "-22.0 +- 33.0"), (0.40, "11.3 +- 91.8")),
    4: ((0.80, "222.3 +- 87.0"), (0.78, "232.4 +- 78.1"), (0.16, "-143.6 +- 73.2")),
    5: ((0.72, "161.9 +- 100.9"), (0.10, "-102.0 +- 58.2"), (0.20, "-161.5 +- 82.2")),
}
# The paper's table 3 (training cost) per method: transitions, collection and training time (s),
# planning time per step (s; recurrent SAC only runs its policy).
_PAPER_TABLE_3 = {"paper VOiLA": ("50K", 1647.6, 6194.0, 1.0), "paper recurrent SAC": ("750K", 2760.8, 8144.2, 0.01),
                  "paper VTS": ("50K", 1647.6, 6922.0, 1.0)}


def _paper_columns() -> dict[str, dict[str, dict[str, object]]]:
    """split -> column -> row: the paper's tables 2 and 3."""
    columns = {}
    for config, results in _PAPER_TABLE_2.items():
        columns[f"config{config}"] = {
            name: {"success_rate": success, "return": ret, "transitions": transitions,
                   "collection_time_s": collection, "training_time_s": training, "planning_time_s": planning}
            for (name, (transitions, collection, training, planning)), (success, ret)
            in zip(_PAPER_TABLE_3.items(), results)}
    return columns


# What the learned observation side sees of s': the pose (x, y, cos, sin: the boundary and the
# boxes, the same in every configuration) and the position relative to each wall's gap (x - xA,
# y - gA, x - xB, y - gB), not the velocities (reset's o_0, at v = omega = 0 and theta = 0, is then
# no extrapolation) nor the walls' absolute parameters: a wall looks the same from the same place
# relative to it, so a configuration never trained in is seen from places the training ones were.
OBSERVATION_VIEW = linear_view(STATE_DIM, {0: 1.0}, {1: 1.0}, {2: 1.0}, {3: 1.0},
                               {0: 1.0, 6: -1.0}, {1: 1.0, 7: -1.0}, {0: 1.0, 8: -1.0}, {1: 1.0, 9: -1.0})


def _spec():
    from voila.problems import ProblemSpec, Split

    trained = ", ".join(map(str, TRAINED_CONFIGURATIONS))
    splits = {"train": Split(f"configurations {trained} (the paper's training data), the robot anywhere free",
                             start_options={"configs": TRAINED_CONFIGURATIONS, "region": "free"})}
    for config in CONFIGURATIONS:
        seen = " (trained in)" if config in TRAINED_CONFIGURATIONS else ""
        splits[f"config{config}"] = Split(f"configuration {config}{seen}: {_ROUTES[config]}",
                                          start_options={"configs": (config,)}, episodes=50)
    return ProblemSpec(
        name="legged-navigation",
        env_id="voila/LeggedNavigation-v0",
        make_world=LeggedNavigationWorld,
        make_task=LeggedNavigationTask,
        state_kinds=("continuous",) * 6 + ("static",) * 4,
        observation_view=OBSERVATION_VIEW,
        # Observations do not depend on the action, so o_0 is the same whichever is named; slow
        # forward is the mildest command.
        null_action=1,
        action_names=ACTION_NAMES,
        obs_dtype="uint8",
        sample_start=sample_start,
        splits=splits,
        data_split="train",
        eval_splits=tuple(f"config{c}" for c in CONFIGURATIONS),
        # A rendered image costs ~80 us, its exact likelihood ~60 us (2048 rows, one thread): 2048
        # simulations per iteration left 2 PORPP iterations per second; 256 leave ~15
        planner_options={"vopp": {"num_parallel_sims": 256, "min_parallel_sims": 256}},
        # voila assess calibrates the learned l at lambda ~6 among the filter's particles; 3 plans
        # better than 1 in the trained configurations and as well in the others (README)
        learned_lam=3.0,
        collect_envs=500,  # 100 rounds for 50K transitions
        collect_episode_length=MAX_STEPS,
        assess_radii=(0.1, 0.3),  # metres: one sub-step at full speed, three
        transition_statistics=stumble_shares,
        paper_columns=_paper_columns(),
        plot_dims=(0, 1),
        draw_world=draw_world,
    )


SPEC = _spec()
