"""Export mode: the traceable twins of the model parts that eager PyTorch runs faster otherwise.

Two parts of the networks compute in ways that the graph capturers (``torch.onnx.export``,
``torch.jit.trace``, ``torch.export``, ``torch.compile``) either refuse or capture wrongly:

* the cost-volume kernels write through overlapping ``as_strided`` views in place; neither
  ONNX exporter can functionalise that (cost_volumes.py has plain-op builders for export);
* ``F.adaptive_avg_pool2d`` with more than one bin is captured for the input size it was
  traced at: the dynamo exporter writes bin boundaries that are wrong for any other size
  (silently wrong values, or an out-of-range gather), and the TorchScript exporter refuses
  bins that do not divide the input. :func:`adaptive_avg_pool2d` below computes the same
  pooling as two small matrix products whose boundaries are tensor expressions of the size.

:func:`in_export_mode` is what the parts ask: True inside :func:`export_mode` and whenever a
capture is running (``torch.jit.is_tracing()``, ``torch.onnx.is_in_onnx_export()``,
``torch.compiler.is_compiling()``), so that exporting or compiling a model picks the traceable
paths without being told. Eager training and evaluation never see them.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

import torch
import torch.nn.functional as F

_state = threading.local()


@contextmanager
def export_mode() -> Iterator[None]:
    """Inside this block the models use their traceable paths (nests; per thread)."""
    depth = getattr(_state, "depth", 0)
    _state.depth = depth + 1
    try:
        yield
    finally:
        _state.depth = depth


def in_export_mode() -> bool:
    """True inside :func:`export_mode` or while a graph capture (trace, export, compile) runs."""
    return (
        getattr(_state, "depth", 0) > 0
        or torch.jit.is_tracing()
        or torch.onnx.is_in_onnx_export()
        or torch.compiler.is_compiling()
    )


def adaptive_pool_matrix(size: int | torch.Tensor, bins: int, like: torch.Tensor) -> torch.Tensor:
    """``[bins, size]``: row ``i`` averages the inputs of adaptive pooling's bin ``i``.

    Bin ``i`` of ``n`` over ``L`` inputs covers ``[floor(i L / n), ceil((i + 1) L / n))`` (what
    ``F.adaptive_avg_pool2d`` does). ``size`` may be a traced size; the boundaries are tensor
    expressions of it, so a captured graph stays right at every input size.
    """
    pos = torch.arange(size, device=like.device)  # [L]
    i = torch.arange(bins, device=like.device)  # [n]
    start = torch.div(i * size, bins, rounding_mode="floor")
    end = torch.div((i + 1) * size + bins - 1, bins, rounding_mode="floor")
    inside = (pos[None, :] >= start[:, None]) & (pos[None, :] < end[:, None])  # [n, L]
    weights = inside.to(like.dtype)
    return weights / weights.sum(1, keepdim=True)


def adaptive_avg_pool2d(x: torch.Tensor, output_size: int) -> torch.Tensor:
    """``F.adaptive_avg_pool2d(x, output_size)`` (``x [B, C, H, W] -> [B, C, n, n]``).

    Eagerly it is that function; in export mode (:func:`in_export_mode`) the same averages as
    ``P_h x P_w^T`` with the pooling matrices of :func:`adaptive_pool_matrix` (tested equal,
    values and gradients).
    """
    if not in_export_mode():
        return F.adaptive_avg_pool2d(x, output_size)
    n = int(output_size)
    if n == 1:
        return x.mean((2, 3), keepdim=True)
    h, w = x.shape[-2:]
    rows = adaptive_pool_matrix(h, n, x)  # [n, H]
    cols = adaptive_pool_matrix(w, n, x)  # [n, W]
    return torch.matmul(torch.matmul(rows, x), cols.t())  # [B, C, n, H] @ [W, n]: [B, C, n, n]
