"""The observation autoencoder for image observations: z = E(a, o), o = D(a, z).

Architecture (the paper's, from VTS): three ELU conv layers of 16, 32 and 64 channels
(kernel 4, stride 2, padding 1, so each halves H and W), flattened, then an MLP of 2 x 512 over
``[conv(o); onehot(a)]`` to the latent z (64-D in the paper). The decoder mirrors it: an MLP of
2 x 512 over ``[z; onehot(a)]`` to a 64-channel map, three transposed convs back to the image,
linear, clamped to [0, 1] when decoding (a sigmoid saturated and stalled training on mostly
dark images). Trained with ``L_rec = E ||o - D(a, E(a, o))||^2`` on pixels scaled to [0, 1],
then frozen.

The paper conditions E and D on (s', a). Here they see the action only, never a state: z is
then a description of the image alone, so a real image is encoded once whatever state is
hypothesised (the filter), a latent drawn by f_Z for one state is scored against any other
(the planner's branches), and the likelihood l(s', a, z) learns how z depends on s'. With s'
in D, the reconstruction loss would not make z carry what s' already explains (the walls in
view), and l on z would lose exactly the evidence it is for.

Images are uint8 ``[B, C, H, W]`` (the layout of ``ProblemSpec.obs_dtype == "uint8"``), scaled
to [0, 1] inside (:func:`to_unit`) and back to uint8 (:func:`to_uint8`) after decoding.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from voila.learning.nets import ConditionedMLP


def to_unit(o: torch.Tensor) -> torch.Tensor:
    """uint8 images ``[B, C, H, W]`` -> float32 in [0, 1], same shape."""
    return o.to(torch.float32) / 255.0


def to_uint8(x: torch.Tensor) -> torch.Tensor:
    """float images in [0, 1] ``[B, C, H, W]`` -> uint8 (clamped, rounded), same shape."""
    return (x.clamp(0, 1) * 255.0).round().to(torch.uint8)


class ConvObservationAutoencoder(nn.Module):
    """E(a, o) -> z ``[B, latent_dim]`` and D(a, z) -> o ``[B, C, H, W]`` in [0, 1]."""

    def __init__(self, obs_shape: tuple[int, ...], num_actions: int, latent_dim: int = 64,
                 width: int = 512, num_layers: int = 2, channels: tuple[int, ...] = (16, 32, 64)):
        super().__init__()
        self.obs_shape, self.num_actions = tuple(obs_shape), num_actions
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
        self.head = ConditionedMLP(feat, num_actions, latent_dim, width, num_layers)
        self.dec_mlp = ConditionedMLP(latent_dim, num_actions, feat, width, num_layers)
        deconvs: list[nn.Module] = []
        rev = list(channels[::-1]) + [C]
        for i in range(len(channels)):
            deconvs.append(nn.ConvTranspose2d(rev[i], rev[i + 1], 4, stride=2, padding=1))
            if i < len(channels) - 1:
                deconvs.append(nn.ELU())
        self.deconv = nn.Sequential(*deconvs)

    def encode(self, a: torch.Tensor, o: torch.Tensor) -> torch.Tensor:
        """z = E(a, o): ``[B], uint8 [B, C, H, W] -> [B, latent_dim]`` float32."""
        dtype = self.head.inp.weight.dtype
        return self.head(self.conv(to_unit(o).to(dtype)), a).to(torch.float32)

    def decode(self, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """o = D(a, z): ``[B], [B, latent_dim] -> [B, C, H, W]`` in [0, 1] (float32)."""
        return self.decode_raw(a, z).clamp(0, 1)

    def decode_raw(self, a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """D's linear output before clamping to [0, 1] (no sigmoid: it saturates and stalls training)."""
        h = self.dec_mlp(z.to(self.dec_mlp.inp.weight.dtype), a)
        x = self.deconv(h.reshape(-1, *self.feature_shape))
        H, W = self.obs_shape[1:]
        if x.shape[-2:] != (H, W):
            x = F.interpolate(x, size=(H, W), mode="bilinear", align_corners=False)
        return x.to(torch.float32)

    def loss(self, a: torch.Tensor, o: torch.Tensor) -> torch.Tensor:
        """L_rec = mean squared pixel error (pixels in [0, 1])."""
        return ((self.decode_raw(a, self.encode(a, o)) - to_unit(o)) ** 2).mean()

    def config(self) -> dict:
        return {"obs_shape": list(self.obs_shape), "num_actions": self.num_actions,
                "latent_dim": self.latent_dim, "width": self.width, "num_layers": self.num_layers,
                "channels": list(self.channels)}
