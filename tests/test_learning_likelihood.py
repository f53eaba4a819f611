"""The contrastive likelihood l: B x B logits, InfoNCE, ranking true pairs first on a toy problem."""

import pytest
import torch

from voila.learning.config import ComponentConfig
from voila.learning.likelihood import LikelihoodModel, grouped_batch, info_nce, neighbour_table
from voila.learning.trainer import fit

NOISE = 0.05


def toy_mean(s, a):
    """The toy's noise-free observation: ``[n, 2], [n] -> [n, 2]``."""
    return torch.stack([torch.sin(2 * s[:, 0]) + 0.3 * a, s[:, 1] * s[:, 0] + 0.5 * s[:, 1]], dim=1)


def toy(n, g):
    """s ~ U[-1, 1]^2, a in {0, 1, 2}, o = (sin(2 s_0) + 0.3 a, s_1 s_0 + 0.5 s_1) + N(0, NOISE^2):
    ``[n, 2], [n], [n, 2]`` and the mean ``[n, 2]``."""
    s = torch.rand(n, 2, generator=g) * 2 - 1
    a = torch.randint(3, (n,), generator=g)
    mean = toy_mean(s, a)
    return s, a, mean + NOISE * torch.randn(n, 2, generator=g), mean


def exact_logits(s_mean, o):
    return -((o[None, :, :] - s_mean[:, None, :]) ** 2).sum(-1) / (2 * NOISE**2)


def top1(L):
    return float((L.argmax(dim=1) == torch.arange(L.shape[0])).float().mean())


def test_pair_logits_equal_rowwise_scores():
    torch.manual_seed(0)
    m = LikelihoodModel(2, 3, 4, width=32, num_layers=3, residual=False)
    s, a, o = torch.randn(7, 2), torch.randint(4, (7,)), torch.randn(7, 3)
    L = m.pair_logits(s, a, o)
    rows = m(s.repeat_interleave(7, 0), a.repeat_interleave(7), o.repeat(7, 1)).reshape(7, 7)
    assert torch.allclose(L, rows, atol=1e-5)


def test_the_two_terms_sum_to_l_and_the_residual_term_is_a_student_t():
    """``terms``: the MLP's output and sum_k q_k * -(nu + 1) / 2 * log(1 + r_k^2 / nu), r = (x - mu) / sigma_r."""
    from voila.learning.distill import DistilledSampler

    torch.manual_seed(0)
    f_z = DistilledSampler(2, 3, 4, width=16, num_layers=2)
    m = LikelihoodModel(2, 3, 4, width=32, num_layers=3, residual=True)
    m.set_observation_sampler(f_z.requires_grad_(False))
    m.resid_std.copy_(torch.tensor([0.5, 1.0, 2.0]))
    with torch.no_grad():
        m.quad.copy_(torch.tensor([0.1, 1.0, 3.0]))
    s, a, o = torch.randn(9, 2), torch.randint(4, (9,)), torch.randn(9, 3)
    with torch.no_grad():
        mlp, student_t = m.terms(s, a, o)
        r = (o - m.mu(s, a)) / m.resid_std
        q = torch.nn.functional.softplus(m.quad)
        expected = (-(m.nu + 1) / 2 * torch.log1p(r**2 / m.nu) * q).sum(1)
        assert torch.allclose(student_t, expected, atol=1e-5)
        assert torch.allclose(mlp + student_t, m(s, a, o), atol=1e-6)
        plain = LikelihoodModel(2, 3, 4, width=32, num_layers=3, residual=False)
        mlp_only, none = plain.terms(s, a, o)
        assert none is None and torch.allclose(mlp_only, plain(s, a, o))


def test_info_nce_directions():
    strong = torch.eye(6) * 50
    for d in ("observations", "states", "both"):
        assert float(info_nce(strong, d)) < 1e-6
        assert abs(float(info_nce(torch.zeros(6, 6), d)) - float(torch.log(torch.tensor(6.0)))) < 1e-5
    with pytest.raises(ValueError, match="directions"):
        info_nce(strong, "sideways")


