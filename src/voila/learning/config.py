"""Training configurations: one :class:`ComponentConfig` per learned network, two profiles.

- ``PAPER``: the paper's network sizes (transition denoiser 5 x 1024, observation denoiser
  5 x 512, distilled samplers 4 x 1024, likelihood 3 x 256, conv autoencoder with a 2 x 512 MLP
  to a 64-D latent). Schedules: 6,000 steps per denoiser, 4,000 per distilled sampler at a
  higher learning rate (1e-3), 300 likelihood steps of B = 256 (65,536 InfoNCE pairs each);
  bfloat16 autocast for the MLPs where bfloat16 is fast on the training device (``amp="auto"``:
  AMX CPUs, bfloat16 GPUs; elsewhere float32, since on an AVX2 CPU autocast makes a step of the
  5 x 1024 denoiser ~25x slower).
- ``FAST``: small networks (4 x 256 samplers, 3 x 128 likelihood) and short schedules, sized
  for a 2-core CPU (the whole of ``voila train`` in minutes on a small problem) and for
  planning, which calls f_T, f_Z and l on 10^4-10^5 rows many times a second, so small
  generators also plan faster. The transition models get 4x the observation models' steps:
  the moves a wall blocks are a small share of the data and f_T needs the longer schedule to
  learn them.

Both centre the observation samplers on a least-squares mean mu(s', a) (``regression.py``; 8,000
steps at lr 3e-3) and scale the residual by its robust spread; mu and the observation samplers
see s' through 128 random Fourier features of scale 0.5; the transition samplers see s through 128
features along the state's axes, up to 1.0 cycles per normalised unit in the fast profile and 16 in
the paper one.
Distillation targets come from 25 DDIM steps (10 under-disperse a noise of 1% of the signal).
Rows where a wall held the state are drawn more often by v_T and f_T: 30x in the fast profile,
10x in the paper one. A problem's description changes a profile for that problem
(``ProblemSpec.train_override``: FloorPositioning's fast profile has transition features up to
0.5, trains f_T 32,000 steps at lr 2e-3 and makes half its targets at states jittered ~1 cm off
the data's rows, ``transition_distill_jitter``). What each choice was worth on FloorPositioning is
in the README.

``voila experiment`` merges a problem's ``ProblemSpec.train_override`` into the profile it runs;
measurements of what each profile gives are in the README.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class ComponentConfig:
    """Size and optimisation of one network."""

    width: int  # hidden width of the MLP
    num_layers: int  # number of hidden layers
    steps: int  # optimiser steps
    batch_size: int  # rows per step (for the likelihood: B of the B x B InfoNCE)
    lr: float  # peak AdamW learning rate (linear warm-up, then cosine decay to lr / 20)
    warmup_steps: int = 200  # linear warm-up steps
    weight_decay: float = 0.0  # AdamW weight decay
    grad_clip: float = 1.0  # max global gradient norm
    amp: bool | str = False  # bfloat16 autocast on the training device (weights stay float32): True, False, or "auto" = where bfloat16 is fast there (ops.bfloat16_is_fast)
    ema: float = 0.0  # decay of an exponential moving average of the weights, kept and saved in their place (0: the last step's weights)
    keep_best: bool = False  # early stopping: save the weights of the lowest held-out loss among the log rows instead of the last step's

    def __post_init__(self):
        if not (isinstance(self.amp, bool) or self.amp == "auto"):
            raise ValueError(f"amp must be true, false or \"auto\" (bfloat16 autocast where it is fast), got {self.amp!r}")

    def uses_amp(self, device: "torch.device | str") -> bool:
        """Whether this network trains under bfloat16 autocast on ``device``."""
        from voila.ops import bfloat16_is_fast

        return bfloat16_is_fast(device) if self.amp == "auto" else self.amp


MEAN_LOSSES = ("l2", "l1")  # mu's fits: least squares (conditional mean), least absolute deviations (conditional median)
COMPONENT_FIELDS = ("transition_diffusion", "transition_distilled", "observation_diffusion", "observation_distilled",
                    "likelihood", "autoencoder", "observation_mean")  # the TrainConfig fields that are ComponentConfigs


@dataclass(frozen=True)
class TrainConfig:
    """Everything ``voila train`` does; saved as ``config.json`` beside the weights."""

    profile: str  # name of the profile this config came from ("paper", "fast" or "custom")
    transition_diffusion: ComponentConfig  # denoiser v_T of the transition diffusion model
    transition_distilled: ComponentConfig  # f_T(s, a, omega_T)
    observation_diffusion: ComponentConfig  # denoiser v_Z (of o, or of the latent z for images)
    observation_distilled: ComponentConfig  # f_Z(s', a, omega_Z)
    likelihood: ComponentConfig  # l(s', a, o)
    autoencoder: ComponentConfig  # E, D (image observations only); width/num_layers of its MLPs
    observation_mean: ComponentConfig | None = None  # mu(s', a) that f_Z and v_Z are centred on (regression.py); None: they model x itself
    observation_mean_loss: str = "l2"  # mu's fit: "l2" least squares (the conditional mean), "l1" least absolute deviations (the median, for sensors with dropouts or jumps)
    latent_dim: int = 64  # dim of the image latent z (paper: 64)
    time_dim: int = 32  # sinusoidal features of tau fed to the denoisers
    fourier_features: int = 0  # random Fourier features of the condition s of the transition samplers (0 = off)
    fourier_scale: float = 2.0  # their frequencies, in cycles per normalised unit: the std ("gaussian") or the highest ("axes")
    fourier_layout: str = "gaussian"  # "gaussian": random directions; "axes": geometric frequencies along each dimension (nets.FourierFeatures)
    observation_fourier_features: int | None = None  # the same for s' of mu and the observation samplers (None: fourier_features)
    observation_fourier_scale: float | None = None  # their frequency scale (None: fourier_scale)
    observation_fourier_layout: str | None = None  # their layout (None: fourier_layout)
    transition_held_boost: float = 1.0  # rows where an action that usually moves the state left it unchanged (a wall held it) are drawn this many times as often by v_T and f_T
    distill_ode_steps: int = 25  # DDIM steps of the teacher when making distillation targets
    distill_targets_per_row: int = 4  # ODE targets per training row, each with a fresh omega
    distill_target_batch: int = 16384  # rows per batched ODE solve
    transition_distill_jitter: float = 0.0  # f_T's targets after the first per row are the teacher's at s + N(0, jitter^2) on s's continuous and angle dims (normalised units): the student learns the teacher between the data's rows (0: at the rows only)
    likelihood_directions: str = "both"  # InfoNCE normalisation: "observations" (paper), "states", "both"
    likelihood_residual: bool = True  # l also sees r = (x - f_Z(s', a, 0)) / sigma_r, plus q * r^2 (see likelihood.py)
    likelihood_whiten: bool = False  # whiten l's residual with its robust full covariance instead of scaling each dimension (correlated latents, e.g. an image's brightness)
    likelihood_group: int = 8  # likelihood batches: B / group anchors, each with group - 1 near neighbours (1 = random)
    likelihood_neighbours: int = 32  # the near neighbours (in normalised s') a group draws from
    holdout_fraction: float = 0.05  # episodes held out for `voila assess`
    seed: int = 0  # seeds batches, noise and initialisation
    checkpoint_every_s: float = 30.0  # save a resumable checkpoint at least this often
    log_every: int = 50  # steps between rows of the loss logs

    def __post_init__(self):
        if self.observation_mean_loss not in MEAN_LOSSES:
            raise ValueError(f"unknown observation_mean_loss {self.observation_mean_loss!r}; known: {', '.join(MEAN_LOSSES)}")
        if not 0.0 <= self.transition_distill_jitter < float("inf"):
            raise ValueError(f"transition_distill_jitter must be a finite sd >= 0 (normalised units), "
                             f"got {self.transition_distill_jitter}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        d = dict(d)
        for k in COMPONENT_FIELDS:
            if d.get(k) is not None:
                d[k] = ComponentConfig(**d[k])
        return cls(**d)

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def override(self, changes: dict) -> TrainConfig:
        """A copy with ``changes`` merged in; component entries may be partial dicts, e.g.
        ``{"likelihood": {"steps": 100}, "distill_ode_steps": 5}``. Unknown keys raise ``ValueError``."""
        d = self.to_dict()
        for k, v in changes.items():
            if k not in d:
                raise ValueError(f"unknown training option {k!r}; known: {', '.join(sorted(d))}")
            if isinstance(d[k], dict) and v is not None:
                unknown = set(v) - set(d[k])
                if unknown:
                    raise ValueError(f"unknown option(s) {sorted(unknown)} of {k!r}; known: {', '.join(sorted(d[k]))}")
                d[k] = {**d[k], **v}
            elif d[k] is None and k in COMPONENT_FIELDS and v is not None:  # a component the profile leaves out
                fields = {f.name for f in dataclasses.fields(ComponentConfig)}
                required = {f.name for f in dataclasses.fields(ComponentConfig)
                            if f.default is dataclasses.MISSING}
                if not isinstance(v, dict) or set(v) - fields or required - set(v):
                    raise ValueError(f"{k!r} is off in this profile: to turn it on give all of {sorted(required)} "
                                     f"(optional: {sorted(fields - required)}), got {v!r}")
                d[k] = v
            else:
                d[k] = v
        return TrainConfig.from_dict(d)


PAPER = TrainConfig(
    profile="paper",
    transition_diffusion=ComponentConfig(width=1024, num_layers=5, steps=6000, batch_size=1024, lr=3e-4, amp="auto"),
    transition_distilled=ComponentConfig(width=1024, num_layers=4, steps=4000, batch_size=1024, lr=1e-3, amp="auto"),
    observation_diffusion=ComponentConfig(width=512, num_layers=5, steps=6000, batch_size=1024, lr=3e-4, amp="auto"),
    observation_distilled=ComponentConfig(width=1024, num_layers=4, steps=4000, batch_size=1024, lr=1e-3, amp="auto"),
    likelihood=ComponentConfig(width=256, num_layers=3, steps=300, batch_size=256, lr=3e-4, warmup_steps=50, amp="auto"),
    autoencoder=ComponentConfig(width=512, num_layers=2, steps=5000, batch_size=128, lr=3e-4),
    observation_mean=ComponentConfig(width=512, num_layers=4, steps=8000, batch_size=1024, lr=2e-3, amp="auto"),
    distill_ode_steps=25,
    distill_targets_per_row=2,
    fourier_features=128,
    fourier_scale=16.0,
    fourier_layout="axes",
    observation_fourier_features=128,
    observation_fourier_scale=0.5,
    observation_fourier_layout="gaussian",
    transition_held_boost=10.0,
)

FAST = TrainConfig(
    profile="fast",
    transition_diffusion=ComponentConfig(width=256, num_layers=4, steps=16000, batch_size=512, lr=1e-3),
    transition_distilled=ComponentConfig(width=256, num_layers=4, steps=16000, batch_size=512, lr=1e-3),
    observation_diffusion=ComponentConfig(width=256, num_layers=4, steps=4000, batch_size=512, lr=1e-3),
    observation_distilled=ComponentConfig(width=256, num_layers=4, steps=4000, batch_size=512, lr=1e-3),
    likelihood=ComponentConfig(width=128, num_layers=3, steps=500, batch_size=128, lr=1e-3, warmup_steps=50),
    autoencoder=ComponentConfig(width=256, num_layers=2, steps=1500, batch_size=64, lr=1e-3),
    observation_mean=ComponentConfig(width=256, num_layers=4, steps=8000, batch_size=512, lr=3e-3),
    distill_ode_steps=25,
    distill_targets_per_row=2,
    likelihood_group=4,
    fourier_features=128,
    fourier_scale=1.0,
    fourier_layout="axes",
    observation_fourier_features=128,
    observation_fourier_scale=0.5,
    observation_fourier_layout="gaussian",
    transition_held_boost=30.0,
)

PROFILES = {"paper": PAPER, "fast": FAST}


def profile_config(profile: str, seed: int, problem_override=None, override: str | dict | None = None) -> TrainConfig:
    """The training profile ``profile`` with ``seed``, the problem's ``problem_override`` (its
    spec's ``train_override``: its fields for every profile, then those under the key ``profile``,
    e.g. ``{"fast": {...}}``, for that profile alone) merged in, then the user's ``override`` (JSON
    text or a dict; the profile is then named ``PROFILE+override``). Unknown profiles list the
    known ones."""
    import json

    if profile not in PROFILES:
        raise KeyError(f"unknown profile {profile!r}; known profiles: {', '.join(sorted(PROFILES))}")
    cfg = PROFILES[profile].replace(seed=seed)
    if problem_override:
        cfg = cfg.override({k: v for k, v in problem_override.items() if k not in PROFILES})
        cfg = cfg.override(dict(problem_override.get(profile) or {}))
    if override:
        cfg = cfg.override(json.loads(override) if isinstance(override, str) else override)
        cfg = cfg.replace(profile=f"{profile}+override")
    return cfg
