"""Fourier features of a condition: the two layouts, their errors, and what the axes layout is for."""

import math

import pytest
import torch

from voila.learning.config import FAST, PAPER, TrainConfig
from voila.learning.nets import FourierFeatures
from voila.learning.world_model import build_components


def test_gaussian_layout_draws_random_directions_at_the_scale():
    f = FourierFeatures(3, 4000, 2.5, seed=0)
    assert f.w.shape == (3, 2000) and f.out_dim == 3 + 4000
    assert abs(float(f.w.std()) - 2.5) < 0.1  # 6,000 N(0, 2.5^2) draws: sd of the sd ~0.02
    assert (f.w != 0).all()  # every column mixes every dimension


def test_axes_layout_puts_each_column_on_one_dimension_with_geometric_frequencies():
    f = FourierFeatures(3, 128, 16.0, layout="axes")
    per_dim = 128 // 2 // 3
    assert f.w.shape == (3, 3 * per_dim) and f.out_dim == 3 + 2 * 3 * per_dim
    assert ((f.w != 0).sum(dim=0) == 1).all()
    for d in range(3):
        freqs = f.w[d, d * per_dim:(d + 1) * per_dim]
        assert float(freqs[0]) == pytest.approx(0.25) and float(freqs[-1]) == pytest.approx(16.0)
        ratios = freqs[1:] / freqs[:-1]
        assert torch.allclose(ratios, ratios[0].expand_as(ratios), rtol=1e-4)
    c = torch.randn(5, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    proj = 2 * math.pi * c @ f.w.double()
    assert torch.allclose(f(c.float()).double(), torch.cat([c, torch.sin(proj), torch.cos(proj)], dim=1), atol=1e-4)


def test_axes_features_represent_a_step_along_one_axis_that_random_directions_blur():
    """A wall parallel to an axis: o = 1[x > 0.3] over the plane, fitted by least squares on the
    features. The axes layout needs no combination of directions and fits it ~4x better (held-out
    RMS 0.06 against 0.26 over seeds 0-4)."""
    g = torch.Generator().manual_seed(7)
    c = torch.rand(4000, 2, generator=g) * 4 - 2
    y = (c[:, 0] > 0.3).double()
    rms = {}
    for layout in ("gaussian", "axes"):
        f = FourierFeatures(2, 64, 8.0, seed=7, layout=layout)
        X = torch.cat([f(c).double(), torch.ones(4000, 1, dtype=torch.double)], dim=1)
        beta = torch.linalg.lstsq(X[:3000], y[:3000, None]).solution
        rms[layout] = float(((X[3000:] @ beta).squeeze(1) - y[3000:]).pow(2).mean().sqrt())
    assert rms["axes"] < 0.5 * rms["gaussian"], rms


@pytest.mark.parametrize("kwargs, message", [
    ({"layout": "grid"}, "unknown Fourier feature layout 'grid'; known: gaussian, axes"),
    ({"layout": "axes", "num": 4}, "need num >= 2 x the condition's 3 dimensions"),
    ({"layout": "axes", "scale": 0.2}, "scale must exceed 0.25"),
])
def test_bad_layouts_say_what_to_fix(kwargs, message):
    args = {"dim": 3, "num": 64, "scale": 8.0, **kwargs}
    with pytest.raises(ValueError, match=message):
        FourierFeatures(**args)


def test_profiles_give_transitions_axes_features_and_observations_gaussian_ones():
    meta = {"state_dim": 2, "num_actions": 9, "obs_shape": [4], "state_kinds": ["continuous"] * 2}
    for cfg in (FAST, PAPER):
        comps = build_components(meta, cfg)
        for name in ("transition_diffusion", "transition_distilled"):
            assert comps[name].features.layout == "axes" and comps[name].config()["fourier_layout"] == "axes"
        for name in ("observation_mean", "observation_diffusion", "observation_distilled"):
            assert comps[name].features.layout == "gaussian"


def test_configs_saved_before_layouts_existed_load_as_gaussian():
    old = FAST.to_dict()
    del old["fourier_layout"], old["observation_fourier_layout"]
    cfg = TrainConfig.from_dict(old)
    assert cfg.fourier_layout == "gaussian" and cfg.observation_fourier_layout is None
