"""Small tensor helpers of the hot paths, and which float dtype is fast where."""

from __future__ import annotations

import numpy
import torch


def select(mask: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``torch.where(mask, a, b)`` for finite floats ``a`` and ``b``, exactly, as ``lerp(b, a, mask)``.

    With a random mask, ``torch.where`` on CPU branches per element and mispredicts half the time:
    at 65,536 elements it costs 250-300 us against 30 us for this form. ``lerp`` with a weight of
    exactly 0 or 1 returns ``b`` or ``a`` unchanged (it is not exact where they are infinite or NaN).
    ``mask`` bool, broadcastable with ``a`` and ``b`` (one float dtype).
    """
    return torch.lerp(b, a, mask.view(torch.uint8).to(a.dtype))


def transposed(x: torch.Tensor) -> torch.Tensor:
    """``x.t().contiguous()`` of a 2-D ``x [B, A] -> [A, B]``, exactly.

    On the CPU through numpy, whose transposing copy of a short trailing dimension is 2-3x faster
    than torch's (39 against 100 us at 8,192 x 9, float32); elsewhere, for dtypes numpy has no
    equal of (bfloat16) and for tensors autograd tracks, torch's own.
    """
    if _numpy_can_copy(x):
        return torch.from_numpy(numpy.ascontiguousarray(x.numpy().T))
    return x.t().contiguous()


def repeated(x: torch.Tensor, k: int) -> torch.Tensor:
    """``x [B]`` in each of ``k`` columns, contiguous: ``-> [B, k]``, exactly.

    On the CPU through numpy's repeat (1.7x faster than torch's expand-and-copy at 8,192 x 9);
    otherwise (as :func:`transposed`) torch's.
    """
    if _numpy_can_copy(x):
        return torch.from_numpy(numpy.repeat(x.numpy()[:, None], k, axis=1))
    return x[:, None].expand(-1, k).contiguous()


_NUMPY_DTYPES = (torch.float32, torch.float64, torch.int64, torch.int32, torch.int16, torch.uint8, torch.bool)


def _numpy_can_copy(x: torch.Tensor) -> bool:
    """Whether ``x`` can be read through numpy: on the CPU, a dtype numpy has, not tracked by autograd."""
    return x.device.type == "cpu" and x.dtype in _NUMPY_DTYPES and not x.requires_grad


def bfloat16_is_fast(device: torch.device | str = "cpu") -> bool:
    """Whether bfloat16 matrix products beat float32 on ``device``: a CUDA GPU with bfloat16
    support, or a CPU with AMX (``amx_bf16`` in /proc/cpuinfo); on AVX-512 alone bfloat16 is
    several times slower than float32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    try:
        with open("/proc/cpuinfo") as f:
            return any(line.startswith("flags") and "amx_bf16" in line.split() for line in f)
    except OSError:
        return False
