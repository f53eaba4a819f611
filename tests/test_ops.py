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


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16, torch.int16, torch.bool])
def test_transposed_equals_a_contiguous_transpose(dtype):
    from voila.ops import transposed

    g = torch.Generator().manual_seed(1)
    x = (torch.randn(1000, 9, generator=g) * 100).to(dtype)
    for tensor in (x, x[::2], x[:, 1:], torch.empty(0, 9, dtype=dtype)):  # strided views, an empty one
        out = transposed(tensor)
        assert out.is_contiguous() and out.dtype == dtype and out.shape == tensor.t().shape
        assert torch.equal(out, tensor.t().contiguous())
    out = transposed(x)
    out[0, 0] = 0  # a copy: x is untouched
    assert torch.equal(x[0, 0], (torch.randn(1000, 9, generator=torch.Generator().manual_seed(1)) * 100).to(dtype)[0, 0])


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bfloat16])
def test_repeated_equals_an_expanded_copy(dtype):
    from voila.ops import repeated

    x = torch.randn(1000, generator=torch.Generator().manual_seed(2)).to(dtype)
    for tensor, k in ((x, 9), (x[::3], 4), (x[:0], 9)):
        out = repeated(tensor, k)
        assert out.is_contiguous() and out.dtype == dtype
        assert torch.equal(out, tensor[:, None].expand(-1, k))


def test_transposed_and_repeated_keep_autograd():
    from voila.ops import repeated, transposed

    x = torch.randn(50, 3, requires_grad=True)
    (transposed(x) * torch.arange(150.0).view(3, 50)).sum().backward()
    assert torch.equal(x.grad, torch.arange(150.0).view(3, 50).t())
    v = torch.randn(50, requires_grad=True)
    repeated(v, 4).sum().backward()
    assert torch.equal(v.grad, torch.full((50,), 4.0))


def test_array_namespace_reads_cpu_tensors_through_numpy_and_leaves_the_rest_to_torch():
    import numpy

    from voila.ops import array_namespace, as_arrays, as_tensor, astype, exp2, torch_dtype, transposed

    x, i = torch.randn(6, 2), torch.arange(6)
    assert array_namespace(x, i) is numpy
    assert array_namespace(x, x.to(torch.bfloat16)) is torch  # numpy has no bfloat16
    assert array_namespace(x, torch.randn(3, requires_grad=True)) is torch  # autograd tracks it
    a, j = as_arrays(numpy, x, i)
    assert isinstance(a, numpy.ndarray) and isinstance(j, numpy.ndarray)
    a[0, 0] = 7.0  # a view of the tensor's memory, both ways
    assert x[0, 0] == 7.0 and as_tensor(a).data_ptr() == x.data_ptr()
    assert as_arrays(torch, x) == (x,) and as_tensor(x) is x
    assert torch_dtype(a) == torch.float32 and torch_dtype(a > 0) == torch.bool and torch_dtype(x.double()) == torch.float64
    assert astype(a > 0, a).dtype == numpy.float32 and astype(x > 0, x.double()).dtype == torch.float64
    rows = transposed(a)
    assert isinstance(rows, numpy.ndarray) and rows.flags.c_contiguous and torch.equal(as_tensor(rows), x.t())
    e = torch.linspace(-30, 30, 10_001)
    assert torch.equal(as_tensor(exp2(e.numpy())), torch.exp2(e)) and torch.equal(exp2(e), torch.exp2(e))
