"""The CPU-tuned cost-volume kernels behind :func:`semstereo.models.cost_volumes.build_volume`.

They write the volume into one preallocated buffer through strided (``as_strided``) views, in
place, with a custom autograd function (:class:`VolumeFunction`) whose backward uses the same
tiles. That is what makes them fast and memory-lean in eager PyTorch, and also what neither
``torch.onnx.export`` path nor ``torch.compile`` can trace (an in-place write through an
overlapping view cannot be functionalised): while a model is exported or compiled,
cost_volumes.py switches to its traceable builders instead (see there). Nothing outside
cost_volumes.py calls this module; the tests compare it with the loop references
(cost_volume_reference.py).

How they avoid both the loop and large temporaries
---------------------------------------------------
The output is allocated once (``torch.empty``) and written through strided views:

* The concatenation volume's right half is one copy into a *skewed* view of the output: the
  element ``(d, y, u)`` of the view is ``V[d, y, u + d]`` (strides ``(HW + 1, W, 1)``), so
  that ``V[d, y, u + d] = right[y, u]`` is a plain broadcast copy. Positions ``u + d >= W``
  run into the next row's columns ``x < d``, which must be zero anyway; those columns are
  cleared once at the end (only a slab of ``D - 1`` columns is touched).
* The correlation volumes need a channel reduction per (pixel, disparity), which only a
  matrix product does without materialising ``[B, C, D, H, W]``. Pixels are cut into tiles of
  ``T`` right-image pixels; for each tile one small matmul of the left features of the
  ``T + D - 1`` pixels the tile can match (an overlapping ``as_strided`` window, no copy) with
  the tile's right features gives a ``[T + D - 1, T]`` block whose band ``j = i + d`` is
  exactly the tile's ``D`` correlations; the band is copied into the skewed view of the
  output. Work is done in chunks of planes/rows whose temporaries stay below one feature map
  ``[B, C, H, W]`` (the loop reference's own temporary) and, on a CPU, below 4 MiB, so that
  the block a matmul writes is still in cache when the band copy reads it; the peak memory is
  the volume's.
* The backward passes use the same tiles (the transposed products), so training never
  materialises a volume-sized temporary either. The concatenation volume's backward sums
  whole planes where every plane is valid and adds the ``D - 1`` border columns plane by
  plane.
* On a Linux CPU the output asks for transparent huge pages (:func:`_new_volume`): the
  skewed writes touch a fresh volume in scattered order, and with 4 KiB pages the page
  faults cost as much as the arithmetic.

Disparities ``d >= W`` (only for tiny inputs) are all-zero planes.

Speed: BENCHMARKS.md (``tools/bench_cost_volume.py``). On the 2-core CPU measured there, one
thread, B=2, C=320, D=48, H=64, W=128: group-wise forward 4.2x faster than the loop,
correlation 9.5x, SGNet's confidence correlations 6.8x, forward + backward 17-31x; the
concatenation forward only 1.5x, because it is bound by writing a fresh volume, which the loop
does too (once to zero it, once to fill it). No GPU was available to time CUDA, where the
loop's per-disparity launches dominate.
"""

from __future__ import annotations

import ctypes
import sys

import torch

_MAX_TILE = 16
# CPU chunks of the correlation kernels: temporaries of at most this many elements (4 MiB)
_CPU_CHUNK = 1 << 20
# tests set this (elements) to exercise the chunked paths on tiny tensors
_BUDGET_OVERRIDE: int | None = None
_HUGE_PAGE = 2 << 20  # bytes (x86-64 and arm64 transparent huge pages)
_MADV_HUGEPAGE = 14  # <sys/mman.h>
_madvise = None  # resolved on first use: libc's madvise, or False where there is none


def _budget(feature: torch.Tensor, per_row: int) -> int:
    """Temporary elements a chunk may use.

    At most one feature map (the loop reference's own temporary) and, on a CPU, at most
    ``_CPU_CHUNK`` elements, so that a chunk's temporaries stay in the core's cache between
    the matrix product that writes them and the copy that reads them back.
    """
    budget = feature.numel()
    if feature.device.type == "cpu":
        budget = min(budget, _CPU_CHUNK)
    if _BUDGET_OVERRIDE is not None:
        budget = _BUDGET_OVERRIDE
    return max(budget, per_row)


