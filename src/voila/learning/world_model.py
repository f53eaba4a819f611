"""The learned world model (f_T, f_Z, l) behind :class:`voila.pomdp.WorldModel`, and its files.

Parameterisation (all learned in normalised units, de-normalised in float32 or wider):
- transitions: ``s'_d = s_d + delta_d`` on the X non-static dimensions d, ``delta = f_T(s, a,
  omega_T)``, omega_T ~ N(0, I_X); what each dimension is comes from ``model.json``'s
  ``state_kinds`` (see :class:`StateLayout`): static dimensions are copied, angles learn the
  wrapped delta and are wrapped, categorical ones are rounded. The residual is added in the
  input states' dtype (float32 or float64), never in bfloat16;
- observations: ``o = f_Z(s', a, omega_Z)`` for vector observations; for images the latent
  ``z = f_Z(s', a, omega_Z)`` of the autoencoder (``autoencoder.py``), decoded ``o = D(a, z)`` to
  uint8 only where an image is asked for (``sample_observations``: pictures, assess);
- likelihood: ``l(s', a, x)`` on the latent observation x (o itself for vectors, z = E(a, o) for
  images); particle weights ``exp(l / lambda)``.

Planner and filter stay consistent on images through the latent members of
:class:`~voila.pomdp.WorldModel`: the planner's tree stores the z that ``sample_latents`` draws
(64 floats per branch, not a 3 KB image) and scores candidates with ``latent_log_likelihood``;
the filter encodes each real image once (``encode_observations``, E depends on the image and the
action alone) and scores its particles with the same ``latent_log_likelihood``.

A model directory holds ``model.json`` (dimensions, state kinds, observation dtype, problem,
training config, dataset header) and one ``NAME.safetensors`` + ``NAME.json`` per component
(``transition_diffusion``, ``transition_distilled``, ``observation_diffusion``,
``observation_distilled``, ``likelihood``, ``autoencoder`` for images). :func:`load_world_model`
rebuilds the modules from the JSON and loads the weights strictly (sha256, shapes and finiteness
checked; a damaged file is named with the ``voila train`` command that retrains it).
"""

from __future__ import annotations

import json
import math
import shlex
from pathlib import Path

import torch
from torch import nn

from voila.belief import wrap_angle
from voila.learning.autoencoder import ConvObservationAutoencoder, to_uint8
from voila.learning.diffusion import DiffusionSampler
from voila.learning.distill import DistilledSampler
from voila.learning.io import CorruptFileError, read_json
from voila.learning.likelihood import LikelihoodModel
from voila.learning.regression import MeanRegressor
from voila.learning.trainer import component_done, load_component
from voila.pomdp import WorldModel, check_actions, check_observations, check_states, check_view
from voila.problems import STATE_KINDS

CONSTANT_KINDS = ("static", "parameter")  # state kinds f_T copies unchanged

MODEL_FORMAT = "voila-learned-world-model"
MODEL_VERSION = 1
COMPONENTS = ("transition_diffusion", "transition_distilled", "observation_diffusion", "observation_distilled",
              "likelihood")
# Rows x hidden width of one network call on CPU (2048 rows of a 1024-wide MLP); larger batches
# run in chunks. A bigger call allocates activations above glibc's mmap threshold, which are
# mapped and page-faulted in afresh on every call: at 16384 rows the paper-size f_T ran at a
# quarter of its 4096-row speed in bfloat16 (`voila bench samplers`, 2 threads), and 2048-row
# chunks beat 4096-row ones for f_T, f_Z and l alike.
CPU_CALL_ELEMENTS = 1 << 21


