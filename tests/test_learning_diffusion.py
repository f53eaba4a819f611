"""Conditional diffusion (v-prediction, cosine schedule, DDIM) and its distillation, on a known 2-D mixture."""

import math

import pytest
import torch

from voila.learning.assess import energy_distance
from voila.learning.config import ComponentConfig
from voila.learning.diffusion import DiffusionSampler, alpha_sigma
from voila.learning.distill import DistilledSampler, ode_targets
from voila.learning.trainer import fit

SEP, STD = 1.5, 0.15


def mixture(c: torch.Tensor, a: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """x | (c, a): two modes at (c, 0) +- SEP * e_a (e_0 = x-axis, e_1 = y-axis), std STD: ``[B, 2]``."""
    n = c.shape[0]
    sign = torch.randint(2, (n,), generator=g).float() * 2 - 1
    axis = torch.stack([1 - a.float(), a.float()], dim=1)
    centre = torch.stack([c[:, 0], torch.zeros(n)], dim=1)
    return centre + SEP * sign[:, None] * axis + STD * torch.randn(n, 2, generator=g)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    n = 6000
    c = torch.rand(n, 1, generator=g) * 2 - 1
    a = torch.randint(2, (n,), generator=g)
    x = mixture(c, a, g)
    model = DiffusionSampler(1, 2, 2, width=128, num_layers=3, time_dim=16)
    model.fit_normalizers(c, x)
    cfg = ComponentConfig(width=128, num_layers=3, steps=1200, batch_size=256, lr=2e-3, warmup_steps=50)
    fit("mixture", model, lambda i, gen: model.loss(c[i], a[i], x[i], gen), n, cfg, tmp_path_factory.mktemp("m"))
    return model, c, a


def conditions(g, m=16, k=256):
    c = (torch.rand(m, 1, generator=g) * 2 - 1).repeat_interleave(k, 0)
    a = torch.arange(m).remainder(2).repeat_interleave(k)
    return c, a, m, k


def test_cosine_schedule_ends():
    a0, s0 = alpha_sigma(torch.tensor([0.0]))
    a1, s1 = alpha_sigma(torch.tensor([1.0]))
    assert float(a0) > 0.999 and float(s0) < 0.02
    assert abs(float(a1)) < 1e-6 and abs(float(s1) - 1) < 1e-6
    taus = torch.linspace(0, 1, 50)
    al, si = alpha_sigma(taus)
    assert torch.allclose(al**2 + si**2, torch.ones(50), atol=1e-6)
    assert bool((al[1:] < al[:-1]).all())


def test_diffusion_learns_the_mixture(trained):
    model, _, _ = trained
    g = torch.Generator().manual_seed(1)
    c, a, m, k = conditions(g)
    truth = mixture(c, a, g).reshape(m, k, 2)
    truth2 = mixture(c, a, g).reshape(m, k, 2)
    with torch.no_grad():
        samples = model.sample(c, a, torch.randn(m * k, 2, generator=g), steps=25).reshape(m, k, 2)
    # a unimodal Gaussian with each condition's true mean and covariance: what a regression cannot beat
    flat = truth2.reshape(m, k, 2)
    mean, cov = flat.mean(1, keepdim=True), torch.einsum("mki,mkj->mij", flat - flat.mean(1, keepdim=True),
                                                         flat - flat.mean(1, keepdim=True)) / (k - 1)
    gauss = mean + torch.einsum("mij,mkj->mki", torch.linalg.cholesky(cov), torch.randn(m, k, 2, generator=g))
    d_model = float(energy_distance(samples, truth).mean())
    d_floor = float(energy_distance(truth2, truth).mean())
    d_gauss = float(energy_distance(gauss, truth).mean())
    print(f"mixture: energy distance model {d_model:.4f}, simulator floor {d_floor:.4f}, Gaussian fit {d_gauss:.4f}")
    assert d_model < 0.1, (d_model, d_floor, d_gauss)
    assert d_model < 0.25 * d_gauss, (d_model, d_gauss)
    # both modes are populated: about half of the samples on each side of the condition's centre
    axis_coord = torch.where(a.reshape(m, k) == 0, samples[..., 0] - c.reshape(m, k), samples[..., 1])
    frac = (axis_coord > 0).float().mean(1)
    assert float((frac - 0.5).abs().max()) < 0.2


def test_ode_sampler_is_deterministic_in_omega(trained):
    model, _, _ = trained
    g = torch.Generator().manual_seed(2)
    c, a, m, k = conditions(g, 4, 8)
    omega = torch.randn(m * k, 2, generator=g)
    with torch.no_grad():
        assert torch.equal(model.sample(c, a, omega, 10), model.sample(c, a, omega, 10))
        one = model.sample(c, a, omega, 1)
    assert one.shape == (m * k, 2) and bool(torch.isfinite(one).all())
    with pytest.raises(ValueError, match="at least one step"):
        model.sample(c, a, omega, 0)


def test_distillation_matches_its_teacher(trained, tmp_path):
    teacher, c, a = trained
    g = torch.Generator().manual_seed(3)
    reps = 3
    c_rep, a_rep = c.repeat(reps, 1), a.repeat(reps)
    omega, x_hat = ode_targets(teacher, c_rep, a_rep, steps=10, generator=g, batch_size=4096)
    student = DistilledSampler(1, 2, 2, width=128, num_layers=3)
    student.copy_normalizers(teacher)
    c_n = teacher.cond_norm(c_rep)
    cfg = ComponentConfig(width=128, num_layers=3, steps=1500, batch_size=256, lr=2e-3, warmup_steps=50)
    fit("student", student,
        lambda i, gen: ((student.forward_normalized(c_n[i], a_rep[i], omega[i]) - x_hat[i]) ** 2).mean(),
        c_rep.shape[0], cfg, tmp_path)
    cc, aa, m, k = conditions(g)
    om = torch.randn(m * k, 2, generator=g)
    with torch.no_grad():
        t_out = teacher.sample(cc, aa, om, 10)
        s_out = student(cc, aa, om)
    truth = mixture(cc, aa, g).reshape(m, k, 2)
    d_teacher = float(energy_distance(t_out.reshape(m, k, 2), truth).mean())
    d_student = float(energy_distance(s_out.reshape(m, k, 2), truth).mean())
    # most samples land on the teacher's own output for the same omega (a one-step map of the ODE)
    err = (s_out - t_out).norm(dim=1)
    print(f"distillation: teacher {d_teacher:.4f}, student {d_student:.4f}, median |student - teacher| {float(err.median()):.4f}")
    assert float(err.median()) < 0.15 * SEP, float(err.median())
    assert d_student <= 1.5 * d_teacher + 0.02, (d_student, d_teacher)
    assert math.isfinite(d_student)


def test_held_rows_are_unmoved_rows_of_actions_that_usually_move():
    from voila.learning.training import boosted_rows, held_rows

    # action 0 moves in 3 of 4 rows (one held), action 1 never moves (a STAY): only row 3 is held
    delta = torch.tensor([[0.1, 0.0], [0.0, 0.1], [0.1, 0.1], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    a = torch.tensor([0, 0, 0, 0, 1, 1])
    held = held_rows(delta, a, num_actions=3)
    assert held.tolist() == [False, False, False, True, False, False]
    rows = boosted_rows(held, 4.0)
    assert sorted(rows.tolist()) == [0, 1, 2, 3, 3, 3, 3, 4, 5]
    assert torch.equal(boosted_rows(held, 1.0), torch.arange(6))
    with pytest.raises(ValueError, match="transition_held_boost must be >= 1"):
        boosted_rows(held, 0.4)


def test_a_centred_sampler_gets_a_small_noise_on_a_large_signal_right(tmp_path):
    """x = 3 sin(3c) + N(0, 0.01^2) over c in [-1, 1] (noise 1% of the signal's spread): centred on a
    fitted mean and scaled by the residual's robust spread, the diffusion model's samples have
    the noise's sd within 15% and a mean within 0.005 of the truth."""
    from voila.learning.regression import MeanRegressor

    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    n, noise = 8000, 0.01
    c = torch.rand(n, 1, generator=g) * 2 - 1
    a = torch.zeros(n, dtype=torch.int64)
    signal = lambda c: 3 * torch.sin(3 * c)  # noqa: E731
    x = signal(c) + noise * torch.randn(n, 1, generator=g)
    cfg = ComponentConfig(width=64, num_layers=3, steps=1500, batch_size=256, lr=3e-3, warmup_steps=50)
    mean = MeanRegressor(1, 1, 1, 64, 3)
    mean.fit_normalizers(c, x)
    fit("mean", mean, lambda i, gen: mean.loss(c[i], a[i], x[i]), n, cfg, tmp_path)
    r = x - mean.in_chunks(c, a)
    model = DiffusionSampler(1, 1, 1, width=64, num_layers=3, time_dim=16)
    model.fit_normalizers(c, r, robust_x=True)
    fit("residual", model, lambda i, gen: model.loss(c[i], a[i], r[i], gen), n, cfg, tmp_path)
    cc = torch.linspace(-0.9, 0.9, 8)[:, None].repeat_interleave(512, 0)
    aa = torch.zeros(cc.shape[0], dtype=torch.int64)
    with torch.no_grad():
        out = (mean(cc, aa) + model.sample(cc, aa, torch.randn(cc.shape[0], 1, generator=g), 25)).reshape(8, 512)
    sd = out.std(dim=1)
    err = (out.mean(dim=1) - signal(cc[::512, 0])).abs()
    assert bool(((sd > 0.85 * noise) & (sd < 1.15 * noise)).all()), sd
    assert float(err.max()) < 0.005, err


def test_distillation_targets_are_reused_only_for_the_teacher_that_made_them(tmp_path, monkeypatch):
    from voila.learning import training
    from voila.learning.config import FAST
    from voila.learning.trainer import save_component

    (tmp_path / "checkpoints").mkdir()
    teacher = DiffusionSampler(1, 2, 2, width=16, num_layers=2, time_dim=8)
    c, a = torch.rand(50, 1), torch.randint(2, (50,))
    teacher.fit_normalizers(c, torch.randn(50, 2))
    calls = []
    real = training.ode_targets
    monkeypatch.setattr(training, "ode_targets", lambda *args, **kw: calls.append(1) or real(*args, **kw))
    cfg = FAST.replace(distill_ode_steps=2, distill_targets_per_row=1)

    def targets():
        return training._distill_targets(tmp_path, "m_distilled", teacher, c, a, cfg, seed=0)[3]

    save_component(tmp_path, "m_diffusion", teacher, {"module": teacher.config()})
    first = targets()
    assert torch.equal(targets(), first) and len(calls) == 1  # the cache
    with torch.no_grad():
        teacher.denoiser.body[-1].bias.add_(1.0)  # a retrained teacher
    save_component(tmp_path, "m_diffusion", teacher, {"module": teacher.config()})
    second = targets()
    assert len(calls) == 2 and not torch.allclose(second, first)


def test_jittered_distillation_conditions_move_only_the_copies_and_the_moving_dims():
    """The first copy of each row is the row; the others move by N(0, (jitter std_d)^2) on the
    continuous and angle dims (angles wrapped), never on static ones; no kinds: nothing moves."""
    from voila.learning.training import jittered_conditions

    g = torch.Generator().manual_seed(0)
    c = torch.rand(20000, 3) * torch.tensor([2.0, 6.0, 1.0]) - torch.tensor([0.0, 3.0, 0.0])
    std = torch.tensor([0.5, 1.0, 2.0])
    out = jittered_conditions(c, 3, 0.1, std, ("continuous", "angle", "static"), g)
    assert out.shape == (60000, 3) and torch.equal(out[:20000], c) and torch.equal(out[:, 2], c[:, 2].repeat(3))
    moved = out[20000:, 0] - c[:, 0].repeat(2)
    assert abs(float(moved.std()) / 0.05 - 1) < 0.03 and abs(float(moved.mean())) < 0.002
    turned = torch.remainder(out[20000:, 1] - c[:, 1].repeat(2) + math.pi, 2 * math.pi) - math.pi
    assert abs(float(turned.std()) / 0.1 - 1) < 0.03
    assert float(out[:, 1].abs().max()) <= math.pi and float(out[20000:, 1].abs().max()) > 2.9  # wrapped, not clipped
    assert torch.equal(jittered_conditions(c, 3, 0.1, std, None, g), c.repeat(3, 1))
    assert torch.equal(jittered_conditions(c, 3, 0.0, std, ("continuous",) * 3, g), c.repeat(3, 1))
    from voila.learning.config import FAST

    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="transition_distill_jitter must be a finite sd >= 0"):
            FAST.override({"transition_distill_jitter": bad})


def test_distillation_targets_are_made_again_for_another_jitter(tmp_path, monkeypatch):
    from voila.learning import training
    from voila.learning.config import FAST
    from voila.learning.trainer import save_component

    (tmp_path / "checkpoints").mkdir()
    teacher = DiffusionSampler(1, 2, 2, width=16, num_layers=2, time_dim=8)
    c, a = torch.rand(50, 1), torch.randint(2, (50,))
    teacher.fit_normalizers(c, torch.randn(50, 2))
    save_component(tmp_path, "m_diffusion", teacher, {"module": teacher.config()})
    calls = []
    real = training.ode_targets
    monkeypatch.setattr(training, "ode_targets", lambda *args, **kw: calls.append(1) or real(*args, **kw))
    plain = FAST.replace(distill_ode_steps=2, distill_targets_per_row=2)
    jittered = plain.replace(transition_distill_jitter=0.2)
    c0 = training._distill_targets(tmp_path, "m_distilled", teacher, c, a, plain, 0, ("continuous",))[0]
    c1 = training._distill_targets(tmp_path, "m_distilled", teacher, c, a, jittered, 0, ("continuous",))[0]
    c2 = training._distill_targets(tmp_path, "m_distilled", teacher, c, a, jittered, 0, ("continuous",))[0]
    assert len(calls) == 2 and torch.equal(c0, c.repeat(2, 1)) and torch.equal(c1, c2)
    assert torch.equal(c1[:50], c) and not torch.equal(c1[50:], c)


def test_a_robust_normaliser_scales_by_the_core_not_the_outliers():
    from voila.learning.nets import Normalizer

    g = torch.Generator().manual_seed(0)
    x = torch.randn(20000, 2, generator=g) * torch.tensor([0.01, 2.0])
    x[:1000, 0] = 5.0  # 5% far misses in the first dimension
    robust, plain = Normalizer(2).fit(x, robust=True), Normalizer(2).fit(x)
    assert abs(float(robust.std[0]) / 0.01 - 1) < 0.1 and float(plain.std[0]) > 100 * 0.01
    assert abs(float(robust.std[1]) / 2.0 - 1) < 0.05 and abs(float(robust.mean[0])) < 0.002


def test_turning_on_a_component_a_profile_leaves_out_needs_its_whole_config():
    from voila.learning.config import FAST

    off = FAST.override({"observation_mean": None})
    assert off.observation_mean is None
    with pytest.raises(ValueError, match=r"'observation_mean' is off in this profile: to turn it on give all of"):
        off.override({"observation_mean": {"steps": 10}})
    on = off.override({"observation_mean": {"width": 8, "num_layers": 1, "steps": 3, "batch_size": 4, "lr": 1e-3}})
    assert (on.observation_mean.width, on.observation_mean.warmup_steps) == (8, 200)
    with pytest.raises(ValueError, match="unknown training option 'nope'"):
        FAST.override({"nope": 1})


@pytest.mark.parametrize("fast", [True, False])
def test_amp_auto_trains_under_bfloat16_only_where_it_is_fast(tmp_path, monkeypatch, fast):
    """The paper profile's networks train with ``amp="auto"``: bfloat16 autocast where the device
    has fast bfloat16 (``ops.bfloat16_is_fast``), float32 elsewhere (on an AVX2 CPU autocast makes
    a step ~25x slower); the summary says which ran, the loss sees the dtype; bad values refused."""
    import voila.ops
    from voila.learning.config import PAPER

    assert {getattr(PAPER, k).amp for k in ("transition_diffusion", "transition_distilled", "observation_diffusion",
                                             "observation_distilled", "likelihood", "observation_mean")} == {"auto"}
    monkeypatch.setattr(voila.ops, "bfloat16_is_fast", lambda device="cpu": fast)
    net = torch.nn.Linear(3, 1)
    dtypes = []

    def loss(i, gen):
        out = net(torch.ones(len(i), 3))
        dtypes.append(out.dtype)
        return out.float().pow(2).mean()

    cfg = ComponentConfig(width=4, num_layers=1, steps=2, batch_size=4, lr=1e-3, warmup_steps=1, amp="auto")
    summary = fit("net", net, loss, 8, cfg, tmp_path)
    assert summary["amp"] is fast and set(dtypes) == {torch.bfloat16 if fast else torch.float32}
    assert ComponentConfig(width=4, num_layers=1, steps=2, batch_size=4, lr=1e-3, amp=True).uses_amp("cpu")
    for bad in ("yes", 1, None):
        with pytest.raises(ValueError, match=r'amp must be true, false or "auto"'):
            ComponentConfig(width=4, num_layers=1, steps=2, batch_size=4, lr=1e-3, amp=bad)


def test_observation_mean_l1_fits_the_median_reading_where_l2_fits_the_mean(tmp_path):
    """x = 3 sin(3c) + N(0, 0.01^2), and 5% of the readings drop out to 5 (a sensor's max range):
    least squares centres mu ~0.1-0.3 above the signal (the mean of the mixture), least absolute
    deviations on the signal (the median); an unknown loss is refused, naming the known ones."""
    from voila.learning.config import FAST
    from voila.learning.regression import MeanRegressor

    g = torch.Generator().manual_seed(1)
    n = 8000
    c = torch.rand(n, 1, generator=g) * 2 - 1
    a = torch.zeros(n, dtype=torch.int64)
    signal = 3 * torch.sin(3 * c)
    x = torch.where(torch.rand(n, 1, generator=g) < 0.05, torch.full_like(c, 5.0),
                    signal + 0.01 * torch.randn(n, 1, generator=g))
    cfg = ComponentConfig(width=64, num_layers=3, steps=1500, batch_size=256, lr=3e-3, warmup_steps=50)
    cc = torch.linspace(-0.9, 0.9, 64)[:, None]
    bias = {}
    for kind in ("l1", "l2"):
        torch.manual_seed(0)
        mean = MeanRegressor(1, 1, 1, 64, 3)
        mean.fit_normalizers(c, x)
        fit(f"mean_{kind}", mean, lambda i, gen: mean.loss(c[i], a[i], x[i], kind), n, cfg, tmp_path)
        with torch.no_grad():
            bias[kind] = (mean(cc, torch.zeros(64, dtype=torch.int64)) - 3 * torch.sin(3 * cc))[:, 0]
    assert float(bias["l1"].abs().median()) < 0.02, bias["l1"]
    assert float(bias["l2"].median()) > 0.08, bias["l2"]  # 0.05 x (5 - signal): 0.1 to 0.4
    with pytest.raises(ValueError, match="unknown observation mean loss 'l3'; known: l2, l1"):
        mean.loss(c[:4], a[:4], x[:4], "l3")
    with pytest.raises(ValueError, match="unknown observation_mean_loss 'huber'; known: l2, l1"):
        FAST.override({"observation_mean_loss": "huber"})
