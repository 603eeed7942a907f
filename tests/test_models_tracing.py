"""Export mode (models/tracing.py): the switch, and adaptive pooling as matrix products equal to
``F.adaptive_avg_pool2d`` (values by hand, values and gradients in float64)."""

import threading

import pytest
import torch
import torch.nn.functional as F

from semstereo.models.semantic import PyramidPooling
from semstereo.models.tracing import (
    adaptive_avg_pool2d,
    adaptive_pool_matrix,
    export_mode,
    in_export_mode,
)


def test_pool_matrix_by_hand():
    # 5 inputs, 2 bins: [0, 3) and [2, 5) (floor(i L / n), ceil((i + 1) L / n))
    m = adaptive_pool_matrix(5, 2, torch.zeros(1, dtype=torch.float64))
    third = 1 / 3
    expected = torch.tensor([[third, third, third, 0, 0], [0, 0, third, third, third]])
    torch.testing.assert_close(m, expected.double())


@pytest.mark.parametrize("size", [(7, 5), (16, 40), (3, 3), (1, 4)])
@pytest.mark.parametrize("bins", [1, 2, 3, 6])
def test_export_pooling_equals_adaptive_avg_pool(size, bins):
    g = torch.Generator().manual_seed(bins)
    x = torch.randn(2, 3, *size, generator=g, dtype=torch.float64, requires_grad=True)
    expected = F.adaptive_avg_pool2d(x, bins)
    with export_mode():
        got = adaptive_avg_pool2d(x, bins)
    torch.testing.assert_close(got, expected, atol=1e-12, rtol=0)
    up = torch.randn_like(expected)
    (g_got,) = torch.autograd.grad(got, x, up)
    (g_ref,) = torch.autograd.grad(expected, x, up)
    torch.testing.assert_close(g_got, g_ref, atol=1e-12, rtol=0)


def test_pyramid_pooling_is_the_same_in_export_mode():
    torch.manual_seed(0)
    ppm = PyramidPooling(8, [1, 2, 3, 6]).double()
    x = torch.randn(1, 8, 11, 17, dtype=torch.float64)
    eager = ppm(x)
    with export_mode():
        torch.testing.assert_close(ppm(x), eager, atol=1e-12, rtol=0)


def test_export_mode_nests_and_is_per_thread():
    assert not in_export_mode()
    seen = []
    with export_mode():
        with export_mode():
            assert in_export_mode()
        assert in_export_mode()
        other = threading.Thread(target=lambda: seen.append(in_export_mode()))
        other.start()
        other.join()
    assert not in_export_mode()
    assert seen == [False]


@pytest.mark.filterwarnings("ignore::FutureWarning", "ignore::torch.jit.TracerWarning")
def test_tracing_turns_export_mode_on():
    seen = []

    def probe(x):
        seen.append(in_export_mode())
        return x * 2

    torch.jit.trace(probe, (torch.ones(2),), check_trace=False)
    assert seen == [True]
