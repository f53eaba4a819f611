"""Problems as plug-ins: one :class:`ProblemSpec` per problem, registered once, read by every layer.

A problem's file (``voila/envs/NAME.py``) builds its :class:`ProblemSpec`; :data:`REGISTRY` maps
the problem's name to that spec, and :func:`register` adds one at run time (a user's simulator,
the tests' toy problem). Collection, training, assess, bench, evaluate, experiment, the
Gymnasium registration, plots and the demo take a spec (through :func:`make` or :func:`spec`)
and never name a problem.

``make(name, split=..., **task_options)`` gives a :class:`Problem`: the task, the simulator the
robot lives in (the split's world variant, e.g. a "reality" world), the reference model the
agent is given as "true" (always the spec's ``reference_world``, never the reality variant),
and the split's distribution of true start states (the agent's b_0 is the task's, whatever the
split).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from voila.belief import ParticleBelief
from voila.options import check_kinds
from voila.pomdp import Task, WorldModel, check_view

STATE_KINDS = ("continuous", "angle", "static", "parameter", "categorical")
"""What a state dimension is, as learned models and the filter treat it:

- ``continuous``: learned as s' = s + f_T(...); jittered by the filter's roughening;
- ``angle``: radians, a continuous dimension wrapped into [-pi, pi) after every change;
- ``static``: constant within an episode (a wall configuration, one of a few asset locations):
  copied by learned transition models, never jittered;
- ``parameter``: an unknown continuous constant (a box position the sensor refines): copied by
  learned transition models like a static one, and jittered by the filter after resampling
  (``FilterConfig.parameter_jitter``), so that its belief can still move once it has collapsed;
