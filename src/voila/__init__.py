"""VOiLA: vectorized online POMDP planning with learned diffusion models.

The public API: problems (``make``, ``problems``, ``register`` a ``ProblemSpec``), the interfaces (``WorldModel``, ``Task``,
``ParticleBelief``, ``Planner``), planners and the online loop (``run_episode``).
"""

from voila.agent import EpisodeResult, StepRecord, run_episode
from voila.belief import FilterConfig, ParticleBelief, systematic_resample
from voila.envs.gym_env import register_envs
from voila.learning import load_world_model
from voila.planning import VOPP, GreedyConfig, GreedyPlanner, Planner, VOPPConfig, make_planner
from voila.pomdp import Task, WorldModel, unchecked
from voila.problems import Problem, ProblemSpec, Split, make, problems, register

register_envs()

__all__ = [
    "EpisodeResult",
    "FilterConfig",
    "GreedyConfig",
    "GreedyPlanner",
    "ParticleBelief",
    "Planner",
    "Problem",
    "ProblemSpec",
    "Split",
    "StepRecord",
    "Task",
    "VOPP",
    "VOPPConfig",
    "WorldModel",
    "load_world_model",
    "make",
    "make_planner",
    "problems",
    "register",
    "run_episode",
    "systematic_resample",
    "unchecked",
]
