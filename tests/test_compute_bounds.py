"""benchmarks/compute_bounds.py: the operations of a step, counted exactly on layers of known cost."""

import importlib.util
import sys
from pathlib import Path

import torch

benchmarks = Path(__file__).parents[1] / "benchmarks"
sys.path.insert(0, str(benchmarks))  # compute_bounds imports rsac_speed beside it
spec = importlib.util.spec_from_file_location("compute_bounds", benchmarks / "compute_bounds.py")
compute_bounds = importlib.util.module_from_spec(spec)
spec.loader.exec_module(compute_bounds)


def test_a_linear_layer_and_an_lstm_are_counted_by_their_formulas():
    torch.manual_seed(0)
    linear, lstm = torch.nn.Linear(10, 20), torch.nn.LSTM(3, 4, batch_first=True)
    x, seq = torch.randn(5, 10), torch.randn(2, 6, 3)

    def forward_only():
        with torch.no_grad():
            linear(x), lstm(seq)

    def trained():
        (linear(x).sum() + lstm(seq)[0].sum()).backward()

    linear_forward = 2 * 5 * 10 * 20
    lstm_forward = 2 * 4 * 4 * (3 + 4) * 2 * 6
    assert compute_bounds.counted_flops(forward_only, [linear, lstm]) == linear_forward + lstm_forward
    # backward: the linear layer's weight gradient (its input needs none) as counted, the LSTM's by formula (2x)
    assert compute_bounds.counted_flops(trained, [linear, lstm]) == 2 * linear_forward + 3 * lstm_forward


def test_an_lstm_outside_the_modules_given_is_not_counted():
    lstm = torch.nn.LSTM(3, 4, batch_first=True)
    with torch.no_grad():
        assert compute_bounds.counted_flops(lambda: lstm(torch.randn(1, 2, 3)), []) == 0
