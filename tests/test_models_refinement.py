"""StereoNet's image-guided refinement (models/refinement.py) and its place in FAMNet."""

from __future__ import annotations

import pytest
import torch

from semstereo.config import load_config
from semstereo.errors import ConfigError
from semstereo.models import build_model
from semstereo.models.refinement import ImageGuidedRefinement, warp_right_to_left

FAMNET_SGNET = "configs/famnet/famnet_sgnet.yaml"
TINY = ["model.width=0.25", "model.max_disp=32", "data.label_set=vkitti2"]


def test_warp_by_a_whole_disparity_shifts_the_right_image():
    torch.manual_seed(0)
    right = torch.rand(2, 3, 5, 9)
    disp = torch.full((2, 1, 5, 9), 2.0)
    warped = warp_right_to_left(right, disp)
    # left pixel x sees the right pixel x - 2; the first two columns fall outside (zeros)
    assert torch.allclose(warped[..., 2:], right[..., :-2], atol=1e-6)
    assert torch.all(warped[..., :2] == 0)


def test_warp_by_half_a_pixel_is_the_mean_of_the_two_neighbours():
    right = torch.arange(10.0).view(1, 1, 1, 10).repeat(1, 1, 3, 1)
    warped = warp_right_to_left(right, torch.full((1, 1, 3, 10), 0.5))
    assert torch.allclose(warped[..., 1:], right[..., 1:] - 0.5, atol=1e-5)


def test_untrained_refinement_returns_its_input_and_its_weights_move_it():
    torch.manual_seed(0)
    ref = ImageGuidedRefinement(max_disp=32, channels=8, dilations=(1, 2))
    ref.reset_last_layer()
    ref.eval()
    disp = torch.rand(1, 1, 16, 24) * 30
    left, right = torch.randn(1, 3, 16, 24), torch.randn(1, 3, 16, 24)
    assert torch.equal(ref(disp, left, right), disp)
    with torch.no_grad():
        ref.out.weight.normal_(0, 0.5)
    moved = ref(disp, left, right)
    assert (moved - disp).abs().max() > 0.1
    assert moved.min() >= 0  # relu(d + residual)


def test_the_warp_error_is_an_input_and_reads_the_right_image():
    torch.manual_seed(0)
    with_error = ImageGuidedRefinement(max_disp=32, channels=8, dilations=(1,), warp_error=True)
    plain = ImageGuidedRefinement(max_disp=32, channels=8, dilations=(1,), warp_error=False)
    assert with_error.stem[0].in_channels == 5 and plain.stem[0].in_channels == 4
    disp = torch.rand(1, 1, 12, 20) * 8
    left = torch.randn(1, 3, 12, 20)
    for ref, reads_right in ((with_error, True), (plain, False)):
        ref.eval()
        a = ref(disp, left, torch.randn(1, 3, 12, 20))
        b = ref(disp, left, torch.randn(1, 3, 12, 20))
        assert (not torch.equal(a, b)) == reads_right


def test_bad_sizes_are_config_errors():
    with pytest.raises(ConfigError, match="model.refinement.channels"):
        ImageGuidedRefinement(max_disp=32, channels=0)
    with pytest.raises(ConfigError, match="dilations"):
        ImageGuidedRefinement(max_disp=32, dilations=[1, 0])


def test_famnet_refinement_changes_the_final_disparity():
    over = [*TINY, "model.famnet.refinement.enabled=true", "model.famnet.refinement.channels=16"]
    torch.manual_seed(0)
    model = build_model(load_config(FAMNET_SGNET, over))
    assert model.refinement is not None and model.refinement.blocks[0].conv.in_channels == 4
    model.eval()
    left, right = torch.randn(1, 3, 64, 96), torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        before = model(left, right)["disp"]
        model.refinement.out.weight.normal_(0, 0.5)
        after = model(left, right)["disp"]
    assert before.shape == after.shape == (1, 1, 64, 96)
    assert (after - before).abs().max() > 0.05
    off = build_model(load_config(FAMNET_SGNET, TINY))
    assert off.refinement is None
