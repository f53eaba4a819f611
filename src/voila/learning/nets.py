"""Building blocks shared by the learned components: normalisers, conditioned MLPs, time embedding.

Conditioning on a discrete action: the paper feeds actions one-hot. A linear layer applied to
``[x; onehot(a)]`` equals ``W_x x + W_a[a]``, so :class:`ConditionedMLP` stores ``W_a`` as an
embedding table and adds the looked-up row: the same function as one-hot input, without
building a ``[B, num_actions]`` one-hot tensor per call. The same split lets the likelihood
evaluate all B x B pairs with one ``[B, H]`` + ``[B, H]`` broadcast instead of B^2 first-layer
matmuls (see ``likelihood.py``).
"""

from __future__ import annotations

import math

import torch
from torch import nn


class Normalizer(nn.Module):
    """x -> (x - mean) / std with dataset statistics kept as buffers (saved in the checkpoint).

    ``mean``, ``std``: ``[D]``. A dimension whose values are all equal (a static state dimension
    with one value in the training data) or whose std is below 1e-8 gets std 1, so that values
    the data never showed are not blown up (float32 rounding leaves a constant column with a
    std of ~1e-7 x its value, not 0).
    """

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    @torch.no_grad()
    def fit(self, x: torch.Tensor, robust: bool = False) -> Normalizer:
        """Set mean and std from data ``[N, D]`` (float32 statistics); ``robust``: the median and
        1.4826 x the median absolute deviation instead (the std of the data's Gaussian core, which
        a few large values do not inflate)."""
        x = x.reshape(x.shape[0], -1).to(torch.float32)
        if robust:
            median = x.median(0).values
            self.mean.copy_(median)
            std = 1.4826 * (x - median).abs().median(0).values
        else:
            self.mean.copy_(x.mean(0))
            std = x.std(0)
        varies = (std > 1e-8) & (x.amax(0) > x.amin(0))
        self.std.copy_(torch.where(varies, std, torch.ones_like(std)))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, y: torch.Tensor) -> torch.Tensor:
        return y * self.std + self.mean


def sinusoidal_embedding(tau: torch.Tensor, dim: int, max_period: float = 1000.0) -> torch.Tensor:
    """Fourier features of the diffusion time tau in [0, 1]: ``[B] -> [B, dim]`` (dim even).

    Frequencies are geometric from 1 to ``max_period`` (as in DDPM / diffusers' timestep
    embedding, with tau scaled by 1000 so that tau in [0, 1] spans the usual range).
    """
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=tau.device, dtype=torch.float32) / half)
    angles = (1000.0 * tau.to(torch.float32))[:, None] * freqs[None] / 1.0
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=1)


