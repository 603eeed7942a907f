"""The paths added for speed compute what the references compute: cost volumes with
32-pixel tiles, CPU chunking and huge-page allocation, the concatenation volume's backward at
the borders, contiguous head upsampling, right-view semantic features, and the cross-entropy
label check without a host sync."""

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

import semstereo.models.cost_volume_kernels as kernels
import semstereo.models.cost_volumes as cv
from semstereo.losses.semantic import semantic_cross_entropy
from semstereo.models.cost_volume_reference import (
    concat_volume_loop,
    correlation_volume_loop,
    gwc_volume_loop,
)
from semstereo.models.semantic import SemanticBranch
from semstereo.models.stereo_net import StereoNet, upsample_cost

ROOT = Path(__file__).resolve().parents[1]


def _pair(b, c, h, w, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    left = torch.randn(b, c, h, w, generator=g, dtype=dtype, requires_grad=True)
    right = torch.randn(b, c, h, w, generator=g, dtype=dtype, requires_grad=True)
    return left, right


def _same_values_and_grads(fast, slow, left, right, atol=1e-12):
    v_fast, v_slow = fast(left, right), slow(left, right)
    torch.testing.assert_close(v_fast, v_slow, atol=atol, rtol=0)
    up = torch.randn_like(v_slow)
    for a, b in zip(
        torch.autograd.grad(v_fast, (left, right), up),
        torch.autograd.grad(v_slow, (left, right), up),
    ):
        torch.testing.assert_close(a, b, atol=atol, rtol=0)


@pytest.mark.parametrize(
    "shape", [(1, 64, 3, 32, 9, 2), (2, 32, 2, 64, 40, 1), (1, 96, 2, 96, 5, 3)]
)
def test_wide_groups_use_32_pixel_tiles_and_equal_the_loop(shape):
    b, c, h, w, d, g = shape
    assert kernels._tile_size(w, c // g) == 32
    left, right = _pair(b, c, h, w, seed=d)
    _same_values_and_grads(
        lambda x, y: cv.build_gwc_volume(x, y, d, g),
        lambda x, y: gwc_volume_loop(x, y, d, g),
        left,
        right,
    )


def test_narrow_groups_keep_16_pixel_tiles():
    assert (
        kernels._tile_size(128, 8) == 16
        and kernels._tile_size(24, 40) == 8
        and kernels._tile_size(7, 64) == 1
    )


def test_cpu_chunk_cap_splits_the_work_and_equals_the_loop(monkeypatch):
    # a cap of one row's temporaries: every chunk is one row of one plane
    monkeypatch.setattr(kernels, "_CPU_CHUNK", 1)
    left, right = _pair(2, 12, 5, 16, seed=7)
    assert kernels._budget(left, 99) == 99
    _same_values_and_grads(
        lambda x, y: cv.build_gwc_volume(x, y, 6, 3),
        lambda x, y: gwc_volume_loop(x, y, 6, 3),
        left,
        right,
    )
    _same_values_and_grads(
        lambda x, y: cv.build_correlation_volume(x, y, 6),
        lambda x, y: correlation_volume_loop(x, y, 6),
        left,
        right,
    )


def test_huge_page_volume_equals_the_loop_and_is_contiguous():
    # 1 x 64 x 24 x 32 x 64 float32 = 12 MiB: allocated with the huge-page hint
    left, right = _pair(1, 32, 32, 64, seed=3, dtype=torch.float32)
    with torch.no_grad():
        fast = cv.build_concat_volume(left, right, 24)
        slow = concat_volume_loop(left, right, 24)
    assert fast.numel() * fast.element_size() >= 2 * kernels._HUGE_PAGE
    assert fast.is_contiguous()
    assert torch.equal(fast, slow)


def test_huge_page_hint_accepts_any_address():
    buf = torch.empty(3 * kernels._HUGE_PAGE // 4 + 5)  # unaligned, not a whole number of pages
    kernels._advise_huge_pages(buf.data_ptr() + 4, buf.numel() * 4 - 4)
    kernels._advise_huge_pages(buf.data_ptr(), 16)  # no whole huge page inside: nothing to do
    small = kernels._new_volume(buf, 2, 3)
    assert small.shape == (2, 3)


@pytest.mark.parametrize("w, d", [(16, 4), (7, 9), (5, 5), (12, 11), (9, 1)])
def test_concat_backward_border_columns_equal_the_loop(w, d):
    left, right = _pair(2, 3, 4, w, seed=w + d)
    _same_values_and_grads(
        lambda x, y: cv.build_concat_volume(x, y, d),
        lambda x, y: concat_volume_loop(x, y, d),
        left,
        right,
    )


def test_zero_invalid_clears_exactly_the_columns_left_of_d():
    out = torch.full((1, 2, 5, 3, 4), float("nan"))
    kernels._zero_invalid(out, 3)  # D = 5, d_eff = 3 (planes 3, 4 beyond W-capped range)
    for d in range(5):
        plane = out[:, :, d]
        if d >= 3:
            assert torch.equal(plane, torch.zeros_like(plane))
        else:
            assert torch.equal(plane[..., :d], torch.zeros_like(plane[..., :d]))
            assert plane[..., d:].isnan().all()


def test_head_upsampling_is_contiguous_and_trilinear():
    cost = torch.randn(2, 1, 6, 5, 7, dtype=torch.float64)
    for align in (False, True):
        up = upsample_cost(cost, 24, (20, 28), align)
        assert up.is_contiguous()
        ref = F.interpolate(cost, (24, 20, 28), mode="trilinear", align_corners=align)[:, 0]
        torch.testing.assert_close(up, ref)


def test_semantic_features_without_logits_are_the_branch_features():
    torch.manual_seed(0)
    branch = SemanticBranch(8, 16, (1, 2), 5).eval()
    x = torch.randn(2, 8, 6, 10)
    logits, feats = branch(x)
    assert logits.shape == (2, 5, 6, 10) and feats.shape == (2, 16, 6, 10)
    no_logits, feats_only = branch(x, with_logits=False)
    assert no_logits is None
    torch.testing.assert_close(feats_only, feats)


def test_right_view_needs_no_logits_and_the_confidence_is_unchanged():
    torch.manual_seed(0)
    tiny = dict(max_disp=16, width=0.125, spp_pool_sizes=(4, 2, 1, 1), semantic_channels=16)
    model = StereoNet(num_classes=4, confidence=True, residual=True, **tiny).eval()
    g = torch.Generator().manual_seed(1)
    left, right = torch.randn(1, 3, 32, 64, generator=g), torch.randn(1, 3, 32, 64, generator=g)
    calls = []
    handle = model.semantic.classifier.register_forward_hook(lambda *a: calls.append(1))
    with torch.no_grad():
        out = model(left, right)
        # the confidence from the features of the whole branch run on the right view
        enc_l, enc_r = model.encoder(left), model.encoder(right)
        match_l = model.features(enc_l["quarter"])["match"]
        match_r = model.features(enc_r["quarter"])["match"]
        _, sem_l = model.semantic(enc_l["quarter"])
        _, sem_r = model.semantic(enc_r["quarter"])
        conf = model.confidence(match_l, match_r, sem_l, sem_r, 4)
    handle.remove()
    assert calls == [1, 1, 1]  # the model's forward ran the classifier on the left view only
    assert "sem_logits_right" not in out
    torch.testing.assert_close(out["confidence"], conf)


def test_label_check_runs_on_the_cpu_by_default_and_can_be_switched_off():
    logits = torch.randn(1, 2, 3, 3)
    sem = torch.tensor([[[0, 1, 5], [0, 1, 1], [255, 0, 0]]])
    has = torch.ones(1, dtype=torch.bool)
    with pytest.raises(ValueError, match="class index 5"):
        semantic_cross_entropy(logits, sem, has)
    # without the (host-side) check the kernel's own bound check is what stops it
    with pytest.raises((IndexError, RuntimeError)):
        semantic_cross_entropy(logits, sem, has, check_labels=False)
    ok = sem.clone()
    ok[0, 0, 2] = 1
    for check in (None, True, False):
        loss = semantic_cross_entropy(logits, ok, has, check_labels=check)
        ref = F.cross_entropy(logits, ok, ignore_index=255)
        torch.testing.assert_close(loss, ref)


def test_label_check_defaults_off_away_from_the_cpu(monkeypatch):
    # on a GPU the default must not read the mask back to the host: no .any() on it
    logits = torch.randn(1, 2, 2, 2, device="meta")
    sem = torch.zeros(1, 2, 2, dtype=torch.int64, device="meta")
    has = torch.ones(1, dtype=torch.bool, device="meta")
    loss = semantic_cross_entropy(logits, sem, has)
    assert loss.device.type == "meta"
    with pytest.raises((NotImplementedError, RuntimeError)):
        semantic_cross_entropy(logits, sem, has, check_labels=True)


def test_channels_last_refuses_narrow_cpu_models():
    """Narrow (2-9 channel) 2D convolutions in channels-last crash PyTorch's CPU kernels."""
    import pytest

    from semstereo.errors import ConfigError
    from semstereo.models.blocks import to_channels_last

    narrow = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3), torch.nn.Conv2d(8, 16, 3))
    with pytest.raises(ConfigError, match="at least 10 channels"):
        to_channels_last(narrow)
    # 1-channel heads and narrow 3D convolutions are fine (every full-width model has them)
    wide = torch.nn.Sequential(
        torch.nn.Conv2d(3, 16, 3), torch.nn.Conv3d(16, 4, 3), torch.nn.Conv2d(16, 1, 3)
    )
    to_channels_last(wide)
    assert wide[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert wide[1].weight.is_contiguous(memory_format=torch.channels_last_3d)


def test_channels_last_accepts_the_full_width_paper_model():
    """The guard must not refuse the paper configs (their 1-channel heads are fine)."""
    from semstereo.config import load_config
    from semstereo.models import build_model
    from semstereo.models.blocks import to_channels_last

    model = build_model(load_config(ROOT / "configs/sgnet/vkitti2_psmnet_sgnet.yaml"))
    to_channels_last(model)