- ``categorical``: integer-valued (a mode, a floor id): learned f_T's output rounded, never jittered.
"""
OBS_DTYPES = ("float32", "uint8")  # vector readings; uint8 images laid out [C, H, W]


@dataclass(frozen=True)
class Split:
    """A named part of a problem: the world the robot lives in and where its episodes start."""

    description: str  # what the split is, for tables and logs
    world: str = "default"  # the world variant the robot lives in (a key of ProblemSpec.world_variants)
    start_options: Mapping[str, Any] = field(default_factory=dict)  # options of ProblemSpec.sample_start
    episodes: int | None = None  # test runs of this split in `voila experiment` (None: the experiment's count)


@dataclass(frozen=True)
class ProblemSpec:
    """Everything that differs between problems; see the module docstring.

    ``make_world(**world_options) -> WorldModel`` builds the simulator's true model,
    ``make_task(**task_options) -> Task`` the task; ``sample_start(task, n, generator, device,
    **start_options) -> [n, S]`` draws a split's true start states (None: the task's b_0).
    """

    name: str  # registry name, e.g. "my-problem"
    env_id: str  # Gymnasium id of the simulator
    make_world: Callable[..., WorldModel]  # world options -> the simulator's true WorldModel
    make_task: Callable[..., Task]  # task options -> the Task
    state_kinds: tuple[str, ...]  # one of STATE_KINDS per state dimension, in the state vector's order
    null_action: int  # the action with which reset's observation o_0 is taken
    observation_view: tuple[tuple[float, ...], ...] | None = None  # rows of a matrix V [F, S] (:func:`linear_view`): the learned f_Z, mu and l see V s', what observations depend on, in the coordinates they depend on most simply (None: all of s')
    action_names: tuple[str, ...] = ()  # a short name per action, for tables (empty: the ids)
    obs_dtype: str = "float32"  # "float32" (vector readings) or "uint8" (images [C, H, W])
    observation_names: tuple[str, ...] = ()  # a short name per reading of a vector observation, for tables (empty: the indices)
    world_variants: Mapping[str, Mapping[str, Any]] = field(default_factory=lambda: {"default": {}})  # name -> world options
    reference_world: str = "default"  # the variant whose true model the agent is given ("true" model)
    sample_start: Callable[..., torch.Tensor] | None = None  # a split's true start states; None: b_0
    splits: Mapping[str, Split] = field(default_factory=lambda: {"default": Split("b_0, in the world")})
    data_split: str = "default"  # the split offline data is collected in
    eval_splits: tuple[str, ...] = ("default",)  # the splits `voila experiment` evaluates, in table order
    task_variants: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # name -> task options (same world)
    collect_envs: int = 256  # parallel random-policy episodes while collecting
    collect_episode_length: int | None = None  # steps per collected episode (None: the task's max_steps)
    planner_options: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)  # planner -> config fields
    filter_options: Mapping[str, Any] = field(default_factory=dict)  # FilterConfig fields other than lam
    learned_lam: float = 1.0  # lambda of a learned model's weights exp(l / lambda) in filter and planner (the paper's problem-dependent temperature); the true model's exact likelihood keeps 1
    train_override: Mapping[str, Any] = field(default_factory=dict)  # TrainConfig fields merged into every training profile; under a profile's name (e.g. "fast") into that one alone
    rsac_options: Mapping[str, Any] = field(default_factory=dict)  # RSACConfig fields of `voila baseline rsac` (the paper authors' per-problem settings)
    vts_training_states: Callable[[str, int, int, torch.Generator], torch.Tensor] | None = None  # (network "discriminator" (Z, P) or "generator" (G), step of its phase, n, generator) -> [n, S]: the states of `voila baseline vts --regime reference` (None: that regime is unavailable)
    vts_rollout_value: Callable[[Task, torch.Tensor, torch.Tensor, torch.Tensor], float] | None = None  # (task, s [S] drawn by weight, particles [N, S], weights [N]) -> VTS's heuristic value of a belief node (None: no VTS agent)
    vts_state_bounds: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # (low, high) per state dimension that VTS's proposer samples are clamped into (None: not clamped)
    assess_radii: tuple[float, ...] = (0.1,)  # distances (state units) of `voila assess`'s neighbour checks
    held_moves: Callable[[WorldModel], Mapping[str, tuple[torch.Tensor, torch.Tensor]]] | None = None  # world -> name -> (states [M, S], actions [M]) a wall holds in place, for assess's leak check
    transition_statistics: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], Mapping[str, float]] | None = None  # (states [M, S], actions [M], next_states [M, S]) -> named statistics, learned f_T against the simulator in assess
    observation_twin: Callable[[torch.Tensor], torch.Tensor] | None = None  # states [M, S] -> states no observation tells apart from them (where the simulator's likelihood agrees), for assess's likelihood calibration
    paper_columns: Mapping[str, Mapping[str, Mapping[str, Any]]] = field(default_factory=dict)  # split -> column -> row
    plot_dims: tuple[int, int] = (0, 1)  # the state dimensions drawn as (x, y) in belief figures
    plot_more_dims: tuple[tuple[int, int, str], ...] = ()  # further (x dim, y dim, label) whose particles belief figures draw in the same axes (TargetFinding: the asset, the box centres)
    draw_observation: Callable[[Any, Problem, Sequence[float], Sequence[float]], None] | None = None  # (axis, problem, s_t, o_t): draws o_t as seen from the true state on a belief panel (TargetFinding: the lidar's rays)
    draw_world: Callable[[Any, Problem], None] | None = None  # draws the world on a matplotlib axis (labelled artists enter the legend)
    belief_caption: Callable[[Problem, torch.Tensor, torch.Tensor], str] | None = None  # (problem, particles [N, S], weights [N]) -> a line under a belief panel
    optimum: str | None = None  # "module:function" of an exact bound analysis (`voila optimum`), if any
    planning_reference: str | None = None  # "module:function" of a pomdp_py port (`voila bench planner`)

    def __post_init__(self):
        bad = [k for k in self.state_kinds if k not in STATE_KINDS]
        if bad:
            raise ValueError(f"{self.name}: unknown state kinds {bad}; known: {', '.join(STATE_KINDS)}")
        if self.observation_view is not None:
            check_view(self.observation_view, len(self.state_kinds), f"{self.name}: observation_view")
        dims = len(self.state_kinds)
        for pair in ((*self.plot_dims, "plot_dims"), *self.plot_more_dims):
            if not all(0 <= d < dims for d in pair[:2]):
                raise ValueError(f"{self.name}: belief figures draw state dimensions 0..{dims - 1}, got {pair[:2]} "
                                 f"({pair[2]})")
        if not self.learned_lam > 0:
            raise ValueError(f"{self.name}: learned_lam must be > 0, got {self.learned_lam}")
        if self.obs_dtype not in OBS_DTYPES:
            raise ValueError(f"{self.name}: obs_dtype must be one of {OBS_DTYPES}, got {self.obs_dtype!r}")
        for name, split in self.splits.items():
            if split.world not in self.world_variants:
                raise ValueError(f"{self.name}: split {name!r} lives in the unknown world {split.world!r}; "
                                 f"world variants: {', '.join(self.world_variants)}")
        for name in (self.data_split, *self.eval_splits):
            if name not in self.splits:
                raise ValueError(f"{self.name}: unknown split {name!r}; splits: {', '.join(self.splits)}")
        if self.reference_world not in self.world_variants:
            raise ValueError(f"{self.name}: reference_world {self.reference_world!r} is not a world variant")

    def action_name(self, action: int) -> str:
        """The name of ``action`` (its id where the spec names none)."""
        return self.action_names[action] if self.action_names else str(action)

    @property
    def image(self) -> bool:
        """Whether observations are uint8 images ``[C, H, W]``."""
        return self.obs_dtype == "uint8"

    def world(self, variant: str = "default") -> WorldModel:
        """The simulator of world ``variant``."""
        if variant not in self.world_variants:
            raise KeyError(f"{self.name} has no world variant {variant!r}; variants: {', '.join(self.world_variants)}")
        return self.make_world(**self.world_variants[variant])


@dataclass(frozen=True)
class Problem:
    """One problem, ready to run: its task, the world the robot lives in, the model the agent gets."""

    spec: ProblemSpec  # the problem's description
    task: Task  # initial belief, reward, termination, discount
    simulator: WorldModel  # the world the robot lives in (the split's world variant)
    true_model: WorldModel  # the model the agent is given as "true" (the spec's reference world)
    split: str  # the split's name (a key of spec.splits)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def env_id(self) -> str:
        return self.spec.env_id

    @property
    def null_action(self) -> int:
        return self.spec.null_action

    @property
    def state_kinds(self) -> tuple[str, ...]:
        return self.spec.state_kinds

    def task_with(self, options: Mapping[str, Any]) -> Task:
        """The task with the fields ``options`` replaced (a planner's own view of it, e.g. a
        collision margin); unknown fields, or values of the wrong kind, raise
        errors naming the known fields."""
        if not options:
            return self.task
        known = [f.name for f in dataclasses.fields(self.task)]
        unknown = sorted(set(options) - set(known))
        if unknown:
            raise ValueError(f"{self.name}'s task ({type(self.task).__name__}) has no field {', '.join(unknown)}; "
                             f"its fields: {', '.join(known)}")
        check_kinds(self.task, dict(options))
        return dataclasses.replace(self.task, **options)

    def initial_belief(
        self, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> ParticleBelief:
        """The agent's b_0 as n equally weighted particles drawn from the task's initial distribution."""
        if n < 1:
            raise ValueError(f"the initial belief needs at least one particle, got n={n}")
        states = self.task.sample_initial_states(n, generator=generator, device=device)
        return ParticleBelief(states, state_kinds=self.state_kinds, prior=states)

    def sample_start_states(
        self, n: int, generator: torch.Generator | None = None, device: torch.device | str | None = None
    ) -> torch.Tensor:
        """True start states of this split's episodes: ``-> [n, S]`` (the task's b_0 unless the
        spec's ``sample_start`` says otherwise)."""
        if self.spec.sample_start is None:
            return self.task.sample_initial_states(n, generator=generator, device=device)
        options = self.spec.splits[self.split].start_options
        return self.spec.sample_start(self.task, n, generator, device, **options)


