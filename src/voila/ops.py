"""Small tensor helpers of the hot paths, and which float dtype is fast where."""

from __future__ import annotations

from types import ModuleType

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


def transposed(x: torch.Tensor | numpy.ndarray) -> torch.Tensor | numpy.ndarray:
    """``x.t().contiguous()`` of a 2-D ``x [B, A] -> [A, B]``, exactly, of the kind given (a tensor,
    or a numpy array as :func:`array_namespace`'s code holds).

    On the CPU through numpy, whose transposing copy of a short trailing dimension is 2-3x faster
    than torch's (39 against 100 us at 8,192 x 9, float32); elsewhere, for dtypes numpy has no
    equal of (bfloat16) and for tensors autograd tracks, torch's own.
    """
    if isinstance(x, numpy.ndarray):
        return numpy.ascontiguousarray(x.T)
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


def array_namespace(*tensors: torch.Tensor) -> ModuleType:
    """The array library to compute on ``tensors`` with: numpy where every one can be read through
    it (:func:`as_arrays`: on the CPU, a dtype numpy has, not tracked by autograd), else torch.

    For elementwise code written against what the two share (operators, ``where``, ``maximum``,
    ``minimum``, ``sqrt``, ``ceil``, ``abs``, indexing, ``.clip``): on the CPU numpy's kernels run
    on the tensors' own memory and cost a fraction of torch's at 10^3-10^5 elements (8,192 float32:
    a comparison 1.7-2.6 us against 9-16 us, ``&`` 0.9 us, a product 1.8 against 4.2 us), while a
    GPU's tensors stay on the GPU. (Not everything is cheaper in numpy: its ``exp2`` costs 3.5x
    torch's and a ``maximum`` against a scalar 3x one against an array; see :func:`exp2`.)
    """
    return numpy if all(_numpy_can_copy(t) for t in tensors) else torch


def as_arrays(xp: ModuleType, *tensors: torch.Tensor) -> tuple:
    """``tensors`` as ``xp``'s arrays (numpy views of the same memory, or the tensors themselves)."""
    return tuple(t.numpy() for t in tensors) if xp is numpy else tensors


def as_tensor(x: torch.Tensor | numpy.ndarray) -> torch.Tensor:
    """A numpy array as a tensor on its memory (no copy); a tensor as it is."""
    return torch.from_numpy(x) if isinstance(x, numpy.ndarray) else x


def astype(x: torch.Tensor | numpy.ndarray, like: torch.Tensor | numpy.ndarray) -> torch.Tensor | numpy.ndarray:
    """``x`` (of the same kind as ``like``) converted to ``like``'s dtype."""
    return x.astype(like.dtype) if isinstance(x, numpy.ndarray) else x.to(like.dtype)


def exp2(x: torch.Tensor | numpy.ndarray) -> torch.Tensor | numpy.ndarray:
    """2^x by torch's kernel whatever the kind of ``x`` (3.5x faster than numpy's on the CPU, and
    the same values on both kinds), returned in the kind given."""
    if isinstance(x, numpy.ndarray):
        return torch.exp2(torch.from_numpy(x)).numpy()
    return torch.exp2(x)


_NUMPY_DTYPES = (torch.float32, torch.float64, torch.int64, torch.int32, torch.int16, torch.uint8, torch.bool)


_TORCH_DTYPE_OF = {numpy.dtype(torch.empty(0, dtype=d).numpy().dtype): d for d in _NUMPY_DTYPES}


def torch_dtype(x: torch.Tensor | numpy.ndarray) -> torch.dtype:
    """The torch dtype of a tensor's or a numpy array's elements."""
    return _TORCH_DTYPE_OF[x.dtype] if isinstance(x, numpy.ndarray) else x.dtype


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
