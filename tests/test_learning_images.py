"""Image observations in the specs' layout, uint8 [C, H, W]: a synthetic RGB world, trained end to end."""

import json

import pytest
import torch

from voila.learning import FAST, load_world_model, train_world_model
from voila.learning.autoencoder import ConvObservationAutoencoder
from voila.learning.config import ComponentConfig
from voila.learning.data import collect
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
    assert wm.image and wm.autoencoder.feature_shape == (64, 4, 4)
    g = torch.Generator().manual_seed(0)
    s = torch.rand(48, 2, generator=g)
    a = torch.randint(4, (48,), generator=g)
    o = wm.sample_observations(s, a, torch.Generator().manual_seed(1))
    assert o.shape == (48, 3, SIZE, SIZE) and o.dtype == torch.uint8
    real = ColourBlobWorld().sample_observations(s, a, torch.Generator().manual_seed(2))
    for obs in (o, real):  # sampled and simulated images go through the same path
        ll = wm.log_likelihood(s, a, obs)
        assert ll.shape == (48,) and ll.dtype == torch.float32 and bool(torch.isfinite(ll).all())
    one = real[:1].expand(48, 3, SIZE, SIZE)  # the filter's call: one image, many particles
    assert torch.allclose(wm.log_likelihood(s, a, one), wm.log_likelihood(s, a, one.contiguous()), atol=1e-4)
    # the autoencoder reconstructs the colour images better than their mean image does
    with torch.no_grad():
        rec = wm.autoencoder.decode(s, a, wm.autoencoder.encode(s, a, real))
    target = real.float() / 255
    assert rec.shape == target.shape
    assert float(((rec - target) ** 2).mean()) < 0.7 * float(((target.mean(0, keepdim=True) - target) ** 2).mean())
    with pytest.raises(TypeError, match="uint8"):
        wm.log_likelihood(s, a, real.float())


def test_channels_last_images_are_refused_with_the_fix():
    with pytest.raises(ValueError, match=r"\[C, H, W\].*permute\(2, 0, 1\)"):
        ConvObservationAutoencoder((SIZE, SIZE, 3), state_dim=2, num_actions=4)
    with pytest.raises(ValueError, match=r"\[C, H, W\]"):
        ConvObservationAutoencoder((SIZE, SIZE), state_dim=2, num_actions=4)