class FourierFeatures(nn.Module):
    """Fourier features of a normalised condition (Tancik et al. 2020): ``[B, C] -> [B, C + 2K]``.

    ``[c; sin(2 pi c W); cos(2 pi c W)]`` with a fixed ``W [C, K]`` (a buffer, saved with the
    weights). They let an MLP represent sharp changes in c (walls, where a move is blocked or a
    distance reading jumps) that plain MLPs smooth over. ``num == 0``: identity. ``layout``:

    - ``"gaussian"``: ``K = num // 2`` random directions, ``W ~ N(0, scale^2)``;
    - ``"axes"``: ``K = (num // 2 // C) * C``, each column on one dimension of c, ``num // 2 // C``
      frequencies per dimension, geometric from 0.25 to ``scale`` cycles per normalised unit (a
      change along one axis, e.g. a wall parallel to it, needs no mix of directions).
    """

    LAYOUTS = ("gaussian", "axes")

    def __init__(self, dim: int, num: int = 0, scale: float = 1.0, seed: int = 0, layout: str = "gaussian"):
        super().__init__()
        if layout not in self.LAYOUTS:
            raise ValueError(f"unknown Fourier feature layout {layout!r}; known: {', '.join(self.LAYOUTS)}")
        self.dim, self.num, self.scale, self.layout = dim, num, scale, layout
        if layout == "gaussian" or num == 0:
            w = torch.randn(dim, num // 2, generator=torch.Generator().manual_seed(seed)) * scale
        else:
            per_dim = num // 2 // dim
            if per_dim < 1:
                raise ValueError(f"'axes' Fourier features need num >= 2 x the condition's {dim} dimensions, got {num}")
            if scale <= 0.25:
                raise ValueError(f"'axes' Fourier features run from 0.25 to scale cycles per unit; scale must exceed 0.25, got {scale}")
            freqs = torch.logspace(math.log10(0.25), math.log10(scale), per_dim)
            w = torch.kron(torch.eye(dim), freqs[None])  # [C, C * per_dim], row d holds dimension d's block
        self.register_buffer("w", w)

    @property
    def out_dim(self) -> int:
        return self.dim + 2 * self.w.shape[1]

    def forward(self, c: torch.Tensor) -> torch.Tensor:
        if self.num == 0:
            return c
        proj = (2 * math.pi) * (c.to(torch.float32) @ self.w)
        return torch.cat([c, torch.sin(proj), torch.cos(proj)], dim=1)


class ConditionedMLP(nn.Module):
    """An MLP over ``[x; onehot(a)]``: ``x [B, in_dim], a [B] -> [B, out_dim]``.

    ``num_layers`` hidden layers of ``width`` with SiLU (the paper's "n hidden layers of width w").
    The first layer is split: ``h1 = W_x x + W_a[a] + b`` (== Linear on ``[x; onehot(a)]``).
    ``first(x, a)`` exposes the pre-activation of the first layer and ``rest(h1)`` the remainder,
    so that callers can broadcast the first layer over pairs.
    """

    def __init__(self, in_dim: int, num_actions: int, out_dim: int, width: int, num_layers: int, zero_last: bool = False):
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"an MLP needs at least one hidden layer, got {num_layers}")
        self.in_dim, self.num_actions, self.out_dim = in_dim, num_actions, out_dim
        self.width, self.num_layers = width, num_layers
        self.inp = nn.Linear(in_dim, width)
        self.action = nn.Embedding(num_actions, width)
        nn.init.normal_(self.action.weight, std=1.0 / math.sqrt(in_dim + 1))
        layers: list[nn.Module] = []
        for _ in range(num_layers - 1):
            layers += [nn.SiLU(), nn.Linear(width, width)]
        layers += [nn.SiLU(), nn.Linear(width, out_dim)]
        self.body = nn.Sequential(*layers)
        if zero_last:
            nn.init.zeros_(self.body[-1].weight)
            nn.init.zeros_(self.body[-1].bias)

    def first(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Pre-activation of the first hidden layer: ``[B, in_dim], [B] -> [B, width]``."""
        return self.inp(x) + self.action(a)

    def rest(self, h: torch.Tensor) -> torch.Tensor:
        """The layers after the first pre-activation: ``[..., width] -> [..., out_dim]``.

        The output layer may be kept in float32 while the others run in bfloat16 (see
        ``world_model._cast_nets``): its input is cast to its dtype, so the output keeps ~7 digits.
        """
        for layer in self.body[:-1]:
            h = layer(h)
        last = self.body[-1]
        return last(h.to(last.weight.dtype))

    def forward(self, x: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.rest(self.first(x, a))


class ConditionalModel(nn.Module):
    """What every model of ``x [D]`` given ``(c [C], a)`` holds: the sizes, the normalisers of c and
    x (dataset statistics, saved with the weights) and the Fourier features of the normalised c.
    Subclasses add their network."""

    def __init__(self, cond_dim: int, x_dim: int, num_actions: int, fourier: int = 0, fourier_scale: float = 1.0,
                 feature_seed: int = 0, fourier_layout: str = "gaussian"):
        super().__init__()
        self.cond_dim, self.x_dim, self.num_actions = cond_dim, x_dim, num_actions
        self.cond_norm = Normalizer(cond_dim)
        self.x_norm = Normalizer(x_dim)
        self.features = FourierFeatures(cond_dim, fourier, fourier_scale, seed=feature_seed, layout=fourier_layout)

    def fit_normalizers(self, c: torch.Tensor, x: torch.Tensor, robust_x: bool = False) -> None:
        """Dataset statistics of c and x (of x robust ones where ``robust_x``, see ``Normalizer.fit``)."""
        self.cond_norm.fit(c)
        self.x_norm.fit(x, robust=robust_x)

    def _config(self, mlp: ConditionedMLP) -> dict:
        return {"cond_dim": self.cond_dim, "x_dim": self.x_dim, "num_actions": self.num_actions,
                "width": mlp.width, "num_layers": mlp.num_layers,
                "fourier": self.features.num, "fourier_scale": self.features.scale,
                "fourier_layout": self.features.layout}
