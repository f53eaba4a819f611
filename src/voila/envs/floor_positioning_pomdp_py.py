"""FloorPositioning written for pomdp_py: the reference problem of ``voila bench planner``.

A scalar pure-Python port of :mod:`voila.envs.floor_positioning` (same walls, goals, rewards and
observation noise) as pomdp_py model classes, so that pomdp_py's POMCP (a Cython implementation;
``pip install voila[bench]``) plans the same problem as VOPP. The one difference is how an
episode ends: the batched task drops a simulation whose next state is terminal, while here
reaching the true goal leads to an absorbing terminal state (``done``) worth 0 from then on.
``tests/test_pomdp_py_port.py`` checks the port against the batched model: the benchmark's
speed ratio rests on both planners solving the same problem.

The spec's ``planning_reference`` names :func:`pomdp_py_model`; pomdp_py is passed in rather than
imported here, so this module imports without the benchmark extra.
"""

from __future__ import annotations

import math
import random

from voila.envs import floor_positioning as fp


def pomdp_py_model(pomdp_py, task: fp.FloorPositioningTask):
    """FloorPositioning as pomdp_py model classes for ``task``: returns ``(make_agent, transition)``.

    ``make_agent(particles)`` builds a ``pomdp_py.Agent`` whose belief is ``pomdp_py.Particles``
    of the states in ``particles`` (a list of ``[x, y]``), with a uniformly random rollout policy;
    ``transition`` is the agents' shared transition model, whose ``steps`` counts its calls (the
    simulation steps of a search). The observation model also gives ``mean(next_state)`` (the
    noise-free readings) and ``log_probability(observation, next_state, action)``.
    """

    class State(pomdp_py.State):
        def __init__(self, x: float, y: float, done: bool = False):
            self.x, self.y, self.done = x, y, done

        def __deepcopy__(self, memo):  # immutable: POMCP deep-copies the root belief
            return self

        def __hash__(self):
            return hash((self.x, self.y, self.done))

        def __eq__(self, other):
            return isinstance(other, State) and (self.x, self.y, self.done) == (other.x, other.y, other.done)

        def __repr__(self):
            return f"State({self.x}, {self.y}, done={self.done})"

    class Action(pomdp_py.Action):
        def __init__(self, k: int):
            self.k = k
            self.dx, self.dy = fp.STEP * ((k % 3) - 1), fp.STEP * ((k // 3) - 1)

        def __hash__(self):
            return self.k

        def __eq__(self, other):
            return isinstance(other, Action) and self.k == other.k

        def __repr__(self):
            return f"Action({self.k})"

    class Observation(pomdp_py.Observation):
        def __init__(self, readings: tuple[float, ...]):
            self.readings = readings

        def __hash__(self):
            return hash(self.readings)

        def __eq__(self, other):
            return isinstance(other, Observation) and self.readings == other.readings

    actions = [Action(k) for k in range(fp.NUM_ACTIONS)]

    def in_goal(x: float, y: float, lower: bool, goals) -> bool:
        gx, gy = goals[0] if lower else goals[1]
        return (x - gx) ** 2 + (y - gy) ** 2 + fp.GOAL_EPS <= fp.GOAL_RADIUS_SQ

    def move(s: State, a: Action) -> tuple[float, float]:
        nx, ny = s.x + a.dx, s.y + a.dy
        mid = fp.MIDDLE_WALL_Y
        blocked = nx < 0 or nx > fp.ARENA_WIDTH or ny < 0 or ny > fp.ARENA_HEIGHT
        blocked = blocked or (s.y <= mid < ny) or (ny < mid <= s.y)
        for wx, lo, hi in fp.SHORT_WALLS:
            crosses = (s.x <= wx < nx) or (nx < wx <= s.x)
            if crosses and (lo < s.y < hi or lo < ny < hi):
                blocked = True
        if blocked and not in_goal(nx, ny, s.y <= mid, fp.TRUE_GOALS):  # the world's goals are never blocked
            return s.x, s.y
        return nx, ny

    class TransitionModel(pomdp_py.TransitionModel):
        """Deterministic moves; counts its calls (the simulation steps)."""

        def __init__(self):
            self.steps = 0

        def sample(self, state, action):
            self.steps += 1
            if state.done:
                return state
            x, y = move(state, action)
            return State(x, y, in_goal(x, y, y <= fp.MIDDLE_WALL_Y, task.true_goals))

    def readings(x: float, y: float) -> tuple[float, float, float, float]:
        left, right = x, fp.ARENA_WIDTH - x
        for wx, lo, hi in fp.SHORT_WALLS:
            if lo < y < hi:
                if x > wx:
                    left = min(left, x - wx)
                if x < wx:
                    right = min(right, wx - x)
        down, up = y, fp.ARENA_HEIGHT - y
        if 0 < x < fp.ARENA_WIDTH:
            if y > fp.MIDDLE_WALL_Y:
                down = min(down, y - fp.MIDDLE_WALL_Y)
            if y < fp.MIDDLE_WALL_Y:
                up = min(up, fp.MIDDLE_WALL_Y - y)
        return left, down, right, up

    log_normaliser = 4 * math.log(fp.OBS_STD * math.sqrt(2 * math.pi))

    class ObservationModel(pomdp_py.ObservationModel):
        """The four readings [left, down, right, up] with N(0, OBS_STD^2) noise each."""

        def mean(self, next_state):
            return readings(next_state.x, next_state.y)

        def sample(self, next_state, action):
            return Observation(tuple(r + random.gauss(0.0, fp.OBS_STD) for r in self.mean(next_state)))

        def log_probability(self, observation, next_state, action):
            z = [(o - m) / fp.OBS_STD for o, m in zip(observation.readings, self.mean(next_state))]
            return -0.5 * sum(v * v for v in z) - log_normaliser

        def probability(self, observation, next_state, action):
            return math.exp(self.log_probability(observation, next_state, action))

    class RewardModel(pomdp_py.RewardModel):
        def sample(self, state, action, next_state):
            if state.done:
                return 0.0
            if next_state.done:
                return task.goal_reward
            lower = state.y <= fp.MIDDLE_WALL_Y
            ax, ay = state.x + action.dx, state.y + action.dy
            entered = in_goal(ax, ay, lower, task.false_goals)
            entered = entered and not in_goal(state.x, state.y, lower, task.false_goals)
            return task.step_reward + (task.false_goal_reward if entered else 0.0)

    class PolicyModel(pomdp_py.RolloutPolicy):
        def sample(self, state):
            return random.choice(actions)

        def get_all_actions(self, state=None, history=None):
            return actions

        def rollout(self, state, history=None):
            return random.choice(actions)

    transition = TransitionModel()

    def make_agent(particles: list[list[float]]):
        belief = pomdp_py.Particles([State(x, y) for x, y in particles])
        return pomdp_py.Agent(belief, PolicyModel(), transition, ObservationModel(), RewardModel())

    return make_agent, transition