# name -> "module:attribute" of its ProblemSpec (imported on first use)
REGISTRY: dict[str, str | ProblemSpec] = {"floor-positioning": "voila.envs.floor_positioning:SPEC",
                                           "legged-navigation": "voila.envs.legged_navigation:SPEC",
                                           "target-finding": "voila.envs.target_finding:SPEC"}
DEFAULT_PROBLEM = "floor-positioning"  # the problem of `voila demo` and of the commands' defaults


def register(problem_spec: ProblemSpec, replace: bool = False) -> None:
    """Add ``problem_spec`` to the registry (and its Gymnasium id); ``replace`` allows a new
    spec under a known name."""
    if problem_spec.name in REGISTRY and not replace:
        raise ValueError(f"a problem called {problem_spec.name!r} is registered already; pass replace=True")
    REGISTRY[problem_spec.name] = problem_spec
    from voila.envs.gym_env import register_env

    register_env(problem_spec)


def problems() -> list[str]:
    """The names ``voila.make`` knows."""
    return sorted(REGISTRY)


def spec(name: str) -> ProblemSpec:
    """The :class:`ProblemSpec` called ``name``; unknown names raise ``KeyError`` listing the known ones."""
    if name not in REGISTRY:
        raise KeyError(f"unknown problem {name!r}; known problems: {', '.join(problems())}")
    entry = REGISTRY[name]
    if isinstance(entry, str):
        entry = load_reference(entry)
        REGISTRY[name] = entry
    return entry


def load_reference(reference: str) -> Any:
    """The object a ``"module:attribute"`` string names."""
    module, _, attribute = reference.partition(":")
    return getattr(importlib.import_module(module), attribute)


def make(name: str, split: str | None = None, world: str | None = None, **task_options) -> Problem:
    """The problem called ``name`` in ``split`` (default: the spec's first evaluation split);
    ``world`` overrides the split's world variant; ``task_options`` build a task variant (other
    goals, rewards). Unknown names, splits, worlds and options raise errors naming the known ones.
    """
    problem_spec = spec(name)
    split = problem_spec.eval_splits[0] if split is None else split
    if split not in problem_spec.splits:
        raise KeyError(f"{name} has no split {split!r}; splits: {', '.join(problem_spec.splits)}")
    try:
        task = problem_spec.make_task(**task_options)
    except TypeError as error:
        raise TypeError(f"bad task option for {name!r}: {error}") from error
    variant = world or problem_spec.splits[split].world
    simulator = problem_spec.world(variant)
    reference = simulator if variant == problem_spec.reference_world else problem_spec.world(problem_spec.reference_world)
    return Problem(spec=problem_spec, task=task, simulator=simulator, true_model=reference, split=split)