def test_grouped_batches_hold_neighbours():
    g = torch.Generator().manual_seed(0)
    x = torch.rand(500, 2, generator=g)
    nb = neighbour_table(x, 8)
    d_nb = (x[nb] - x[:, None]).norm(dim=-1)
    assert float(d_nb.max()) < 0.2 and bool((nb != torch.arange(500)[:, None]).all())
    idx = torch.randint(500, (32,), generator=g)
    b = grouped_batch(idx, nb, 4, g)
    assert b.shape == (32,)
    groups = b.reshape(8, 4)
    assert float((x[groups[:, 1:]] - x[groups[:, :1]]).norm(dim=-1).max()) < 0.2


@pytest.mark.parametrize("residual", [False, True])
def test_info_nce_ranks_the_true_pair_first(residual, tmp_path):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    s, a, o, _ = toy(8000, g)
    m = LikelihoodModel(2, 2, 3, width=64, num_layers=3, residual=residual)
    m.state_norm.fit(s)
    m.obs_norm.fit(o)
    if residual:  # a perfect f_Z stub: its noise-free output is the true mean
        class TrueMean(torch.nn.Module):
            def __init__(self):
                super().__init__()
                from voila.learning.nets import Normalizer

                self.cond_norm, self.x_norm = Normalizer(2), Normalizer(2)

            def forward_normalized(self, c_n, a_, omega):
                return torch.stack([torch.sin(2 * c_n[:, 0]) + 0.3 * a_, c_n[:, 1] * c_n[:, 0] + 0.5 * c_n[:, 1]], 1)

        m.set_observation_sampler(TrueMean())
        m.fit_residual_scale(s, a, o)
        assert torch.allclose(m.resid_std, torch.full((2,), NOISE), rtol=0.1)
    held_s, held_a, held_o, held_mean = toy(64, g)
    with torch.no_grad():
        before = top1(m.pair_logits(held_s, held_a, held_o))
    cfg = ComponentConfig(width=64, num_layers=3, steps=400, batch_size=64, lr=3e-3, warmup_steps=20)
    params = list(m.net.parameters()) + ([m.quad] if residual else [])
    fit("lik", m, lambda i, gen: info_nce(m.pair_logits(s[i], a[i], o[i])), 8000, cfg, tmp_path, params=params)
    with torch.no_grad():
        L = m.pair_logits(held_s, held_a, held_o)
    exact = top1(exact_logits(held_mean, held_o))
    learned = top1(L)
    # 64 candidates: chance is 1/64; the exact Gaussian gets ~0.95 here
    assert learned > 0.6 and learned > exact - 0.3, (learned, exact, before)
    # learned scores over candidate observations rank like the exact log-likelihood
    e = exact_logits(held_mean, held_o)
    rank = lambda x: x.argsort(1).argsort(1).float()  # noqa: E731
    rl, re = rank(L), rank(e)
    rl, re = rl - rl.mean(1, keepdim=True), re - re.mean(1, keepdim=True)
    spearman = float(((rl * re).sum(1) / (rl.norm(dim=1) * re.norm(dim=1))).mean())
    print(f"InfoNCE (residual={residual}): top-1 {learned:.3f} (exact {exact:.3f}, before {before:.3f}), spearman {spearman:.3f}")
    assert spearman > 0.8, spearman