def _new_volume(like: torch.Tensor, *shape: int) -> torch.Tensor:
    """``like.new_empty(shape)``, with transparent huge pages asked for on a Linux CPU.

    A freshly allocated CPU volume is mapped page by page on first write, and the builders
    write it in a scattered order (one slab per disparity plane): with 4 KiB pages those page
    faults cost as much as computing the volume. Huge pages (2 MiB) cut their number 512-fold.
    This is only a hint (``madvise(MADV_HUGEPAGE)``, what PyTorch's ``THP_MEM_ALLOC_ENABLE=1``
    does for every allocation); the values are the same either way.
    """
    out = like.new_empty(shape)
    if out.device.type == "cpu" and out.numel() * out.element_size() >= 2 * _HUGE_PAGE:
        _advise_huge_pages(out.data_ptr(), out.numel() * out.element_size())
    return out


def _advise_huge_pages(address: int, nbytes: int) -> None:
    """``madvise(MADV_HUGEPAGE)`` on the whole huge pages inside ``[address, address +
    nbytes)`` where libc has it (Linux); nothing elsewhere."""
    global _madvise
    if _madvise is None:
        _madvise = False
        if sys.platform.startswith("linux"):
            try:
                libc = ctypes.CDLL(None, use_errno=True)
                libc.madvise.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int]
                libc.madvise.restype = ctypes.c_int
                _madvise = libc.madvise
            except (OSError, AttributeError):
                _madvise = False
    if not _madvise:
        return
    start = -(-address // _HUGE_PAGE) * _HUGE_PAGE  # whole huge pages inside the buffer
    end = (address + nbytes) // _HUGE_PAGE * _HUGE_PAGE
    if end > start:
        _madvise(start, end - start, _MADV_HUGEPAGE)  # a refusal only means small pages


# ------------------------------------------------------------------------------------------
# low-level kernels (no autograd; they write into given tensors)
# ------------------------------------------------------------------------------------------


def _tile_size(width: int, group_channels: int = 1) -> int:
    """Right-image pixels per tile: the largest of 32 (16 for groups of fewer than 32
    channels, whose products are cheap next to the band copies), 8, 4, 2 that divides W."""
    largest = 2 * _MAX_TILE if group_channels >= 32 else _MAX_TILE
    for t in (largest, _MAX_TILE, 8, 4, 2):
        if width % t == 0:
            return t
    return 1


def _zero_invalid(out: torch.Tensor, d_eff: int) -> None:
    """Zero the columns ``x < d`` of every disparity plane, and the planes ``d >= d_eff``.

    ``out: [B, C, D, H, W]``. Written (``zero_``, not a multiply) so that garbage left by the
    skewed writes can never leak, whatever its value; one slice per plane touches only the
    ``D (D - 1) / 2`` invalid columns of each row.
    """
    num_d = out.shape[2]
    if num_d > d_eff:
        out[:, :, d_eff:].zero_()
    for d in range(1, d_eff):
        out[:, :, d, :, :d].zero_()


def _shifted_copy(dst: torch.Tensor, src: torch.Tensor, d_eff: int) -> None:
    """``dst[b, c, d, y, x] = src[b, c, y, x - d]`` for ``x >= d``, ``d < d_eff``.

    ``dst: [B, C, D, H, W]`` (planes contiguous), ``src: [B, C, H, W]``. Columns ``x < d`` are
    left with garbage for :func:`_zero_invalid` to clear.
    """
    b, c, _, h, w = dst.shape
    if d_eff > 1:
        s = dst.stride()
        # skewed view: element (d, y, u) is dst[d, y, u + d]; u + d >= W spills into the
        # next row's (or, for the last row, plane d + 1's first row's) columns x < d
        skew = dst.as_strided(
            (b, c, d_eff - 1, h, w), (s[0], s[1], s[2] + 1, s[3], s[4]), dst.storage_offset()
        )
        skew.copy_(src.unsqueeze(2).expand(b, c, d_eff - 1, h, w))
    # the last plane would spill into the next channel: write it without the skew
    dst[:, :, d_eff - 1, :, d_eff - 1 :] = src[..., : w - d_eff + 1]


def _concat_into(out: torch.Tensor, left: torch.Tensor, right: torch.Tensor, d_eff: int) -> None:
    """Write the concatenation volume of ``left``/``right`` into ``out [B, 2C, D, H, W]``."""
    b, c, h, w = left.shape
    out[:, :c, :d_eff].copy_(left.unsqueeze(2).expand(b, c, d_eff, h, w))
    _shifted_copy(out[:, c:], right, d_eff)


def _concat_grad(
    grad: torch.Tensor, channels: int, d_eff: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Gradients of the concatenation volume w.r.t. left and right ``[B, C, H, W]``.

    ``grad: [B, 2C, D, H, W]`` with contiguous planes. Columns where every plane is valid are
    one reduction over D; the ``D - 1`` border columns, where only some planes are, add the
    valid planes one at a time (no masked copy of the gradient).
    """
    g_left = grad[:, :channels, :d_eff]
    g_right = grad[:, channels:, :d_eff]
    b, c, _, h, w = g_left.shape
    head = d_eff - 1  # left columns x < D - 1 and right columns u >= W - D + 1 are partial
    # left[x] feeds planes d <= x
    gl = g_left.new_empty(b, c, h, w)
    torch.sum(g_left[..., head:], 2, out=gl[..., head:])
    if head:
        border = gl[..., :head]
        border.copy_(g_left[:, :, 0, :, :head])
        for d in range(1, head):
            border[..., d:].add_(g_left[:, :, d, :, d:head])
    # right[u] feeds V[d, u + d] for u + d < W
    split = w - head  # u < split: every plane stays inside the row
    gr = g_right.new_empty(b, c, h, w)
    if head:
        s = g_right.stride()
        skew = g_right.as_strided(
            (b, c, head, h, split), (s[0], s[1], s[2] + 1, s[3], s[4]), g_right.storage_offset()
        )  # (d, u) -> V[d, u + d], d < D - 1
        torch.sum(skew, 2, out=gr[..., :split])
        gr[..., :split].add_(g_right[:, :, head, :, head:])
        border = gr[..., split:]  # u = split + v, planes d < D - 1 - v
        border.copy_(g_right[:, :, 0, :, split:])
        for d in range(1, head):
            border[..., : head - d].add_(g_right[:, :, d, :, split + d :])
    else:
        gr.copy_(g_right[:, :, 0])
    return gl, gr


def _chunks(batch: int, planes: int, rows: int, per_row: int, budget: int):
    """Yield ``(b, p0, p1, y0, y1)``: plane and row ranges whose temporaries fit ``budget``.

    A chunk is either several whole planes of one batch element or a band of rows of one
    plane, so that its pixels are contiguous in the planes' row-major layout.
    """
    per_plane = per_row * rows
    if per_plane <= budget:
        step = max(1, min(planes, budget // per_plane))
        for b in range(batch):
            for p0 in range(0, planes, step):
                yield b, p0, min(planes, p0 + step), 0, rows
    else:
        step = max(1, budget // per_row)
        for b in range(batch):
            for p in range(planes):
                for y0 in range(0, rows, step):
                    yield b, p, p + 1, y0, min(rows, y0 + step)


def _max_chunk_pixels(planes: int, rows: int, width: int, per_row: int, budget: int) -> int:
    per_plane = per_row * rows
    if per_plane <= budget:
        return max(1, min(planes, budget // per_plane)) * rows * width
    return min(rows, max(1, budget // per_row)) * width


def _gwc_into(
    out: torch.Tensor, left: torch.Tensor, right: torch.Tensor, groups: int, d_eff: int
) -> None:
    """Write the group-wise correlation volume into ``out [B, G, D, H, W]``.

    Columns ``x < d`` are left with garbage for :func:`_zero_invalid` to clear.
    """
    b, c, h, w = left.shape
    cg = c // groups
    t = _tile_size(w, cg)
    win = t + d_eff - 1
    per_row = 2 * cg * w + w * win  # channel-last left + right, the tile products
    budget = _budget(left, per_row)
    max_pix = _max_chunk_pixels(groups, h, w, per_row, budget)
    lt = left.new_empty(max_pix + d_eff - 1, cg)  # slack: windows read past the chunk
    rt = right.new_empty(max_pix, cg)
    prod = left.new_empty(max_pix // t, win, t)
    l5 = left.view(b, groups, cg, h, w)
    r5 = right.view(b, groups, cg, h, w)
    for bi, p0, p1, y0, y1 in _chunks(b, groups, h, per_row, budget):
        n_planes, n_rows = p1 - p0, y1 - y0
        n_pix = n_planes * n_rows * w
        n_tiles, tiles_per_plane = n_pix // t, n_rows * w // t
        # channel-last copies; 1/Cg turns the channel sum into GwcNet's mean
        torch.mul(
            l5[bi, p0:p1, :, y0:y1].permute(0, 2, 3, 1),
            1.0 / cg,
            out=lt[:n_pix].view(n_planes, n_rows, w, cg),
        )
        lt[n_pix : n_pix + d_eff - 1].zero_()
        rt[:n_pix].view(n_planes, n_rows, w, cg).copy_(r5[bi, p0:p1, :, y0:y1].permute(0, 2, 3, 1))
        left_win = lt.as_strided((n_tiles, win, cg), (t * cg, cg, 1), lt.storage_offset())
        right_tile = rt[:n_pix].view(n_tiles, t, cg).transpose(1, 2)  # [tiles, Cg, T]
        block = prod[:n_tiles]
        torch.bmm(left_win, right_tile, out=block)  # [tiles, T + D - 1, T]: <l[j], r[i]>
        # band j = i + d of each block, as (plane, tile, d, i)
        band = block.as_strided(
            (n_planes, tiles_per_plane, d_eff, t),
            (tiles_per_plane * win * t, win * t, t, t + 1),
            block.storage_offset(),
        )
        o = out[bi, p0:p1, :, y0:y1]  # [planes, D, rows, W]
        so = o.stride()
        if d_eff > 1:
            # skewed destination: (plane, d, tile, i) -> o[plane, d, pixel tile*T + i + d]
            dst = o.as_strided(
                (n_planes, d_eff - 1, tiles_per_plane, t),
                (so[0], so[1] + 1, t, 1),
                o.storage_offset(),
            )
            dst.copy_(band[:, :, : d_eff - 1].transpose(1, 2))
        last = band[:, :, d_eff - 1].reshape(n_planes, n_rows, w)
        o[:, d_eff - 1, :, d_eff - 1 :] = last[..., : w - d_eff + 1]


def _gwc_grad(
    grad: torch.Tensor,
    left: torch.Tensor,
    right: torch.Tensor,
    groups: int,
    d_eff: int,
    need_left: bool,
    need_right: bool,
) -> tuple[torch.Tensor | None, torch.Tensor | None]:
    """Gradients of the group-wise correlation volume w.r.t. left and right.

    ``grad [B, G, D, H, W]`` (planes contiguous). With ``g = grad / Cg``:
    ``d left[x] = sum_d g[d, x] right[x - d]`` and ``d right[u] = sum_d g[d, u + d] left[u + d]``,
    both over valid pairs only. Computed per tile as products of the band matrices
    (``[T + D - 1, T]`` for right-pixel tiles, ``[T, T + D - 1]`` for left-pixel tiles) with
    the feature windows.
    """
    b, c, h, w = left.shape
    cg = c // groups
    t = _tile_size(w, cg)
    win = t + d_eff - 1
    per_row = 4 * cg * w + 2 * w * win + d_eff * w
    budget = _budget(left, per_row)
    max_pix = _max_chunk_pixels(groups, h, w, per_row, budget)
    gl = torch.empty_like(left) if need_left else None
    gr = torch.empty_like(right) if need_right else None
    lt = left.new_empty(max_pix + d_eff - 1, cg)
    rt = right.new_empty(d_eff - 1 + max_pix, cg)  # front slack: windows read before it
    mat = left.new_empty(max_pix // t, win, t)
    feat_t = left.new_empty(max_pix, cg)
    l5 = left.view(b, groups, cg, h, w)
    r5 = right.view(b, groups, cg, h, w)
    gl5 = gl.view(b, groups, cg, h, w) if gl is not None else None
    gr5 = gr.view(b, groups, cg, h, w) if gr is not None else None
    masks: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
    for bi, p0, p1, y0, y1 in _chunks(b, groups, h, per_row, budget):
        n_planes, n_rows = p1 - p0, y1 - y0
        n_pix = n_planes * n_rows * w
        n_tiles, tiles_per_plane = n_pix // t, n_rows * w // t
        if n_rows not in masks:
            col = (torch.arange(tiles_per_plane * t, device=grad.device) % w).view(-1, t)
            disp = torch.arange(d_eff, device=grad.device)
            # right-pixel tiles, band (tile, d, i): left pixel col + d inside the row
            outside_r = (col[:, None, :] + disp[None, :, None]) >= w
            # left-pixel tiles, band (tile, i, d'') with d = D - 1 - d'': col - d >= 0
            outside_l = col[:, :, None] < (d_eff - 1 - disp)[None, None, :]
            masks[n_rows] = (outside_r, outside_l)
        outside_r, outside_l = masks[n_rows]
        g = grad[bi, p0:p1, :d_eff, y0:y1]  # [planes, D, rows, W]
        sg = g.stride()
        block = mat[:n_tiles]
        if gr5 is not None:
            torch.mul(
                l5[bi, p0:p1, :, y0:y1].permute(0, 2, 3, 1),
                1.0 / cg,
                out=lt[:n_pix].view(n_planes, n_rows, w, cg),
            )
            lt[n_pix : n_pix + d_eff - 1].zero_()
            block.zero_()
            band = block.as_strided(
                (n_planes, tiles_per_plane, d_eff, t),
                (tiles_per_plane * win * t, win * t, t, t + 1),
                block.storage_offset(),
            )
            if d_eff > 1:
                src = g.as_strided(
                    (n_planes, tiles_per_plane, d_eff - 1, t),
                    (sg[0], t, sg[1] + 1, 1),
                    g.storage_offset(),
                )
                band[:, :, : d_eff - 1].copy_(src)
            last = g.new_zeros(n_planes, n_rows, w)
            last[..., : w - d_eff + 1] = g[:, d_eff - 1, :, d_eff - 1 :]
            band[:, :, d_eff - 1].copy_(last.view(n_planes, tiles_per_plane, t))
            band.masked_fill_(outside_r.view(1, tiles_per_plane, d_eff, t), 0)
            left_win = lt.as_strided((n_tiles, win, cg), (t * cg, cg, 1), lt.storage_offset())
            out_t = feat_t[:n_pix].view(n_tiles, t, cg)
            torch.bmm(block.transpose(1, 2), left_win, out=out_t)  # [tiles, T, Cg]
            gr5[bi, p0:p1, :, y0:y1].copy_(
                feat_t[:n_pix].view(n_planes, n_rows, w, cg).permute(0, 3, 1, 2)
            )
        if gl5 is not None:
            rt[: d_eff - 1].zero_()
            torch.mul(
                r5[bi, p0:p1, :, y0:y1].permute(0, 2, 3, 1),
                1.0 / cg,
                out=rt[d_eff - 1 : d_eff - 1 + n_pix].view(n_planes, n_rows, w, cg),
            )
            lblock = block.view(-1)[: n_tiles * t * win].view(n_tiles, t, win)
            lblock.zero_()
            band_l = lblock.as_strided(
                (n_planes, tiles_per_plane, t, d_eff),
                (tiles_per_plane * t * win, t * win, win + 1, 1),
                lblock.storage_offset(),
            )
            flipped = g.flip(1)  # [planes, D, rows, W], d'' = D - 1 - d
            band_l.copy_(flipped.view(n_planes, d_eff, tiles_per_plane, t).permute(0, 2, 3, 1))
            del flipped
            band_l.masked_fill_(outside_l.view(1, tiles_per_plane, t, d_eff), 0)
            right_win = rt.as_strided((n_tiles, win, cg), (t * cg, cg, 1), rt.storage_offset())
            out_t = feat_t[:n_pix].view(n_tiles, t, cg)
            torch.bmm(lblock, right_win, out=out_t)
            gl5[bi, p0:p1, :, y0:y1].copy_(
                feat_t[:n_pix].view(n_planes, n_rows, w, cg).permute(0, 3, 1, 2)
            )
    return gl, gr


# ------------------------------------------------------------------------------------------
# autograd
# ------------------------------------------------------------------------------------------


class VolumeFunction(torch.autograd.Function):
    """One volume made of channel blocks (concat / group-wise parts), one buffer.

    ``VolumeFunction.apply(kinds, D, left_0, right_0, left_1, right_1, ...)``: ``kinds[i]`` is
    ``"concat"`` (part ``i`` has ``2 C_i`` channels) or an int, the groups of a group-wise
    correlation part; the features are contiguous ``[B, C_i, H, W]`` of one dtype. Returns
    ``[B, sum(channels), D, H, W]``. :func:`semstereo.models.cost_volumes.build_volume` checks
    the arguments and is the way to call it.
    """

    @staticmethod
    def forward(ctx, kinds: tuple, num_disparities: int, *features: torch.Tensor):  # type: ignore[override]
        left0 = features[0]
        with torch.autocast(left0.device.type, enabled=False):
            return VolumeFunction._forward(ctx, kinds, num_disparities, features)

    @staticmethod
    def _forward(ctx, kinds: tuple, num_disparities: int, features: tuple) -> torch.Tensor:
        left0 = features[0]
        b, _, h, w = left0.shape
        d_eff = min(num_disparities, w)
        channels = [
            2 * features[2 * i].shape[1] if k == "concat" else k for i, k in enumerate(kinds)
        ]
        out = _new_volume(left0, b, sum(channels), num_disparities, h, w)
        c0 = 0
        for i, (kind, ch) in enumerate(zip(kinds, channels)):
            left, right = features[2 * i], features[2 * i + 1]
            part = out[:, c0 : c0 + ch]
            if kind == "concat":
                _concat_into(part, left, right, d_eff)
            else:
                _gwc_into(part, left, right, ch, d_eff)
            c0 += ch
        _zero_invalid(out, d_eff)
        ctx.kinds, ctx.channels, ctx.d_eff = kinds, channels, d_eff
        ctx.save_for_backward(*features)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        with torch.autocast(grad.device.type, enabled=False):
            return VolumeFunction._backward(ctx, grad)

    @staticmethod
    def _backward(ctx, grad: torch.Tensor) -> tuple:
        features = ctx.saved_tensors
        grad = grad.to(features[0].dtype)
        if any(s != e for s, e in zip(grad.stride()[2:], _plane_strides(grad))):
            grad = grad.contiguous()
        grads: list[torch.Tensor | None] = []
        c0 = 0
        for i, (kind, ch) in enumerate(zip(ctx.kinds, ctx.channels)):
            left, right = features[2 * i], features[2 * i + 1]
            need_l = ctx.needs_input_grad[2 + 2 * i]
            need_r = ctx.needs_input_grad[3 + 2 * i]
            part = grad[:, c0 : c0 + ch]
            if not (need_l or need_r):
                grads += [None, None]
            elif kind == "concat":
                gl, gr = _concat_grad(part, left.shape[1], ctx.d_eff)
                grads += [gl if need_l else None, gr if need_r else None]
            else:
                gl, gr = _gwc_grad(part, left, right, ch, ctx.d_eff, need_l, need_r)
                grads += [gl, gr]
            c0 += ch
        return (None, None, *grads)


def _plane_strides(t: torch.Tensor) -> tuple[int, int, int]:
    h, w = t.shape[-2:]
    return (h * w, w, 1)
