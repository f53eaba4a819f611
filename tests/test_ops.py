"""The branch-free select of the hot paths equals torch.where on finite floats."""

import pytest
import torch

from voila.ops import select


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_select_equals_where_on_finite_floats(dtype):
    g = torch.Generator().manual_seed(0)
    a = torch.randn(10_000, generator=g, dtype=dtype) * 1e6
    b = torch.randn(10_000, generator=g, dtype=dtype) * 1e-6
    mask = torch.rand(10_000, generator=g) < 0.5
    assert torch.equal(select(mask, a, b), torch.where(mask, a, b))
    # broadcasting: a [B, 2] pair against a [B, 1] mask, and a non-contiguous mask
    pair = torch.randn(10_000, 2, generator=g, dtype=dtype)
    assert torch.equal(select(mask[:, None], pair, -pair), torch.where(mask[:, None], pair, -pair))
    strided = torch.rand(20_000, generator=g) < 0.5
    assert torch.equal(select(strided[::2], a, b), torch.where(strided[::2], a, b))
