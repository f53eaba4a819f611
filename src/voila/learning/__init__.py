"""Learned POMDP models (the paper's "POMDP Model Learning Approach").

From a task-agnostic offline dataset (:mod:`voila.learning.data`), learn

- f_T(s, a, omega_T): a transition sampler, a conditional diffusion model (v-prediction, cosine
  schedule, DDIM sampler; :mod:`~voila.learning.diffusion`) distilled into one MLP pass
  (:mod:`~voila.learning.distill`);
- f_Z(s', a, omega_Z): the same for observations (in the latent of a conditional conv
  autoencoder for images, :mod:`~voila.learning.autoencoder`);
- l(s', a, o): a contrastive (InfoNCE) likelihood, particle weights exp(l / lambda)
  (:mod:`~voila.learning.likelihood`);

packaged as a :class:`~voila.pomdp.WorldModel` (:mod:`~voila.learning.world_model`).
"""

from voila.learning.config import FAST, PAPER, PROFILES, ComponentConfig, TrainConfig
from voila.learning.data import Dataset, collect, collect_problem, load_dataset, save_dataset
from voila.learning.io import CorruptFileError
from voila.learning.training import train_world_model
from voila.learning.world_model import LearnedWorldModel, load_world_model

__all__ = [
    "FAST",
    "PAPER",
    "PROFILES",
    "ComponentConfig",
    "CorruptFileError",
    "Dataset",
    "LearnedWorldModel",
    "TrainConfig",
    "collect",
    "collect_problem",
    "load_dataset",
    "load_world_model",
    "save_dataset",
    "train_world_model",
]
