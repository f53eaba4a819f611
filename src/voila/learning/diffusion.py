"""Conditional diffusion with v-prediction and a deterministic DDIM (probability-flow ODE) sampler.

Notation (the paper's "Transition Sampler" section, Salimans & Ho 2022 for v, Song et al. 2021
for DDIM). All quantities are in normalised units (dataset statistics, see :class:`Normalizer`):

- diffusion time tau in [0, 1] (continuous); cosine schedule
  ``alpha_bar(tau) = cos^2(phi(tau))``, ``phi(tau) = pi/2 * (tau + s) / (1 + s)``, s = 0.008
  (Nichol & Dhariwal's offset). We write ``alpha = sqrt(alpha_bar) = cos(phi)`` and
  ``sigma = sqrt(1 - alpha_bar) = sin(phi)``; alpha_bar(1) = 0 exactly (pure noise).
- forward process (paper): ``x_tau = sqrt(alpha_bar_tau) x_0 + sqrt(1 - alpha_bar_tau) eps``
- v-target (paper): ``v = sqrt(alpha_bar_tau) eps - sqrt(1 - alpha_bar_tau) x_0``
- denoiser: ``v_theta(c, a, x_tau, tau)``, c the continuous condition (s for f_T, s' for f_Z),
  a the action; loss ``E ||v_theta - v||^2`` with tau ~ U(0, 1).
- from a v prediction: ``x0_hat = alpha x_tau - sigma v``, ``eps_hat = sigma x_tau + alpha v``.
- DDIM (eta = 0) step tau -> tau': ``x_tau' = alpha' x0_hat + sigma' eps_hat``; this is the
  exact solution of the probability-flow ODE when the model is exact. Sampling starts from
  ``x_1 = omega`` (the latent noise omega_T or omega_Z ~ N(0, I)) on ``steps`` uniform tau
  intervals and returns the last ``x0_hat``; it is deterministic in omega, which is what
  distillation (``distill.py``) imitates.
"""

from __future__ import annotations

import math

import torch

from voila.learning.nets import ConditionalModel, ConditionedMLP, sinusoidal_embedding

COSINE_S = 0.008


def alpha_sigma(tau: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(sqrt(alpha_bar_tau), sqrt(1 - alpha_bar_tau))`` of the cosine schedule: ``[B] -> [B], [B]``."""
    phi = (math.pi / 2) * (tau + COSINE_S) / (1 + COSINE_S)
    return torch.cos(phi), torch.sin(phi)


class DiffusionSampler(ConditionalModel):
    """A conditional diffusion model of ``x [D]`` given ``(c [C], a)``, with its normalisers.

    Inputs and outputs of the public methods are in raw (dataset) units, float32:
    ``c [B, C]``, ``a [B]`` int64, ``x [B, D]``. The denoiser is an MLP of ``num_layers`` x ``width``
    (paper: 5 x 1024 for transitions, 5 x 512 for observations) over
    ``[phi(c_norm); x_tau; emb(tau); onehot(a)]``, phi optional Fourier features (``nets.FourierFeatures``).
    """

    def __init__(self, cond_dim: int, x_dim: int, num_actions: int, width: int, num_layers: int, time_dim: int = 32,
                 fourier: int = 0, fourier_scale: float = 1.0, fourier_layout: str = "gaussian"):
        super().__init__(cond_dim, x_dim, num_actions, fourier, fourier_scale, fourier_layout=fourier_layout)
        self.time_dim = time_dim
        self.denoiser = ConditionedMLP(self.features.out_dim + x_dim + time_dim, num_actions, x_dim, width, num_layers)

    def v(self, c_n: torch.Tensor, a: torch.Tensor, x_tau: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """v_theta on normalised inputs: ``[B, C], [B], [B, D], [B] -> [B, D]`` (float32 out)."""
        dtype = self.denoiser.inp.weight.dtype
        h = torch.cat([self.features(c_n), x_tau, sinusoidal_embedding(tau, self.time_dim)], dim=1).to(dtype)
        return self.denoiser(h, a).to(torch.float32)

    def loss(self, c: torch.Tensor, a: torch.Tensor, x0: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
        """The v-prediction loss ``mean ||v_theta(c, a, x_tau, tau) - v||^2`` (per dimension)."""
        c_n, x0_n = self.cond_norm(c), self.x_norm(x0)
        B = x0.shape[0]
        tau = torch.rand(B, generator=generator, device=x0.device)
        eps = torch.randn(x0_n.shape, generator=generator, device=x0.device)
        alpha, sigma = (t[:, None] for t in alpha_sigma(tau))
        x_tau = alpha * x0_n + sigma * eps  # paper: x_tau = sqrt(alpha_bar) x0 + sqrt(1 - alpha_bar) eps
        v_target = alpha * eps - sigma * x0_n  # paper: v = sqrt(alpha_bar) eps - sqrt(1 - alpha_bar) x0
        return ((self.v(c_n, a, x_tau, tau) - v_target) ** 2).mean()

    def sample_normalized(self, c_n: torch.Tensor, a: torch.Tensor, omega: torch.Tensor, steps: int) -> torch.Tensor:
        """DDIM from ``x_1 = omega`` on normalised units: ``[B, C], [B], [B, D] -> x0_hat [B, D]``."""
        if steps < 1:
            raise ValueError(f"the ODE sampler needs at least one step, got {steps}")
        taus = torch.linspace(1.0, 0.0, steps + 1, device=omega.device)
        alphas, sigmas = alpha_sigma(taus)
        x = omega.to(torch.float32)
        B = x.shape[0]
        x0 = x
        for i in range(steps):
            v = self.v(c_n, a, x, taus[i].expand(B))
            x0 = alphas[i] * x - sigmas[i] * v  # x0_hat
            if i == steps - 1:
                break
            eps = sigmas[i] * x + alphas[i] * v  # eps_hat
            x = alphas[i + 1] * x0 + sigmas[i + 1] * eps  # DDIM (eta = 0) step to tau_{i+1}
        return x0

    def sample(self, c: torch.Tensor, a: torch.Tensor, omega: torch.Tensor, steps: int) -> torch.Tensor:
        """x ~ the model given (c, a), deterministic in ``omega``: raw units ``[B, D]`` float32."""
        x0 = self.sample_normalized(self.cond_norm(c.to(torch.float32)), a, omega, steps)
        return self.x_norm.inverse(x0)

    def config(self) -> dict:
        return {**self._config(self.denoiser), "time_dim": self.time_dim}
