"""The conditional observation autoencoder for image observations: z = E(s', a, o), o = D(s', a, z).

Architecture (the paper's, from VTS): three ELU conv layers of 16, 32 and 64 channels
(kernel 4, stride 2, padding 1, so each halves H and W), flattened, then an MLP of 2 x 512 over
``[conv(o); s'_norm; onehot(a)]`` to the latent z (64-D in the paper). The decoder mirrors it:
an MLP of 2 x 512 over ``[z; s'_norm; onehot(a)]`` to a 64-channel map, three transposed convs
back to the image, linear, clamped to [0, 1] when decoding (a sigmoid saturated and stalled
training on mostly dark images). Trained with
``L_rec = E ||o - D(s', a, E(s', a, o))||^2`` on pixels scaled to [0, 1], then frozen.

Images are uint8 ``[B, C, H, W]`` (the layout of ``ProblemSpec.obs_dtype == "uint8"``), scaled
to [0, 1] inside (:func:`to_unit`) and back to uint8 (:func:`to_uint8`) after decoding.
The conv trunk depends on o alone, so :meth:`ConvObservationAutoencoder.encode_features` can run
once per image and :meth:`encode_from_features` pair it with any (s', a): the likelihood uses
that to score one real image against many particles (and all B x B pairs in training).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from voila.learning.nets import ConditionedMLP, Normalizer


def to_unit(o: torch.Tensor) -> torch.Tensor:
    """uint8 images ``[B, C, H, W]`` -> float32 in [0, 1], same shape."""
    return o.to(torch.float32) / 255.0


def to_uint8(x: torch.Tensor) -> torch.Tensor:
    """float images in [0, 1] ``[B, C, H, W]`` -> uint8 (clamped, rounded), same shape."""
    return (x.clamp(0, 1) * 255.0).round().to(torch.uint8)


class ConvObservationAutoencoder(nn.Module):
    """E(s', a, o) -> z ``[B, latent_dim]`` and D(s', a, z) -> o ``[B, C, H, W]`` in [0, 1]."""

    def __init__(self, obs_shape: tuple[int, ...], state_dim: int, num_actions: int, latent_dim: int = 64,
                 width: int = 512, num_layers: int = 2, channels: tuple[int, ...] = (16, 32, 64)):
        super().__init__()
        self.obs_shape, self.state_dim, self.num_actions = tuple(obs_shape), state_dim, num_actions
        self.latent_dim, self.width, self.num_layers, self.channels = latent_dim, width, num_layers, tuple(channels)
        if len(self.obs_shape) != 3 or min(self.obs_shape[1:]) < 2 ** len(channels):
            raise ValueError(f"image observations must be laid out [C, H, W] with H, W >= {2 ** len(channels)} "
                             f"(one halving per conv layer), got {list(self.obs_shape)}; "
                             "a channels-last image needs .permute(2, 0, 1) in the problem's sensor")
        C, H, W = self.obs_shape
        convs: list[nn.Module] = []
        c_in = C
        for c in channels:
            convs += [nn.Conv2d(c_in, c, 4, stride=2, padding=1), nn.ELU()]
            c_in = c
        self.conv = nn.Sequential(*convs, nn.Flatten())
        with torch.no_grad():
            self.feature_shape = tuple(nn.Sequential(*convs)(torch.zeros(1, C, H, W)).shape[1:])
        feat = int(torch.tensor(self.feature_shape).prod())
        self.state_norm = Normalizer(state_dim)
        self.head = ConditionedMLP(feat + state_dim, num_actions, latent_dim, width, num_layers)
        self.dec_mlp = ConditionedMLP(latent_dim + state_dim, num_actions, feat, width, num_layers)
        deconvs: list[nn.Module] = []
        rev = list(channels[::-1]) + [C]
        for i in range(len(channels)):
            deconvs.append(nn.ConvTranspose2d(rev[i], rev[i + 1], 4, stride=2, padding=1))
            if i < len(channels) - 1:
                deconvs.append(nn.ELU())
        self.deconv = nn.Sequential(*deconvs)

    def encode_features(self, o: torch.Tensor) -> torch.Tensor:
        """conv(o): uint8 ``[B, C, H, W] -> [B, F]`` (independent of s', a)."""
        return self.conv(to_unit(o).to(self.head.inp.weight.dtype))

    def encode_from_features(self, feats: torch.Tensor, s_n: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """z = head([feats; s'_norm; onehot(a)]): ``[B, F], [B, S], [B] -> [B, latent_dim]``."""
        dtype = self.head.inp.weight.dtype
        return self.head(torch.cat([feats.to(dtype), s_n.to(dtype)], dim=1), a)

    def encode(self, s: torch.Tensor, a: torch.Tensor, o: torch.Tensor) -> torch.Tensor:
        """z = E(s', a, o): ``[B, S], [B], uint8 [B, C, H, W] -> [B, latent_dim]``."""
        return self.encode_from_features(self.encode_features(o), self.state_norm(s.to(torch.float32)), a)

    def decode(self, s: torch.Tensor, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """o = D(s', a, z): ``[B, S], [B], [B, latent_dim] -> [B, C, H, W]`` in [0, 1] (float32)."""
        return self.decode_raw(s, a, z).clamp(0, 1)

    def decode_raw(self, s: torch.Tensor, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """D's linear output before clamping to [0, 1] (no sigmoid: it saturates and stalls training)."""
        dtype = self.dec_mlp.inp.weight.dtype
        s_n = self.state_norm(s.to(torch.float32))
        h = self.dec_mlp(torch.cat([z.to(dtype), s_n.to(dtype)], dim=1), a)
        x = self.deconv(h.reshape(-1, *self.feature_shape))
        H, W = self.obs_shape[1:]
        if x.shape[-2:] != (H, W):
            x = F.interpolate(x, size=(H, W), mode="bilinear", align_corners=False)
        return x.to(torch.float32)

    def loss(self, s: torch.Tensor, a: torch.Tensor, o: torch.Tensor) -> torch.Tensor:
        """L_rec = mean squared pixel error (pixels in [0, 1])."""
        return ((self.decode_raw(s, a, self.encode(s, a, o)) - to_unit(o)) ** 2).mean()

    def config(self) -> dict:
        return {"obs_shape": list(self.obs_shape), "state_dim": self.state_dim, "num_actions": self.num_actions,
                "latent_dim": self.latent_dim, "width": self.width, "num_layers": self.num_layers,
                "channels": list(self.channels)}