@pytest.mark.parametrize("residual", [False, True])
def test_trained_l_ranks_the_true_state_first_for_each_observation(residual, tmp_path):
    """What the filter asks of l: one observation o (taken after action a), many candidate states;
    the true state must score highest. 200 observations, each against its true state and 31
    other held-out states in shuffled order, all with that observation's action."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    s, a, o, _ = toy(8000, g)
    m = LikelihoodModel(2, 2, 3, width=64, num_layers=3, residual=residual)
    m.state_norm.fit(s)
    m.obs_norm.fit(o)
    if residual:  # f_Z: a one-step sampler fitted to the toy's mean (its noise-free output is all l uses)
        from voila.learning.distill import DistilledSampler

        f_z = DistilledSampler(2, 2, 3, width=64, num_layers=2)
        f_z.cond_norm.fit(s)
        f_z.x_norm.fit(o)
        fit("f_z", f_z, lambda i, gen: ((f_z(s[i], a[i], torch.zeros(len(i), 2)) - o[i]) ** 2).mean(), 8000,
            ComponentConfig(width=64, num_layers=2, steps=600, batch_size=128, lr=3e-3, warmup_steps=20), tmp_path)
        m.set_observation_sampler(f_z.requires_grad_(False))
        m.fit_residual_scale(s, a, o)
    cfg = ComponentConfig(width=64, num_layers=3, steps=400, batch_size=64, lr=3e-3, warmup_steps=20)
    params = list(m.net.parameters()) + ([m.quad] if residual else [])
    fit("lik", m, lambda i, gen: info_nce(m.pair_logits(s[i], a[i], o[i])), 8000, cfg, tmp_path, params=params)
    M, K = 200, 32
    held_s, held_a, held_o, _ = toy(M * K, g)
    cand = held_s.reshape(M, K, 2)  # row j: observation j's true state first, then 31 others
    perm = torch.argsort(torch.rand(M, K, generator=g), dim=1)
    cand = cand.gather(1, perm[..., None].expand(M, K, 2))  # shuffled: the true state at column truth
    truth = perm.argsort(dim=1)[:, 0]
    obs, act = held_o.reshape(M, K, 2)[:, 0], held_a.reshape(M, K)[:, 0]
    with torch.no_grad():
        learned = m(cand.reshape(-1, 2), act.repeat_interleave(K), obs.repeat_interleave(K, 0)).reshape(M, K)
    exact = -((obs[:, None, :] - toy_mean(cand.reshape(-1, 2), act.repeat_interleave(K)).reshape(M, K, 2)) ** 2).sum(-1)
    acc = float((learned.argmax(1) == truth).float().mean())
    acc_exact = float((exact.argmax(1) == truth).float().mean())
    print(f"state ranking (residual={residual}): top-1 {acc:.3f}, exact {acc_exact:.3f}, chance {1 / K:.3f}")
    # chance is 1/32: 6 +- 2.5 of 200 hits; 0.5 is 38 standard deviations above it
    assert acc > 0.5 and acc > acc_exact - 0.25, (acc, acc_exact)


def test_a_whitened_residual_has_unit_covariance_where_the_dimensions_are_correlated():
    from voila.learning.distill import DistilledSampler

    g = torch.Generator().manual_seed(0)
    n, X = 20000, 3
    s, a = torch.randn(n, 2, generator=g), torch.zeros(n, dtype=torch.long)
    mix = torch.tensor([[1.0, 0.0, 0.0], [0.9, 0.3, 0.0], [0.9, 0.1, 0.2]])  # one shared direction, like brightness
    x = torch.randn(n, X, generator=g) @ mix.T * 0.1  # f_Z below outputs 0: x is the residual
    f_z = DistilledSampler(2, X, 1, width=16, num_layers=2)
    torch.nn.init.zeros_(f_z.net.body[-1].weight)
    torch.nn.init.zeros_(f_z.net.body[-1].bias)
    for whiten in (False, True):
        m = LikelihoodModel(2, X, 1, width=16, num_layers=2, whiten=whiten)
        m.set_observation_sampler(f_z)
        m.obs_norm.fit(x)
        m.fit_residual_scale(s, a, x)
        r = m._residual(x - m.mu(s, a))
        cov = torch.cov(r.T)
        if whiten:
            assert torch.allclose(cov, torch.eye(X), atol=0.08)
        else:  # scaled per dimension: unit variances, the correlation left in
            assert torch.allclose(cov.diagonal(), torch.ones(X), atol=0.08) and float(cov[0, 1]) > 0.8
