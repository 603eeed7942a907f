"""Cost-volume builders (no loop over disparities in eager mode) and the registered
cost-volume modules.

Conventions, as the official PSMNet / GwcNet code: features ``[B, C, H, W]`` at 1/4
resolution, ``D`` = ``num_disparities`` (= max_disp / 4) candidate disparities, and for
disparity ``d`` the right features are shifted right by ``d``; the columns ``x < d`` of a
disparity plane are zero. ``V[:, :, d, y, x]`` compares left pixel ``x`` with right pixel
``x - d``. Disparities ``d >= W`` (only for tiny inputs) are all-zero planes.

Builders (each has a slow loop twin in cost_volume_reference.py that a test compares with):

* :func:`build_concat_volume` - PSMNet (section 3.3): ``[B, 2C, D, H, W]``, left channels
  then right channels.
* :func:`build_gwc_volume` - GwcNet (section 3.2, Eq. 2): ``[B, G, D, H, W]``, the mean over
  the ``C/G`` channels of each group of the product of left and shifted right features.
* :func:`build_correlation_volume` - SGNet Eq. 1 (DispNetC's correlation): ``[B, 1, D, H, W]``,
  the mean over all channels (a group-wise correlation with one group).
* :func:`build_volume` - several of the above concatenated along channels, written into one
  preallocated buffer (GwcNet's combined volume, FACV's multi-modal volume) with no copy.

Two implementations behind every builder
----------------------------------------
* Eagerly (training, evaluation, predict): the CPU-tuned kernels of cost_volume_kernels.py,
  which write the volume in place through strided views, with their own backward; the memory
  budget, the tiling and the speed-ups are documented there.
* In export mode (:func:`semstereo.models.tracing.in_export_mode`: inside
  ``tracing.export_mode()``, or while ``torch.onnx.export``, ``torch.jit.trace``,
  ``torch.export`` or ``torch.compile`` captures the model): :func:`traceable_volume`, plain
  functional ops that every capturer accepts and that keep every size symbolic. The right
  features are padded once at the left with ``D - 1`` zero columns; plane ``d`` is the slice
  of ``W`` columns that starts at ``D - 1 - d`` (zero for ``x < d`` by construction, all zero
  for ``d >= W``). Those ``D`` slices are a Python loop over ``D`` at trace time: ``D`` slice
  nodes in the captured graph, each a view. A correlation part reduces each plane's product
  over its group's channels before the next plane is formed, so its largest temporary is one
  feature map ``[B, C, H, W]``, like the loop reference's, where one vectorised product would
  materialise ``[B, C, D, H, W]`` (GwcNet at KITTI size, 320 channels x 48 planes x 96 x 312:
  1.8 GB). The concatenation's left half is one broadcast multiply by the ``x >= d`` mask.
  Tests check that both implementations give the same values and gradients in float64.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from semstereo.models.blocks import check_divisible
from semstereo.models.cost_volume_kernels import VolumeFunction
from semstereo.models.tracing import in_export_mode
from semstereo.registry import COST_VOLUMES

_Part = tuple  # ("concat", left, right) | ("gwc", left, right, groups)


def _check_pair(left: torch.Tensor, right: torch.Tensor, what: str) -> None:
    if left.dim() != 4 or left.shape != right.shape:
        raise ValueError(
            f"{what}: left and right features must both be [B, C, H, W] of the same shape, "
            f"got {tuple(left.shape)} and {tuple(right.shape)}"
        )


def _prepare(parts: Sequence[_Part], num_disparities: int) -> tuple[tuple, list[torch.Tensor]]:
    """Check the parts; ``(kinds, features)``: ``"concat"`` or the groups per part, and the
    features in order (left, right per part), contiguous, of one promoted dtype."""
    if num_disparities < 1:
        raise ValueError(f"num_disparities must be >= 1, got {num_disparities}")
    if not parts:
        raise ValueError("build_volume needs at least one part")
    kinds: list = []
    features: list[torch.Tensor] = []
    shape = None
    for part in parts:
        kind, left, right = part[0], part[1], part[2]
        _check_pair(left, right, f"{kind} volume")
        if shape is None:
            shape = (left.shape[0], left.shape[2], left.shape[3])
        elif (left.shape[0], left.shape[2], left.shape[3]) != shape:
            raise ValueError("all parts of a volume need features of the same B, H and W")
        if kind == "concat":
            kinds.append("concat")
        elif kind == "gwc":
            groups = int(part[3])
            check_divisible(left.shape[1], groups, "group-wise correlation", "groups")
            kinds.append(groups)
        else:
            raise ValueError(f"unknown volume part {kind!r}; use 'concat' or 'gwc'")
        features += [left, right]
    dtype = features[0].dtype
    for f in features:
        dtype = torch.promote_types(dtype, f.dtype)
    return tuple(kinds), [f.to(dtype).contiguous() for f in features]


def build_volume(parts: Sequence[_Part], num_disparities: int) -> torch.Tensor:
    """Several volumes concatenated along channels, built into one buffer.

    Args:
        parts: in channel order, ``("concat", left, right)`` (2C channels) or
            ``("gwc", left, right, groups)`` (``groups`` channels; 1 group = correlation).
            Every part's features are ``[B, C_i, H, W]`` with the same B, H, W.
        num_disparities: D, the candidate disparities at feature resolution.

    Returns:
        ``[B, sum(C_part), D, H, W]``; differentiable w.r.t. every feature map. In export
        mode the same values come from :func:`traceable_volume` (module docstring).
    """
    kinds, features = _prepare(parts, num_disparities)
    if in_export_mode():
        return _traceable(kinds, int(num_disparities), features)
    return VolumeFunction.apply(kinds, int(num_disparities), *features)


def traceable_volume(parts: Sequence[_Part], num_disparities: int) -> torch.Tensor:
    """:func:`build_volume` in plain functional tensor ops (what export mode runs).

    Same arguments and result; no in-place write and no custom autograd, so that every graph
    capturer accepts it and every size stays symbolic. Slower and hungrier than the kernels in
    eager training; see the module docstring for its memory.
    """
    kinds, features = _prepare(parts, num_disparities)
    return _traceable(kinds, int(num_disparities), features)


def _shifted_planes(right: torch.Tensor, num_disparities: int) -> list[torch.Tensor]:
    """``D`` views ``[B, C, H, W]``: plane ``d`` is ``right[..., x - d]`` at ``x >= d``, else 0."""
    w = right.shape[-1]
    padded = F.pad(right, (num_disparities - 1, 0))  # [B, C, H, D - 1 + W]
    start = num_disparities - 1
    return [padded[..., start - d : start - d + w] for d in range(num_disparities)]


def _traceable(kinds: tuple, num_disparities: int, features: list[torch.Tensor]) -> torch.Tensor:
    blocks = []
    for i, kind in enumerate(kinds):
        left, right = features[2 * i], features[2 * i + 1]
        b, c, h, w = left.shape
        planes = _shifted_planes(right, num_disparities)
        if kind == "concat":
            x = torch.arange(w, device=left.device)
            d = torch.arange(num_disparities, device=left.device)
            valid = (x[None, :] >= d[:, None]).to(left.dtype)  # [D, W]
            blocks.append(left.unsqueeze(2) * valid[:, None, :])  # [B, C, D, H, W]
            blocks.append(torch.stack(planes, 2))  # [B, C, D, H, W]
        else:
            groups = kind
            corr = [  # each plane [B, G, H, W]: the mean of a group's C/G products
                (left * plane).view(b, groups, c // groups, h, w).mean(2) for plane in planes
            ]
            blocks.append(torch.stack(corr, 2))  # [B, G, D, H, W]
    return blocks[0] if len(blocks) == 1 else torch.cat(blocks, 1)


def build_concat_volume(
    left: torch.Tensor, right: torch.Tensor, num_disparities: int
) -> torch.Tensor:
    """PSMNet concatenation volume: ``[B, C, H, W] x 2 -> [B, 2C, D, H, W]``."""
    return build_volume([("concat", left, right)], num_disparities)


def build_gwc_volume(
    left: torch.Tensor, right: torch.Tensor, num_disparities: int, num_groups: int
) -> torch.Tensor:
    """GwcNet group-wise correlation: ``[B, C, H, W] x 2 -> [B, G, D, H, W]`` (C % G == 0)."""
    return build_volume([("gwc", left, right, num_groups)], num_disparities)


def build_correlation_volume(
    left: torch.Tensor, right: torch.Tensor, num_disparities: int
) -> torch.Tensor:
    """SGNet Eq. 1, ``<f_l(x, y), f_r(x - d, y)> / C``: ``[B, C, H, W] x 2 -> [B, 1, D, H, W]``."""
    return build_volume([("gwc", left, right, 1)], num_disparities)


# ------------------------------------------------------------------------------------------
# registered cost-volume modules
# ------------------------------------------------------------------------------------------


class CostVolume(nn.Module):
    """Base of the registered cost volumes.

    ``forward(left, right, num_disparities)`` takes the backbone's feature dicts (``gwc``,
    ``concat``, ``match``, ``half``, ...) and returns ``(volume [B, out_channels, D, H/4, W/4],
    extras)``; ``extras`` holds named auxiliary costs (CFV's ``guide``). Class attribute
    ``needs`` lists the feature keys it reads (the backbone builds what is needed).
    """

    needs: tuple[str, ...] = ()
    out_channels: int

    def forward(
        self, left: dict[str, torch.Tensor], right: dict[str, torch.Tensor], num_disparities: int
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError


@COST_VOLUMES.register("concat")
class ConcatVolume(CostVolume):
    """PSMNet's concatenation volume of the ``concat`` features (2 x 32 ch)."""

    needs = ("concat",)

    def __init__(self, concat_channels: int, **unused: object) -> None:
        super().__init__()
        self.out_channels = 2 * concat_channels

    def forward(self, left, right, num_disparities):
        return build_concat_volume(left["concat"], right["concat"], num_disparities), {}


@COST_VOLUMES.register("gwc")
class GwcVolume(CostVolume):
    """GwcNet-g's group-wise correlation volume (``groups`` = 40 of the 320 ``gwc`` ch)."""

    needs = ("gwc",)

    def __init__(self, gwc_channels: int, groups: int = 40, **unused: object) -> None:
        super().__init__()
        check_divisible(gwc_channels, groups, "gwc cost volume", "model.cost_volume.groups")
        self.groups = groups
        self.out_channels = groups

    def forward(self, left, right, num_disparities):
        return build_gwc_volume(left["gwc"], right["gwc"], num_disparities, self.groups), {}


@COST_VOLUMES.register("gwc_concat")
class GwcConcatVolume(CostVolume):
    """GwcNet-gc's combined volume: group-wise correlation then concatenation channels."""

    needs = ("gwc", "concat")

    def __init__(self, gwc_channels: int, concat_channels: int, groups: int = 40, **unused):
        super().__init__()
        check_divisible(gwc_channels, groups, "gwc_concat cost volume", "model.cost_volume.groups")
        self.groups = groups
        self.out_channels = groups + 2 * concat_channels

    def forward(self, left, right, num_disparities):
        parts = [
            ("gwc", left["gwc"], right["gwc"], self.groups),
            ("concat", left["concat"], right["concat"]),
        ]
        return build_volume(parts, num_disparities), {}


@COST_VOLUMES.register("correlation")
class CorrelationVolume(CostVolume):
    """A 1-channel correlation volume (SGNet Eq. 1) of the backbone's ``match`` features."""

    needs = ("match",)

    def __init__(self, **unused: object) -> None:
        super().__init__()
        self.out_channels = 1

    def forward(self, left, right, num_disparities):
        return build_correlation_volume(left["match"], right["match"], num_disparities), {}