class StateLayout:
    """What f_T does with each state dimension, one of :data:`voila.problems.STATE_KINDS` each.

    f_T predicts ``delta [B, X]`` for the X non-static dimensions (``dynamic``, in state order):
    - ``continuous``: ``s'_d = s_d + delta_d``, delta learned as ``s'_d - s_d``;
    - ``angle``: the wrapped delta ``wrap_angle(s'_d - s_d)`` is learned, and
      ``s'_d = wrap_angle(s_d + delta_d)`` lies in [-pi, pi);
    - ``categorical``: learned like ``continuous``, then ``s'_d`` is rounded to the nearest
      integer (halves to even);
    - ``static``: not predicted; ``s'_d = s_d`` exactly (bitwise), so it never drifts.
    """

    def __init__(self, kinds: tuple[str, ...]):
        unknown = sorted(set(kinds) - set(STATE_KINDS))
        if unknown:
            raise ValueError(f"unknown state kinds {unknown}; known: {', '.join(STATE_KINDS)}")
        self.kinds = tuple(kinds)
        self.dynamic = [d for d, k in enumerate(self.kinds) if k not in CONSTANT_KINDS]  # the X dims f_T predicts
        if not self.dynamic:
            raise ValueError("every state dimension is static: there is no transition to learn")
        # positions within delta [B, X] of the angle dims, and state dims to round
        self.angles = [i for i, d in enumerate(self.dynamic) if self.kinds[d] == "angle"]
        self.categorical = [d for d, k in enumerate(self.kinds) if k == "categorical"]
        self._index: dict[torch.device, tuple[torch.Tensor, ...]] = {}

    @property
    def x_dim(self) -> int:
        """X, the number of non-static dimensions (f_T's output width)."""
        return len(self.dynamic)

    def _indices(self, device: torch.device) -> tuple[torch.Tensor, ...]:
        if device not in self._index:
            self._index[device] = tuple(torch.tensor(i, dtype=torch.int64, device=device)
                                        for i in (self.dynamic, self.angles, self.categorical))
        return self._index[device]

    def delta(self, states: torch.Tensor, next_states: torch.Tensor) -> torch.Tensor:
        """f_T's target: ``[B, S], [B, S] -> [B, X]`` (angles wrapped into [-pi, pi))."""
        dynamic, angles, _ = self._indices(states.device)
        delta = next_states[:, dynamic] - states[:, dynamic]
        if self.angles:
            delta[:, angles] = wrap_angle(delta[:, angles])
        return delta

    def step(self, states: torch.Tensor, delta: torch.Tensor) -> torch.Tensor:
        """s' from s and f_T's ``delta``: ``[B, S], [B, X] -> [B, S]`` in the states' dtype."""
        dynamic, angles, categorical = self._indices(states.device)
        moved = states[:, dynamic] + delta.to(states.dtype)
        if self.angles:
            moved[:, angles] = wrap_angle(moved[:, angles])
        out = states.clone()
        out[:, dynamic] = moved
        if self.categorical:
            out[:, categorical] = out[:, categorical].round()
        return out


def model_state_kinds(meta: dict) -> tuple[str, ...]:
    """``meta["state_kinds"]``; all ``"continuous"`` for models trained before it was recorded."""
    S = int(meta["state_dim"])
    kinds = tuple(meta.get("state_kinds") or ("continuous",) * S)
    if len(kinds) != S:
        raise CorruptFileError(f"the model description has {len(kinds)} state kinds for {S} state dimensions")
    return kinds


def is_image(meta: dict) -> bool:
    """Whether a model description (``model.json``) is of uint8 image observations ``[C, H, W]``:
    its ``obs_dtype`` (the dataset header's) is ``"uint8"``; absent: float32 vectors."""
    return meta.get("obs_dtype", "float32") == "uint8"


def model_observation_view(meta: dict) -> torch.Tensor | None:
    """The view V ``[F, S]`` (float32) whose V s' f_Z, mu and l see: ``meta["observation_view"]``, or
    the selection of ``meta["observed_dims"]`` (descriptions written before views); None where the
    dataset declared neither (they see all of s')."""
    S = int(meta["state_dim"])
    view = meta.get("observation_view")
    if view is None and meta.get("observed_dims") is not None:
        view = [[1.0 if d == int(k) else 0.0 for d in range(S)] for k in meta["observed_dims"]]
    if view is None:
        return None
    try:
        check_view(view, S, "the model description's observation_view")
    except (TypeError, ValueError) as error:
        raise CorruptFileError(str(error)) from None
    return torch.tensor(view, dtype=torch.float32)


