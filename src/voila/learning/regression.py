"""The observation mean mu(s', a): a regression net that the observation samplers are centred on.

Observations are a signal of the state plus a small noise (FloorPositioning: distances of
0-2 m with a noise sd of 0.01 m). Normalised by the data's spread, that noise is 0.02-0.03 units,
and a diffusion model (and its one-step student) asked to produce the signal and the noise at
once resolves neither: measured on FloorPositioning's 50K random-policy rows (fast sizes), its
mean was 0.8-1.0 cm off and its noise sd 0.005-0.008 instead of 0.01. With mu in front, the
samplers model the residual ``x - mu(s', a)``, normalised by the residual's own spread, where
the noise is of unit scale: ``o = mu(s', a) + f_Z(s', a, omega_Z)`` (``x`` is o, or the
latent z of an image). mu is fitted before the observation diffusion model, and frozen, by
least squares (the conditional mean, the default) or by least absolute deviations (the
conditional median; ``MEAN_LOSSES``). The median fits a sensor with dropouts and jumps more
closely: TargetFinding's lidar reads max range in 2% of its bins and jumps where a ray slips
past a box's edge, least squares centres mu between the two readings (README, TargetFinding:
f_Z's median error of the mean reading 0.017-0.032 with least squares, 0.009-0.021 with the
median, though the sharper model planned worse there).
"""

from __future__ import annotations

import torch

from voila.learning.config import MEAN_LOSSES
from voila.learning.nets import ConditionalModel, ConditionedMLP


class MeanRegressor(ConditionalModel):
    """``mu(c, a)``: raw ``c [B, C]``, ``a [B]`` -> raw ``x [B, D]`` (float32), an MLP of
    ``num_layers`` x ``width`` over ``[phi(c_norm); onehot(a)]`` (phi optional Fourier features)."""

    def __init__(self, cond_dim: int, x_dim: int, num_actions: int, width: int, num_layers: int,
                 fourier: int = 0, fourier_scale: float = 1.0, fourier_layout: str = "gaussian"):
        super().__init__(cond_dim, x_dim, num_actions, fourier, fourier_scale, feature_seed=2,
                         fourier_layout=fourier_layout)
        self.net = ConditionedMLP(self.features.out_dim, num_actions, x_dim, width, num_layers)

    def forward_normalized(self, c: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """mu in normalised x units: raw ``c [B, C]``, ``a [B]`` -> ``[B, D]`` float32."""
        h = self.features(self.cond_norm(c.to(torch.float32))).to(self.net.inp.weight.dtype)
        return self.net(h, a).to(torch.float32)

    def forward(self, c: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.x_norm.inverse(self.forward_normalized(c, a))

    def loss(self, c: torch.Tensor, a: torch.Tensor, x: torch.Tensor, kind: str = "l2") -> torch.Tensor:
        """The fit's loss in normalised units, per dimension: ``"l2"`` the mean squared error
        ``mean ||mu_n(c, a) - x_n||^2``, ``"l1"`` the mean absolute error ``mean |mu_n - x_n|``."""
        error = self.forward_normalized(c, a) - self.x_norm(x.to(torch.float32))
        if kind == "l2":
            return (error ** 2).mean()
        if kind == "l1":
            return error.abs().mean()
        raise ValueError(f"unknown observation mean loss {kind!r}; known: {', '.join(MEAN_LOSSES)}")

    @torch.no_grad()
    def in_chunks(self, c: torch.Tensor, a: torch.Tensor, chunk: int = 8192) -> torch.Tensor:
        """``forward`` over row chunks, without gradients: ``[N, C], [N] -> [N, D]``."""
        return torch.cat([self(c[i:i + chunk], a[i:i + chunk]) for i in range(0, c.shape[0], chunk)])

    def config(self) -> dict:
        return self._config(self.net)
