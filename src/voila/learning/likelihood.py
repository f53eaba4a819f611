"""The contrastive likelihood l(s', a, o) (the paper's "Likelihood Model", L_likelihood).

l is an MLP (paper: 3 hidden layers of 256, scalar output) over ``[s'_norm; x_n; r; onehot(a)]``
plus a Student-t term in the residual r of x against f_Z's output (see :class:`LikelihoodModel`);
particle weights are ``exp(l / lambda)`` (lambda is the filter's / planner's temperature).
x is the latent observation: o itself (flattened) for vector observations, and for images
the latent ``z = E(a, o)`` of the frozen autoencoder (``autoencoder.py``), which depends on the
image alone. So the filter encodes a real image once and scores every particle against it, and
the planner scores a branch's sampled z against any candidate state, without images in the tree.

Training: InfoNCE over all B x B pairs of a batch ``{(s'_i, a_i, o_i)}``, logits
``L[i, j] = l(s'_i, a_i, o_j)``. The paper normalises each row over observations j; its
optimum is ``log Z(o | s', a) - log p(o) + c(s', a)`` with an arbitrary per-state offset c,
which does not cancel in particle weights (they compare states for one o). ``directions="both"``
(default) adds the column loss (normalising over states i for each o_j), whose optimum has a
per-observation offset instead; together the only freedom left is one global constant, so
``l(s'_1, a, o) - l(s'_2, a, o)`` approximates ``log Z(s'_1, a, o) - log Z(s'_2, a, o)``.
The B x B logits cost one ``[B, H] + [B, H]`` broadcast for the first layer (its input splits
into a state part and an observation part, see ``nets.ConditionedMLP``).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from voila.learning.nets import ConditionedMLP, Normalizer


class LikelihoodModel(nn.Module):
    """l(s', a, x): ``[B, S], [B], [B, X] -> [B]`` (unnormalised log-likelihood, float32).

    ``l = MLP([s'_n; x_n; r; onehot(a)]) - sum_k q_k (nu + 1) / 2 * log(1 + r_k^2 / nu)`` with
    x = o (vectors) or z = E(a, o) (images), the residual ``r = (x - mu(s', a)) / sigma_r``
    against the observation sampler's noise-free output ``mu = f_Z(s', a, omega_Z = 0)`` (plus the
    observation mean the sampler is centred on, ``regression.py``),
    sigma_r its robust (MAD) spread on the training data, q > 0 learned (initially 1), nu = 4.
    With ``whiten``, ``r = W (x - mu)`` instead, W the inverse Cholesky factor of the residuals'
    covariance (each dimension winsorised at 4 sigma_r): correlated
    dimensions, such as the direction an image's brightness moves its latent, then count once.
    The residual is a preconditioning: a Student-t around f_Z's output is representable
    exactly from the first step, so InfoNCE only learns corrections and l is as sharp as the
    data's noise (an MLP on raw normalised o must learn slopes of ~1/sigma from contrast alone).
    Student-t rather than Gaussian because f_Z is occasionally far off (next to the walls, where
    observations jump): a Gaussian term would then score the true state at -r^2/2 ~ -10^3 and
    the InfoNCE loss explodes; the t term still separates a 40-sigma residual by ~15 nats per
    dimension.
    ``residual=False`` gives the paper's plain MLP on ``[s'; a; o]``.
    ``f_Z`` is a frozen reference, not part of this module's state.
    """

    def __init__(self, state_dim: int, obs_dim: int, num_actions: int, width: int = 256, num_layers: int = 3,
                 residual: bool = True, whiten: bool = False):
        super().__init__()
        self.state_dim, self.obs_dim, self.num_actions, self.residual = state_dim, obs_dim, num_actions, residual
        self.whiten = whiten
        if whiten:  # r = W (x - mu): W the inverse Cholesky factor of the residuals' robust covariance
            self.register_buffer("resid_whitener", torch.eye(obs_dim))
        self.state_norm = Normalizer(state_dim)
        self.obs_norm = Normalizer(obs_dim)  # of x
        self.register_buffer("resid_std", torch.ones(obs_dim))  # sigma_r
        in_dim = state_dim + obs_dim * (2 if residual else 1)
        self.net = ConditionedMLP(in_dim, num_actions, 1, width, num_layers)
        self.nu = 4.0  # degrees of freedom of the Student-t residual term
        # q = softplus(quad) > 0, initially 1 (an exact Student-t log-density up to a constant)
        self.quad = nn.Parameter(torch.full((obs_dim,), math.log(math.e - 1) if residual else 0.0), requires_grad=residual)
        self.f_Z = [None]  # lists: references kept out of this module's state_dict
        self.mean = [None]

    def set_observation_sampler(self, f_z, mean=None) -> None:
        """The (frozen) distilled observation sampler whose output mu the residual is taken against,
        and the observation mean it is centred on (``regression.MeanRegressor``; None: none)."""
        self.f_Z = [f_z]
        self.mean = [mean]

    @torch.no_grad()
    def fit_residual_scale(self, s: torch.Tensor, a: torch.Tensor, x: torch.Tensor, chunk: int = 8192) -> None:
        """sigma_r = 1.4826 * median |x - mu(s', a)| per dimension (robust to the rare big errors)."""
        r = torch.cat([x[i:i + chunk].to(torch.float32) - self.mu(s[i:i + chunk], a[i:i + chunk])
                       for i in range(0, x.shape[0], chunk)])
        mad = 1.4826 * (r - r.median(dim=0).values).abs().median(dim=0).values
        self.resid_std.copy_(mad.clamp_min(1e-6 * self.obs_norm.std.max()))
        if self.whiten:  # covariance of the residuals winsorised at 4 sigma_r (the rare big misses bounded)
            centre = r.median(dim=0).values
            bound = 4 * self.resid_std
            clipped = centre + torch.maximum(torch.minimum(r - centre, bound), -bound)
            cov = torch.cov(clipped.T.double()) + 1e-6 * torch.diag(self.resid_std.double() ** 2)
            self.resid_whitener.copy_(torch.linalg.inv(torch.linalg.cholesky(cov)).to(torch.float32))

    def mu(self, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """The observation sampler's output at omega_Z = 0 in raw units (``f_Z(s', a, 0)``, plus
        the observation mean where the sampler is centred on one): ``[B, S], [B] -> [B, X]``
        float32 (no gradient)."""
        f, mean = self.f_Z[0], self.mean[0]
        if f is None:
            raise RuntimeError("the residual likelihood needs its observation sampler: call set_observation_sampler(f_Z)")
        with torch.no_grad():
            zero = torch.zeros(s.shape[0], self.obs_dim, device=s.device)
            out = f.x_norm.inverse(f.forward_normalized(f.cond_norm(s.to(torch.float32)), a, zero))
            return out if mean is None else out + mean(s, a)

    def _residual(self, d: torch.Tensor) -> torch.Tensor:
        """r from ``d = x - mu [..., X]``: ``d / sigma_r``, or ``W d`` whitened."""
        return d @ self.resid_whitener.T if self.whiten else d / self.resid_std

    def _weights(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        w = self.net.inp.weight
        S, X = self.state_dim, self.obs_dim
        return w[:, :S], w[:, S:S + X], (w[:, S + X:] if self.residual else None)

    def _state_part(self, s_n: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        w_s, _, _ = self._weights()
        return s_n.to(w_s.dtype) @ w_s.T + self.net.inp.bias + self.net.action(a)

    def _obs_part(self, x_n: torch.Tensor) -> torch.Tensor:
        _, w_o, _ = self._weights()
        return x_n.to(w_o.dtype) @ w_o.T

    def _head(self, h: torch.Tensor, r: torch.Tensor | None) -> torch.Tensor:
        """MLP after the first pre-activation, plus the Student-t residual term: ``[..., H] -> [...]``."""
        mlp, student_t = self._terms(h, r)
        return mlp if student_t is None else mlp + student_t

    def _terms(self, h: torch.Tensor, r: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """l's two terms: the MLP's output and the Student-t residual term (None without a residual)."""
        if r is None:
            return self.net.rest(h)[..., 0].to(torch.float32), None
        _, _, w_r = self._weights()
        h = h + r.to(w_r.dtype) @ w_r.T
        t = torch.log1p(r.to(torch.float32) ** 2 / self.nu) * (-(self.nu + 1) / 2)  # log Student-t, per dimension
        return self.net.rest(h)[..., 0].to(torch.float32), t @ F.softplus(self.quad.to(torch.float32))

    def forward(self, s: torch.Tensor, a: torch.Tensor, x: torch.Tensor, mu: torch.Tensor | None = None) -> torch.Tensor:
        """l(s'_i, a_i, x_i) for each row: ``-> [B]`` float32. ``mu [B, X]``: :meth:`mu` of the
        rows where the caller has it already (one state scored against several observations);
        computed here when None."""
        return self._head(*self._inputs(s, a, x, mu))

    def terms(self, s: torch.Tensor, a: torch.Tensor, x: torch.Tensor,
              mu: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """:meth:`forward`'s two terms, which sum to l: the MLP's ``[B]`` and the Student-t residual
        term's ``[B]`` (None without a residual)."""
        return self._terms(*self._inputs(s, a, x, mu))

    def _inputs(self, s: torch.Tensor, a: torch.Tensor, x: torch.Tensor,
                mu: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The first layer's pre-activation ``[B, H]`` and the residual r ``[B, X]`` (None without one)."""
        s_n = self.state_norm(s.to(torch.float32))
        x = x.to(torch.float32)
        h = self._state_part(s_n, a) + self._obs_part(self.obs_norm(x))
        if self.residual and mu is None:
            mu = self.mu(s, a)
        return h, self._residual(x - mu) if self.residual else None

    def pair_logits(self, s: torch.Tensor, a: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """``L[i, j] = l(s'_i, a_i, x_j)`` for all pairs: ``-> [B, B]`` float32."""
        s_n = self.state_norm(s.to(torch.float32))
        x = x.to(torch.float32)
        h = self._state_part(s_n, a)[:, None, :] + self._obs_part(self.obs_norm(x))[None, :, :]
        r = self._residual(x[None, :, :] - self.mu(s, a)[:, None, :]) if self.residual else None
        return self._head(h, r)

    def config(self) -> dict:
        return {"state_dim": self.state_dim, "obs_dim": self.obs_dim, "num_actions": self.num_actions,
                "width": self.net.width, "num_layers": self.net.num_layers, "residual": self.residual,
                "whiten": self.whiten}


@torch.no_grad()
def neighbour_table(x: torch.Tensor, k: int, chunk: int = 4096) -> torch.Tensor:
    """Indices of the ``k`` nearest other rows of each row of ``x [N, D]`` (Euclidean): ``-> [N, k]`` on x's device."""
    n = x.shape[0]
    k = min(k, n - 1)
    out = torch.empty(n, k, dtype=torch.int64, device=x.device)
    for i in range(0, n, chunk):
        d = torch.cdist(x[i : i + chunk], x)
        rows = torch.arange(d.shape[0], device=x.device)
        d[rows, rows + i] = float("inf")
        out[i : i + chunk] = d.topk(k, dim=1, largest=False).indices
    return out


def grouped_batch(idx: torch.Tensor, neighbours: torch.Tensor, group: int, generator: torch.Generator) -> torch.Tensor:
    """Turn a random batch ``idx [B]`` into B / group anchors, each followed by group - 1 of its neighbours.

    The B x B InfoNCE then sees hard (nearby) negatives beside random ones. Normalising over
    states (``directions="states"`` / ``"both"``) keeps its optimum at log Z(o | s', a) up to a
    per-observation constant whatever the batch's states, because each o_j was drawn from its
    own s'_j given the batch; only the observation direction's offset depends on the batch.
    """
    if group <= 1:
        return idx
    B = idx.shape[0]
    anchors = idx[: max(1, B // group)]
    k = neighbours.shape[1]
    pick = torch.randint(k, (anchors.shape[0], group - 1), generator=generator, device=idx.device)
    near = neighbours[anchors[:, None], pick]  # [A, group - 1]
    out = torch.cat([anchors[:, None], near], dim=1).reshape(-1)
    return torch.cat([out, idx[out.shape[0] :]])[:B]


def info_nce(logits: torch.Tensor, directions: str = "both") -> torch.Tensor:
    """InfoNCE over a ``[B, B]`` logit matrix whose diagonal holds the positive pairs.

    ``"observations"``: the paper's L_likelihood, each row (s'_i, a_i) normalised over o_j;
    ``"states"``: each column o_j normalised over (s'_i, a_i); ``"both"``: their mean.
    """
    target = torch.arange(logits.shape[0], device=logits.device)
    if directions == "observations":
        return F.cross_entropy(logits, target)
    if directions == "states":
        return F.cross_entropy(logits.T, target)
    if directions == "both":
        return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))
    raise ValueError(f"directions must be 'observations', 'states' or 'both', got {directions!r}")