def observation_view_dim(meta: dict) -> int:
    """F, the width of the state view the observation side sees (S where there is no view)."""
    view = model_observation_view(meta)
    return int(meta["state_dim"]) if view is None else view.shape[0]


def build_components(meta: dict, cfg) -> dict[str, nn.Module]:
    """Fresh (untrained) modules for a model description ``meta`` and a :class:`TrainConfig` ``cfg``.

    f_T and its teacher are conditioned on the whole state ``[S]`` and predict the ``X``
    non-static dimensions (:class:`StateLayout`); f_Z, mu and l see the view V s'
    (:func:`model_observation_view`), the autoencoder none of it.
    """
    S, A = int(meta["state_dim"]), int(meta["num_actions"])
    S_o = observation_view_dim(meta)
    x_t = StateLayout(model_state_kinds(meta)).x_dim
    obs_shape = tuple(meta["obs_shape"])
    image = is_image(meta)
    x_o = cfg.latent_dim if image else int(math.prod(obs_shape))
    c = {}
    td, tf = cfg.transition_diffusion, cfg.transition_distilled
    od, of, lc, ac = cfg.observation_diffusion, cfg.observation_distilled, cfg.likelihood, cfg.autoencoder
    ff = {"fourier": cfg.fourier_features, "fourier_scale": cfg.fourier_scale, "fourier_layout": cfg.fourier_layout}
    c["transition_diffusion"] = DiffusionSampler(S, x_t, A, td.width, td.num_layers, cfg.time_dim, **ff)
    c["transition_distilled"] = DistilledSampler(S, x_t, A, tf.width, tf.num_layers, **ff)
    if image:
        c["autoencoder"] = ConvObservationAutoencoder(obs_shape, A, cfg.latent_dim, ac.width, ac.num_layers)
    obs_fourier = cfg.fourier_features if cfg.observation_fourier_features is None else cfg.observation_fourier_features
    obs_scale = cfg.fourier_scale if cfg.observation_fourier_scale is None else cfg.observation_fourier_scale
    obs_layout = cfg.fourier_layout if cfg.observation_fourier_layout is None else cfg.observation_fourier_layout
    ff = {"fourier": obs_fourier, "fourier_scale": obs_scale, "fourier_layout": obs_layout}
    if cfg.observation_mean is not None:
        mc = cfg.observation_mean
        c["observation_mean"] = MeanRegressor(S_o, x_o, A, mc.width, mc.num_layers, **ff)
    c["observation_diffusion"] = DiffusionSampler(S_o, x_o, A, od.width, od.num_layers, cfg.time_dim, **ff)
    c["observation_distilled"] = DistilledSampler(S_o, x_o, A, of.width, of.num_layers, **ff)
    c["likelihood"] = LikelihoodModel(S_o, x_o, A, lc.width, lc.num_layers, residual=cfg.likelihood_residual,
                                      whiten=cfg.likelihood_whiten)
    c["likelihood"].set_observation_sampler(c["observation_distilled"], c.get("observation_mean"))
    return c


def planning_components(meta: dict) -> tuple[str, ...]:
    """The components planning loads (``load_world_model(..., diffusion=False)``) of a model
    described by ``meta`` (``model.json``): all but the diffusion teachers."""
    from voila.learning.config import TrainConfig

    return tuple(n for n in build_components(meta, TrainConfig.from_dict(meta["train_config"]))
                 if not n.endswith("_diffusion"))


