"""Classical OpenCV stereo baselines, scored by the same evaluator as the networks.

``bm``
    ``cv2.StereoBM`` (SAD block matching, winner takes all) on grey images.
``sgbm``
    ``cv2.StereoSGBM`` (semi-global matching over block costs) on RGB images. P1/P2 of 0 in
    the config mean OpenCV's advice, ``8 * 3 * b^2`` and ``32 * 3 * b^2``.
``census``
    SGBM on census-transformed images (Roy and Dhillon, "Current SOTA Stereo Depth Estimation
    Techniques", the section on census matching): each pixel's ``w x w`` window (default
    5 x 5) becomes ``w*w - 1`` bits (neighbour darker than the centre = 1), packed into
    ``ceil(bits / 8)`` 8-bit channels; SGBM then matches those channels. SGBM's pixel cost
    on packed bytes is not a Hamming distance, so this is "SGBM on census images" as the
    report does it, not census SGM.

Every method returns disparity ``float32 [H, W]`` in pixels with 0 where it gave no value
(OpenCV marks those negative); the evaluator fills such holes as the KITTI devkit does.
``num_disparities`` of 0 means the model's ``max_disp`` rounded up to a multiple of 16.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

from semstereo.classical.limits import clamp_num_disparities
from semstereo.config_classical import BaselinesConfig, BMConfig, SGBMConfig
from semstereo.registry import CLASSICAL_METHODS

ClassicalMethod = Callable[[np.ndarray, np.ndarray, BaselinesConfig, int], np.ndarray]

_SGBM_MODES = {
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "sgbm_3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
}


def num_disparities(requested: int, max_disp: int) -> int:
    """Disparities a matcher searches (``0 .. n - 1``) before an image's width lowers them:
    ``requested`` (a ``num_disparities`` key), or ``max_disp`` when it is 0, rounded up to a
    multiple of 16 (OpenCV's requirement)."""
    n = requested if requested > 0 else max_disp
    return max(16, -(-n // 16) * 16)


def _fixed_point_to_disparity(raw: np.ndarray) -> np.ndarray:
    disp = raw.astype(np.float32) / 16.0  # OpenCV stores disparity x 16 in int16
    disp[disp <= 0] = 0.0
    return disp


def _check_pair(left: np.ndarray, right: np.ndarray) -> None:
    if left.shape != right.shape or left.dtype != np.uint8:
        raise ValueError(
            f"classical stereo needs two uint8 images of one size, got {left.shape} {left.dtype} "
            f"and {right.shape} {right.dtype}"
        )


def _sgbm(left: np.ndarray, right: np.ndarray, p: SGBMConfig, max_disp: int) -> np.ndarray:
    channels = 1 if left.ndim == 2 else left.shape[2]
    b = p.block_size
    n = num_disparities(p.num_disparities, max_disp)
    n = clamp_num_disparities(left.shape[1], n, b, matcher=p.mode, key="baselines.[census.]sgbm")
    matcher = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=n,
        blockSize=b,
        P1=p.p1 or 8 * channels * b * b,
        P2=p.p2 or 32 * channels * b * b,
        disp12MaxDiff=p.disp12_max_diff,
        preFilterCap=p.pre_filter_cap,
        uniquenessRatio=p.uniqueness_ratio,
        speckleWindowSize=p.speckle_window_size,
        speckleRange=p.speckle_range,
        mode=_SGBM_MODES[p.mode],
    )
    return _fixed_point_to_disparity(matcher.compute(left, right))


@CLASSICAL_METHODS.register("sgbm")
def sgbm(left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int) -> np.ndarray:
    """OpenCV SGBM on RGB ``uint8 [H, W, 3]`` images -> disparity [H, W] (0 = none)."""
    _check_pair(left, right)
    return _sgbm(np.ascontiguousarray(left[..., ::-1]), np.ascontiguousarray(right[..., ::-1]),
                 cfg.sgbm, max_disp)  # fmt: skip


@CLASSICAL_METHODS.register("bm")
def bm(left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int) -> np.ndarray:
    """OpenCV block matching on the grey images -> disparity [H, W] (0 = none)."""
    _check_pair(left, right)
    p: BMConfig = cfg.bm
    block = p.block_size if p.block_size % 2 else p.block_size + 1
    n = clamp_num_disparities(
        left.shape[1], num_disparities(p.num_disparities, max_disp), max(block, 5)
    )
    matcher = cv2.StereoBM_create(numDisparities=n, blockSize=max(block, 5))
    matcher.setPreFilterCap(p.pre_filter_cap)
    matcher.setTextureThreshold(p.texture_threshold)
    matcher.setUniquenessRatio(p.uniqueness_ratio)
    matcher.setSpeckleWindowSize(p.speckle_window_size)
    matcher.setSpeckleRange(p.speckle_range)
    grey_l = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    grey_r = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    return _fixed_point_to_disparity(matcher.compute(grey_l, grey_r))


def census_transform(image: np.ndarray, window: int = 5) -> np.ndarray:
    """Census bits of each pixel's ``window x window`` neighbourhood, packed into bytes.

    Args:
        image: ``uint8 [H, W]`` grey or ``[H, W, 3]`` RGB (converted to grey).
        window: odd window size.
    Returns:
        ``uint8 [H, W, ceil((window^2 - 1) / 8)]``; bit k of the descriptor is 1 where the
        k-th neighbour (row-major, centre skipped) is darker than the centre. Borders are
        replicated.
    """
    if window < 3 or window % 2 == 0:
        raise ValueError(f"census window must be odd and >= 3, got {window}")
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    r = window // 2
    padded = np.pad(grey, r, mode="edge")
    h, w = grey.shape
    offsets = [(dy, dx) for dy in range(window) for dx in range(window) if (dy, dx) != (r, r)]
    n_bytes = -(-len(offsets) // 8)
    out = np.zeros((h, w, n_bytes), np.uint8)
    for k, (dy, dx) in enumerate(offsets):  # loop over window offsets, not pixels
        bit = (padded[dy : dy + h, dx : dx + w] < grey).astype(np.uint8)
        out[..., k // 8] |= bit << (k % 8)
    return out


@CLASSICAL_METHODS.register("census")
def census(left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int) -> np.ndarray:
    """SGBM on census-transformed images -> disparity [H, W] (0 = none)."""
    _check_pair(left, right)
    w = cfg.census.window
    cl, cr = census_transform(left, w), census_transform(right, w)
    if cl.shape[2] not in (1, 3):  # OpenCV SGBM matches 1- or 3-channel images only
        raise ValueError(
            f"baselines.census.window={w} gives {cl.shape[2]} descriptor bytes; "
            "SGBM takes 1 or 3 channels, so use a window of 3 or 5"
        )
    return _sgbm(cl, cr, cfg.census.sgbm, max_disp)


def run_classical(
    method: str, left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int
) -> np.ndarray:
    """Disparity of ``method`` (sgbm | bm | census) for an RGB pair; KeyError lists methods."""
    return CLASSICAL_METHODS.get(method)(left, right, cfg, max_disp)
