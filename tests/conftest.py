"""Fixtures shared by test modules."""

import pytest
import torch


@pytest.fixture
def one_thread():
    """torch on one thread for the test (small tensors; a shared machine), restored after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