def _cast_nets(components: dict[str, nn.Module], dtype: torch.dtype) -> None:
    """Put the MLP / conv weights in ``dtype``; normalisers and each MLP's output layer stay float32.

    bfloat16 keeps ~3 significant digits; in float32 output layers the sampled residuals and
    observations keep float32 resolution of their last affine map (a 2 m distance in bfloat16
    would be rounded to ~0.008 m, the size of a centimetre-scale sensor noise).
    """
    for m in components.values():
        for name in ("denoiser", "net"):
            if hasattr(m, name):
                mlp = getattr(m, name)
                mlp.to(dtype)
                mlp.body[-1].to(torch.float32)
        if isinstance(m, ConvObservationAutoencoder):
            for part in (m.conv, m.head, m.dec_mlp, m.deconv):
                part.to(dtype)


class LearnedWorldModel(WorldModel):
    """f_T, f_Z and l as a :class:`~voila.pomdp.WorldModel` (batched, on one device, float32 or bfloat16).

    ``sampler="distilled"`` (default) uses the one-step generators; ``"diffusion"`` the DDIM
    samplers with ``ode_steps`` steps (for assessment and benchmarks; needs the diffusion
    weights, loaded unless ``load_world_model(..., diffusion=False)``). Noise omega is drawn
    with ``generator`` (on the model's device). All nets run under ``torch.inference_mode``;
    returned tensors are ordinary tensors (safe to modify in place).
    """

    def __init__(self, components: dict[str, nn.Module], meta: dict, device: torch.device, dtype: torch.dtype,
                 sampler: str = "distilled", ode_steps: int = 25):
        if sampler not in ("distilled", "diffusion"):
            raise ValueError(f"sampler must be 'distilled' or 'diffusion', got {sampler!r}")
        if sampler == "diffusion" and "transition_diffusion" not in components:
            raise ValueError("the diffusion sampler needs the diffusion weights: load_world_model(..., diffusion=True)")
        self.components = components
        self.meta = meta
        self.state_dim = int(meta["state_dim"])
        self.obs_shape = tuple(meta["obs_shape"])
        self.num_actions = int(meta["num_actions"])
        self.image = is_image(meta)
        self.layout = StateLayout(model_state_kinds(meta))
        self.state_kinds = self.layout.kinds
        self.device, self.dtype = device, dtype
        self.sampler, self.ode_steps = sampler, int(ode_steps)
        self.f_T = components["transition_distilled"]
        self.f_Z = components["observation_distilled"]
        self.l = components["likelihood"]
        self.observation_mean = components.get("observation_mean")
        self.autoencoder = components.get("autoencoder")
        view = model_observation_view(meta)
        self._view = None if view is None else view.to(device)  # f_Z, mu and l condition on V s' (None: s' itself)

    def with_sampler(self, sampler: str, ode_steps: int | None = None) -> LearnedWorldModel:
        """The same weights with another sampler (``"distilled"`` or ``"diffusion"``)."""
        return LearnedWorldModel(self.components, self.meta, self.device, self.dtype, sampler,
                                 self.ode_steps if ode_steps is None else ode_steps)

    def _noise(self, n: int, dim: int, generator: torch.Generator | None) -> torch.Tensor:
        return torch.randn(n, dim, generator=generator, device=self.device)

    def _in_chunks(self, fn, width: int, *rows: torch.Tensor) -> torch.Tensor:
        """``fn(*rows)`` on row chunks of at most ``CPU_CALL_ELEMENTS / width`` rows on CPU (whole
        batches elsewhere), concatenated: ``rows`` are ``[B, ...]`` tensors, the result ``[B, ...]``."""
        n = rows[0].shape[0]
        step = n if self.device.type != "cpu" else max(1, CPU_CALL_ELEMENTS // width)
        if n <= step:
            return fn(*rows)
        return torch.cat([fn(*(r[i:i + step] for r in rows)) for i in range(0, n, step)])

    def _sample(self, kind: str, c: torch.Tensor, a: torch.Tensor, omega: torch.Tensor) -> torch.Tensor:
        """Normalised sample of the ``kind`` ("transition"/"observation") sampler: ``-> [B, D]`` (inference tensor)."""
        with torch.inference_mode():
            if self.sampler == "distilled":
                f = self.components[f"{kind}_distilled"]
                return self._in_chunks(lambda c, a, w: f.forward_normalized(f.cond_norm(c.to(torch.float32)), a, w),
                                       f.net.width, c, a, omega)
            d = self.components[f"{kind}_diffusion"]
            return self._in_chunks(
                lambda c, a, w: d.sample_normalized(d.cond_norm(c.to(torch.float32)), a, w, self.ode_steps),
                d.denoiser.width, c, a, omega)

    def sample_next_states(self, states: torch.Tensor, actions: torch.Tensor,
                           generator: torch.Generator | None = None) -> torch.Tensor:
        """s' = s + f_T(s, a, omega_T) on the non-static dimensions, static ones copied, angles
        wrapped, categorical ones rounded (:class:`StateLayout`): ``[B, S], [B] -> [B, S]`` in the
        states' dtype."""
        check_states(states, self.state_dim)
        check_actions(actions, self.num_actions, states.shape[0])
        omega = self._noise(states.shape[0], self.f_T.x_dim, generator)
        delta_n = self._sample("transition", states, actions, omega)
        delta = self.f_T.x_norm.inverse(delta_n)  # float32, outside inference mode -> ordinary tensor
        return self.layout.step(states, delta)

    def observed_states(self, states: torch.Tensor) -> torch.Tensor:
        """What the observation side sees of ``states [B, S]``, the view V s': ``-> [B, F]`` float32
        (``states`` themselves where there is no view)."""
        return states if self._view is None else states.to(torch.float32) @ self._view.T

    @property
    def latent_shape(self) -> tuple[int, ...]:
        """``(latent_dim,)`` for images (z), else ``obs_shape``."""
        return (self.f_Z.x_dim,) if self.image else self.obs_shape

    def encode_observations(self, observations: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """x = E(a, o) for images (uint8 ``[B, C, H, W] -> [B, latent_dim]`` float32; one image
        expanded over B rows is encoded once), else o unchanged."""
        batch = observations.shape[0] if isinstance(observations, torch.Tensor) and observations.ndim else 0
        check_observations(observations, self.obs_shape, batch)
        check_actions(actions, self.num_actions, batch)
        if not self.image:
            return observations
        if observations.dtype != torch.uint8:
            raise TypeError(f"this model's observations are uint8 images, got dtype {observations.dtype}")
        with torch.inference_mode():
            if observations.stride(0) == 0 and bool((actions == actions[:1]).all()):
                z = self.autoencoder.encode(actions[:1], observations[:1]).expand(observations.shape[0], -1)
            else:
                z = self._in_chunks(self.autoencoder.encode, self.autoencoder.width, actions, observations)
        return z.clone()

    def sample_latents(self, next_states: torch.Tensor, actions: torch.Tensor,
                       generator: torch.Generator | None = None) -> torch.Tensor:
        """f_Z's output in raw units: ``[B, S], [B] -> [B, *latent_shape]`` float32 (o, or the image latent z)."""
        check_states(next_states, self.state_dim, "next_states")
        check_actions(actions, self.num_actions, next_states.shape[0])
        omega = self._noise(next_states.shape[0], self.f_Z.x_dim, generator)
        observed = self.observed_states(next_states)
        x = self.f_Z.x_norm.inverse(self._sample("observation", observed, actions, omega))
        if self.observation_mean is not None:  # x = mu(s', a) + f_Z(s', a, omega_Z)
            with torch.inference_mode():
                mu = self._in_chunks(self.observation_mean, self.observation_mean.net.width, observed, actions)
            x = x + mu
        return x.reshape(-1, *self.latent_shape)

    def sample_observations(self, next_states: torch.Tensor, actions: torch.Tensor,
                            generator: torch.Generator | None = None) -> torch.Tensor:
        """o ~ f_Z(s', a, omega_Z): ``[B, S], [B] -> [B, *obs_shape]`` (float32, or uint8 images
        ``[B, C, H, W]`` decoded from z by D)."""
        x = self.sample_latents(next_states, actions, generator)
        if not self.image:
            return x
        with torch.inference_mode():
            img = to_uint8(self._in_chunks(self.autoencoder.decode, self.autoencoder.width, actions, x))
        return img.clone()

    def latent_log_likelihood(self, next_states: torch.Tensor, actions: torch.Tensor,
                              latents: torch.Tensor) -> torch.Tensor:
        """l(s', a, x): ``[B, S], [B], [B, *latent_shape] -> [B]`` float32 (unnormalised log-likelihood)."""
        check_states(next_states, self.state_dim, "next_states")
        check_actions(actions, self.num_actions, next_states.shape[0])
        if self.image and isinstance(latents, torch.Tensor) and latents.dtype == torch.uint8:
            raise TypeError(f"latents are float {list(self.latent_shape)}; encode uint8 images first "
                            "(encode_observations), or score them with log_likelihood")
        check_observations(latents, self.latent_shape, next_states.shape[0], "latents")
        with torch.inference_mode():
            out = self._in_chunks(self.l, self.l.net.width, self.observed_states(next_states), actions,
                                  latents.reshape(latents.shape[0], -1))
        return out.clone()

    def likelihood_context(self, next_states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """The residual likelihood's mu(s', a) (f_Z's noise-free output plus the observation mean,
        :meth:`LikelihoodModel.mu`), two of l's three networks: ``[B, S], [B] -> [B, X]`` float32
        (``[B, 0]`` for a plain l, which has no per-state part)."""
        check_states(next_states, self.state_dim, "next_states")
        check_actions(actions, self.num_actions, next_states.shape[0])
        if not self.l.residual:
            return super().likelihood_context(next_states, actions)
        with torch.inference_mode():
            mu = self._in_chunks(self.l.mu, self.f_Z.net.width, self.observed_states(next_states), actions)
        return mu.clone()

    def context_log_likelihood(self, next_states: torch.Tensor, actions: torch.Tensor, latents: torch.Tensor,
                               context: torch.Tensor) -> torch.Tensor:
        """l(s', a, x) with mu(s', a) = ``context [B, X]`` from :meth:`likelihood_context`:
        ``[B, S], [B], [B, *latent_shape], [B, X] -> [B]`` float32 (the same values as
        :meth:`latent_log_likelihood`, without running f_Z and mu again)."""
        if not self.l.residual:
            return self.latent_log_likelihood(next_states, actions, latents)
        check_states(next_states, self.state_dim, "next_states")
        check_actions(actions, self.num_actions, next_states.shape[0])
        check_observations(latents, self.latent_shape, next_states.shape[0], "latents")
        if context.shape != (next_states.shape[0], self.l.obs_dim):
            raise ValueError(f"context must be [{next_states.shape[0]}, {self.l.obs_dim}] (likelihood_context), "
                             f"got {list(context.shape)}")
        with torch.inference_mode():
            out = self._in_chunks(self.l, self.l.net.width, self.observed_states(next_states), actions,
                                  latents.reshape(latents.shape[0], -1), context)
        return out.clone()

    def log_likelihood(self, next_states: torch.Tensor, actions: torch.Tensor,
                       observations: torch.Tensor) -> torch.Tensor:
        """l(s', a, E(a, o)): ``[B, S], [B], [B, *obs_shape] -> [B]`` float32 (unnormalised log-likelihood)."""
        check_observations(observations, self.obs_shape, next_states.shape[0])
        return self.latent_log_likelihood(next_states, actions, self.encode_observations(observations, actions))

    def __repr__(self) -> str:
        return (f"LearnedWorldModel(problem={self.meta.get('problem')!r}, state_dim={self.state_dim}, "
                f"obs_shape={self.obs_shape}, num_actions={self.num_actions}, sampler={self.sampler!r}, "
                f"device={self.device}, dtype={self.dtype})")


def read_model_meta(directory: str | Path) -> dict:
    """``model.json`` of a model directory, checked."""
    directory = Path(directory)
    if not directory.is_dir():
        raise FileNotFoundError(f"{directory} is not a model directory; train one with `voila train`")
    meta = read_json(directory / "model.json")
    if meta.get("format") != MODEL_FORMAT:
        raise CorruptFileError(f"{directory}/model.json is not a {MODEL_FORMAT} description")
    if meta.get("version") != MODEL_VERSION:
        raise CorruptFileError(f"{directory}/model.json has version {meta.get('version')}, expected {MODEL_VERSION}")
    return meta


def _changes(config: dict, base: dict) -> dict:
    """The entries of ``config`` that differ from ``base`` (nested dicts compared entry by entry)."""
    out = {}
    for key, value in config.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            inner = _changes(value, base[key])
            if inner:
                out[key] = inner
        elif base.get(key) != value:
            out[key] = value
    return out


def train_command(meta: dict, directory: str | Path) -> str:
    """The ``voila train`` command that trains the model ``meta`` (its ``model.json``) into
    ``directory``: its dataset, profile and seed, and as ``--override`` what its config changes
    from that profile (with the problem's own training settings)."""
    from voila.learning.config import PROFILES, profile_config
    from voila.problems import REGISTRY, spec

    config = meta["train_config"]
    profile = str(config["profile"]).split("+")[0]
    words = ["voila", "train", meta["problem"], "--data", meta.get("dataset_dir") or "DATA_DIR", "--out",
             str(directory), "--profile", profile, "--seed", str(config["seed"])]
    if profile in PROFILES:
        problem_override = spec(meta["problem"]).train_override if meta["problem"] in REGISTRY else None
        changes = _changes(config, profile_config(profile, config["seed"], problem_override).to_dict())
        changes.pop("profile", None)
        if changes:
            words += ["--override", json.dumps(changes, sort_keys=True)]
    return shlex.join(words)


def load_world_model(directory: str | Path, device: str | torch.device = "cpu", dtype: str | torch.dtype = "float32",
                     diffusion: bool = False, sampler: str = "distilled", ode_steps: int = 25) -> LearnedWorldModel:
    """The learned :class:`LearnedWorldModel` in ``directory`` (written by ``voila train``).

    ``dtype``: ``"float32"`` or ``"bfloat16"`` (network weights and matmuls in bfloat16; inputs
    are normalised and outputs de-normalised and added in float32). ``diffusion``: also load the
    diffusion samplers (needed for ``sampler="diffusion"``).
    """
    from voila.learning.config import TrainConfig

    directory = Path(directory)
    meta = read_model_meta(directory)
    dtype = {"float32": torch.float32, "bfloat16": torch.bfloat16}.get(dtype, dtype) if isinstance(dtype, str) else dtype
    if dtype not in (torch.float32, torch.bfloat16):
        raise ValueError(f"dtype must be float32 or bfloat16, got {dtype}")
    device = torch.device(device)
    cfg = TrainConfig.from_dict(meta["train_config"])
    components = build_components(meta, cfg)
    diffusion = diffusion or sampler == "diffusion"
    wanted = [n for n in components if diffusion or not n.endswith("_diffusion")]
    retrain = train_command(meta, directory)
    for name in wanted:
        if not component_done(directory, name):
            raise FileNotFoundError(f"{directory} lacks the trained component {name!r} "
                                    f"(is training finished? resume it with `{retrain}`)")
        files = shlex.join([str(directory / f"{name}.safetensors"), str(directory / f"{name}.json")])
        load_component(directory, name, components[name], fix=f"retrain it: `rm {files} && {retrain}`")
    components = {n: components[n].to(device).eval().requires_grad_(False) for n in wanted}
    if "likelihood" in components:
        components["likelihood"].set_observation_sampler(components["observation_distilled"],
                                                          components.get("observation_mean"))
    if dtype != torch.float32:
        _cast_nets(components, dtype)
    return LearnedWorldModel(components, meta, device, dtype, sampler=sampler, ode_steps=ode_steps)
