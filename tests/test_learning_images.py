"""Image observations in the specs' layout, uint8 [C, H, W]: a synthetic RGB world, trained end to end."""

import json

import pytest
import torch

from voila.learning import FAST, load_world_model, train_world_model
from voila.learning.autoencoder import ConvObservationAutoencoder
from voila.learning.config import ComponentConfig
from voila.learning.data import collect
from voila.belief import FilterConfig, ParticleBelief
from voila.planning.vopp import VOPP, VOPPConfig
from voila.pomdp import Task, WorldModel

SIZE = 32


class ColourBlobWorld(WorldModel):
    """State (x, y) in [0, 1]^2, 4 moves of 0.1 (clamped); o: a uint8 [3, 32, 32] image of a blob
    at (x, y), red where x is large, blue where it is small, green everywhere, plus pixel noise."""

    state_dim, obs_shape, num_actions = 2, (3, SIZE, SIZE), 4

    def sample_next_states(self, states, actions, generator=None):
        moves = torch.tensor([[0.1, 0], [-0.1, 0], [0, 0.1], [0, -0.1]], dtype=states.dtype)
        return (states + moves[actions]).clamp(0, 1)

    def sample_observations(self, next_states, actions, generator=None):
        grid = (torch.arange(SIZE, dtype=torch.float32) + 0.5) / SIZE
        x, y = next_states[:, 0, None, None].float(), next_states[:, 1, None, None].float()
        blob = torch.exp(-((grid[None, None, :] - x) ** 2 + (grid[None, :, None] - y) ** 2) / (2 * 0.12**2))
        img = torch.stack([blob * x, blob, blob * (1 - x)], dim=1)  # [B, 3, H, W]
        img = img + 0.03 * torch.randn(img.shape, generator=generator)
        return (img.clamp(0, 1) * 255).round().to(torch.uint8)

    def log_likelihood(self, next_states, actions, observations):
        raise NotImplementedError


class FreeTask(Task):
    discount, max_steps, num_actions = 0.99, 40, 4

    def sample_initial_states(self, n, generator=None, device=None):
        return torch.rand(n, 2, generator=generator)

    def reward(self, states, actions, next_states):
        return torch.zeros(states.shape[0])

    def is_terminal(self, next_states):
        return torch.zeros(next_states.shape[0], dtype=torch.bool)


def tiny():
    c = lambda w, s, b=64: ComponentConfig(width=w, num_layers=2, steps=s, batch_size=b, lr=2e-3, warmup_steps=10)  # noqa: E731
    return FAST.replace(
        profile="tiny",
        transition_diffusion=c(32, 40), transition_distilled=c(32, 40),
        observation_mean=c(64, 150), observation_diffusion=c(64, 150), observation_distilled=c(64, 150),
        likelihood=c(32, 100, 32), autoencoder=c(64, 300, 32),
        distill_ode_steps=4, distill_targets_per_row=1, latent_dim=8)


pytestmark = pytest.mark.usefixtures("one_thread")


def test_rgb_images_channels_first_end_to_end(tmp_path):
    data = collect(ColourBlobWorld(), FreeTask(), 1500, seed=0, num_envs=50, problem="colour-blob")
    assert data.header["obs_dtype"] == "uint8" and data.observations.shape[1:] == (3, SIZE, SIZE)
    torch.manual_seed(0)
    summary = train_world_model(data, tmp_path / "m", tiny())
    assert "autoencoder" in summary["components_s"]
    meta = json.loads((tmp_path / "m" / "model.json").read_text())
    assert meta["obs_dtype"] == "uint8" and meta["obs_shape"] == [3, SIZE, SIZE] and "image" not in meta
    wm = load_world_model(tmp_path / "m")
    assert wm.image and wm.autoencoder.feature_shape == (64, 4, 4) and wm.latent_shape == (8,)
    g = torch.Generator().manual_seed(0)
    s = torch.rand(48, 2, generator=g)
    a = torch.randint(4, (48,), generator=g)
    o = wm.sample_observations(s, a, torch.Generator().manual_seed(1))
    assert o.shape == (48, 3, SIZE, SIZE) and o.dtype == torch.uint8
    z = wm.sample_latents(s, a, torch.Generator().manual_seed(1))
    assert z.shape == (48, 8) and z.dtype == torch.float32
    real = ColourBlobWorld().sample_observations(s, a, torch.Generator().manual_seed(2))
    # one representation: an image's score is its latent's score, whichever state is hypothesised
    ll = wm.log_likelihood(s, a, real)
    assert ll.shape == (48,) and ll.dtype == torch.float32 and bool(torch.isfinite(ll).all())
    assert torch.allclose(ll, wm.latent_log_likelihood(s, a, wm.encode_observations(real, a)), atol=1e-5)
    one = real[:1].expand(48, 3, SIZE, SIZE)  # the filter's call: one image, many particles, encoded once
    z_one = wm.encode_observations(one, torch.full((48,), 2))
    assert z_one.shape == (48, 8) and bool((z_one == z_one[:1]).all())
    assert torch.allclose(wm.log_likelihood(s, torch.full((48,), 2), one),
                          wm.log_likelihood(s, torch.full((48,), 2), one.contiguous()), atol=1e-4)
    # the likelihood on latents ranks the state that made an image above a far one
    far = (s + 0.5).remainder(1.0)
    assert float((ll > wm.log_likelihood(far, a, real)).float().mean()) > 0.7
    # the autoencoder reconstructs the colour images better than their mean image does
    with torch.no_grad():
        rec = wm.autoencoder.decode(a, wm.autoencoder.encode(a, real))
    target = real.float() / 255
    assert rec.shape == target.shape
    assert float(((rec - target) ** 2).mean()) < 0.7 * float(((target.mean(0, keepdim=True) - target) ** 2).mean())
    with pytest.raises(TypeError, match="uint8"):
        wm.log_likelihood(s, a, real.float())
    with pytest.raises(TypeError, match="encode"):
        wm.latent_log_likelihood(s, a, real)
    with pytest.raises(ValueError, match=r"latents must have shape \[48, 8\]"):
        wm.latent_log_likelihood(s, a, z[:, :4])
    assert load_world_model(tmp_path / "m", dtype="bfloat16").sample_observations(s, a).dtype == torch.uint8

    # planner and filter work on the latents: the tree's branches hold z, not images
    belief = ParticleBelief(torch.rand(200, 2, generator=g))
    belief = belief.update(wm, 1, real[0], FilterConfig(lam=1.0), generator=g)
    assert belief.particles.shape == (200, 2)
    planner = VOPP(FreeTask(), wm, VOPPConfig(num_parallel_sims=64, max_depth=3, seed=0, simulations=256))
    action, info = planner.plan(belief, time_budget_s=30.0)
    assert 0 <= action < 4 and info["simulations"] == 256
    assert planner.tree["obs"].shape[1:] == (8,) and planner.tree["obs"].dtype == torch.float32


def test_channels_last_images_are_refused_with_the_fix():
    with pytest.raises(ValueError, match=r"\[C, H, W\].*permute\(2, 0, 1\)"):
        ConvObservationAutoencoder((SIZE, SIZE, 3), num_actions=4)
    with pytest.raises(ValueError, match=r"\[C, H, W\]"):
        ConvObservationAutoencoder((SIZE, SIZE), num_actions=4)
