"""The improved classical methods of Roy and Dhillon's report, each on BM or on SGBM.

The report ("Current SOTA Stereo Depth Estimation Techniques", section III.A) changes what
OpenCV's matchers see, or refines what they find. Each variant is registered twice in
``CLASSICAL_METHODS``, as ``<matcher>_<variant>``, so ``semstereo eval --method NAME`` runs it
through the same evaluator as the networks:

=========================================  ===============================================
method                                     what the matcher runs on / does
=========================================  ===============================================
``bm_canny_overlay``, ``sgbm_canny_overlay``  III.A.1: the images with their Canny edges
                                           drawn on, black where the neighbourhood is
                                           bright and white where it is dark
``bm_sobel``, ``sgbm_sobel``               III.A.2: the Sobel gradient magnitude (8-bit)
``bm_canny``, ``sgbm_canny``               III.A.2: the Canny edge map (0 or 255)
``bm_coarse_to_fine``,                     III.A.4: the raw images give the coarse map
``sgbm_coarse_to_fine``                    ``d0``; a block-mean hybrid cost then picks
                                           ``d0 + k`` for ``k`` in ``-delta .. delta``
=========================================  ===============================================

``bm`` is ``cv2.StereoBM`` on grey images, ``sgbm`` is ``cv2.StereoSGBM`` on RGB (or on the
one-channel map), both with the settings of ``baselines.bm`` / ``baselines.sgbm``: the same as
the raw ``bm`` / ``sgbm`` methods, so a variant differs from its raw method only where the
report changes something. The variant's own parameters are under ``baselines.canny_overlay``,
``baselines.canny``, ``baselines.sobel`` and ``baselines.coarse_to_fine``. The report prints
no value for any of them except the census window (III.A.3: "a fixed 5 x 5 window"); the
defaults chosen instead:

* Canny thresholds 50 / 150: the 1:3 low:high ratio Canny recommended; aperture 3
  (OpenCV's default). The report gives neither.
* Overlay colour: "black/white edges based on the lighting of the original image"
  (III.A.1). Here an edge pixel is drawn black where the mean grey of its 9 x 9
  neighbourhood is >= 128 and white below, so it contrasts with its surroundings.
* Sobel aperture 3 (OpenCV's default). The magnitude ``sqrt(gx^2 + gy^2)`` is divided by the
  kernel's response to a unit step (4 for aperture 3), so a full 0 -> 255 step maps to 255,
  and one fixed scale serves both views (a per-image stretch would not match left to right).
* Coarse to fine (III.A.4: "for each block, we check a fine window of pixels (d0 +- delta)
  ... based on a hybrid cost of [the mean absolute error] of image intensities, intensity
  gradients and census transform values"): delta = 2 px, block = the matcher's block size,
  equal weights, each term first scaled to ``[0, 1]``; see :func:`refine_coarse_to_fine`.

The disparity range is clamped to what each image's width allows
(:mod:`semstereo.classical.limits`), so any image size works or fails with one line naming
its size and the key to change.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from semstereo.classical import opencv
from semstereo.classical.limits import check_height
from semstereo.config_classical import (
    BaselinesConfig,
    CannyConfig,
    CannyOverlayConfig,
    CoarseToFineConfig,
    SobelConfig,
)
from semstereo.errors import ConfigError
from semstereo.registry import CLASSICAL_METHODS

MATCHERS = ("bm", "sgbm")
VARIANTS = ("canny_overlay", "sobel", "canny", "coarse_to_fine")
SOBEL_APERTURES = (1, 3, 5, 7)
CANNY_APERTURES = (3, 5, 7)
# bits set in each byte value, for Hamming distances between packed census descriptors
_POPCOUNT = np.array([bin(v).count("1") for v in range(256)], np.uint8)


# ------------------------------------------------------------------------------ checks
def _odd(value: int, key: str, minimum: int = 1) -> None:
    if value < minimum or value % 2 == 0:
        raise ConfigError(f"{key} must be an odd integer >= {minimum}, got {value}")


def _one_of(value: int, allowed: tuple[int, ...], key: str) -> None:
    if value not in allowed:
        raise ConfigError(f"{key} must be one of {', '.join(map(str, allowed))}, got {value}")


def _check_canny(p: CannyConfig | CannyOverlayConfig, key: str) -> None:
    if not 0 <= p.low_threshold <= p.high_threshold:
        raise ConfigError(
            f"{key}.low_threshold and high_threshold must satisfy 0 <= low <= high, got "
            f"{p.low_threshold} and {p.high_threshold}"
        )
    _one_of(p.aperture_size, CANNY_APERTURES, f"{key}.aperture_size")


def _check_coarse_to_fine(p: CoarseToFineConfig) -> None:
    key = "baselines.coarse_to_fine"
    if p.delta < 0:
        raise ConfigError(f"{key}.delta must be >= 0 (pixels), got {p.delta}")
    if p.block_size != 0:
        _odd(p.block_size, f"{key}.block_size (0 = the matcher's)")
    _odd(p.census_window, f"{key}.census_window", minimum=3)
    _one_of(p.sobel_ksize, SOBEL_APERTURES, f"{key}.sobel_ksize")
    weights = (p.weight_intensity, p.weight_gradient, p.weight_census)
    if min(weights) < 0 or sum(weights) <= 0:
        raise ConfigError(
            f"{key}.weight_intensity, weight_gradient and weight_census must be >= 0 with a "
            f"positive sum, got {weights}"
        )


# ----------------------------------------------------------------------- image inputs
def grey_of(image: np.ndarray) -> np.ndarray:
    """``uint8 [H, W]`` grey of an RGB ``uint8 [H, W, 3]`` image (a grey image as it is)."""
    return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image


def canny_edges(grey: np.ndarray, p: CannyConfig | CannyOverlayConfig) -> np.ndarray:
    """Canny edge map ``uint8 [H, W]``: 255 on an edge, 0 elsewhere (``cv2.Canny``)."""
    return cv2.Canny(grey, p.low_threshold, p.high_threshold, apertureSize=p.aperture_size)


def overlay_edges(
    image: np.ndarray, edges: np.ndarray, *, brightness_window: int, brightness_threshold: int
) -> np.ndarray:
    """Draw ``edges`` onto ``image`` in the colour that contrasts with the neighbourhood.

    Args:
        image: ``uint8 [H, W, 3]`` RGB.
        edges: ``[H, W]``, non-zero on an edge.
        brightness_window: odd box (pixels) whose mean grey is a pixel's local brightness;
            borders are mirrored (OpenCV's default for ``cv2.blur``).
        brightness_threshold: local brightness >= this draws black, below it white.
    Returns:
        ``uint8 [H, W, 3]``: ``image`` with every edge pixel set to 0 or 255.
    """
    grey = grey_of(image).astype(np.float32)
    w = brightness_window
    brightness = cv2.blur(grey, (w, w))
    on_edge = edges > 0
    out = image.copy()
    out[on_edge & (brightness >= brightness_threshold)] = 0
    out[on_edge & (brightness < brightness_threshold)] = 255
    return out


def sobel_step_gain(ksize: int) -> float:
    """Response of OpenCV's x-Sobel of aperture ``ksize`` to a unit step (4 for ``ksize=3``):
    the sum of the derivative kernel's positive taps times the sum of the smoothing taps."""
    kx, ky = cv2.getDerivKernels(1, 0, ksize)
    return float(kx[kx > 0].sum() * ky.sum())


def sobel_gradients(grey: np.ndarray, ksize: int) -> tuple[np.ndarray, np.ndarray]:
    """``(gx, gy)`` float64 ``[H, W]`` in grey levels per pixel: the Sobel derivatives of
    aperture ``ksize`` divided by :func:`sobel_step_gain`, so ``|g| <= 255``."""
    g = grey.astype(np.float64)
    scale = 1.0 / sobel_step_gain(ksize)
    gx = cv2.Sobel(g, cv2.CV_64F, 1, 0, ksize=ksize, scale=scale)
    gy = cv2.Sobel(g, cv2.CV_64F, 0, 1, ksize=ksize, scale=scale)
    return gx, gy


def sobel_magnitude(grey: np.ndarray, p: SobelConfig) -> np.ndarray:
    """``uint8 [H, W]``: ``gain * sqrt(gx^2 + gy^2)`` (:func:`sobel_gradients`), rounded and
    clipped to 0..255. A step of height ``s`` reads ``gain * s`` on both sides of it."""
    gx, gy = sobel_gradients(grey, p.ksize)
    return np.clip(np.rint(p.gain * np.hypot(gx, gy)), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------- matchers
def _bm_block(cfg: BaselinesConfig) -> int:
    block = cfg.bm.block_size if cfg.bm.block_size % 2 else cfg.bm.block_size + 1
    return max(block, 5)  # what the bm method gives OpenCV


def _match(
    matcher: str, left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int
) -> np.ndarray:
    """BM or SGBM on ``uint8`` RGB ``[H, W, 3]`` or one-channel ``[H, W]`` images ->
    disparity ``float32 [H, W]`` (pixels, 0 = none), with ``baselines.bm`` / ``.sgbm``."""
    if matcher == "bm":
        check_height(left.shape[0], _bm_block(cfg), key="baselines.bm")
        if left.ndim == 2:
            # the bm method converts RGB to grey; of three equal channels that is the channel
            # itself, exactly (OpenCV's integer weights sum to one)
            left, right = np.dstack([left] * 3), np.dstack([right] * 3)
        return opencv.bm(left, right, cfg, max_disp)
    if matcher == "sgbm":
        if left.ndim == 3:
            return opencv.sgbm(left, right, cfg, max_disp)
        return opencv._sgbm(left, right, cfg.sgbm, max_disp)
    raise ValueError(f"unknown matcher {matcher!r}; valid: {', '.join(MATCHERS)}")


def canny_overlay(
    left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int, *, matcher: str
) -> np.ndarray:
    """III.A.1: BM / SGBM on the RGB ``uint8 [H, W, 3]`` images with their Canny edges drawn
    on (:func:`overlay_edges`) -> disparity ``float32 [H, W]`` (pixels, 0 = none)."""
    opencv._check_pair(left, right)
    p = cfg.canny_overlay
    _check_canny(p, "baselines.canny_overlay")
    _odd(p.brightness_window, "baselines.canny_overlay.brightness_window")

    def draw(image: np.ndarray) -> np.ndarray:
        edges = canny_edges(grey_of(image), p)
        return overlay_edges(
            image,
            edges,
            brightness_window=p.brightness_window,
            brightness_threshold=p.brightness_threshold,
        )

    return _match(matcher, draw(left), draw(right), cfg, max_disp)


def sobel(
    left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int, *, matcher: str
) -> np.ndarray:
    """III.A.2: BM / SGBM on the 8-bit Sobel gradient magnitudes (:func:`sobel_magnitude`)
    of the RGB ``uint8 [H, W, 3]`` images -> disparity ``float32 [H, W]`` (0 = none)."""
    opencv._check_pair(left, right)
    p = cfg.sobel
    _one_of(p.ksize, SOBEL_APERTURES, "baselines.sobel.ksize")
    if p.gain <= 0:
        raise ConfigError(f"baselines.sobel.gain must be > 0, got {p.gain}")
    ml, mr = sobel_magnitude(grey_of(left), p), sobel_magnitude(grey_of(right), p)
    return _match(matcher, ml, mr, cfg, max_disp)


def canny(
    left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int, *, matcher: str
) -> np.ndarray:
    """III.A.2: BM / SGBM on the Canny edge maps (:func:`canny_edges`) of the RGB
    ``uint8 [H, W, 3]`` images -> disparity ``float32 [H, W]`` (0 = none)."""
    opencv._check_pair(left, right)
    p = cfg.canny
    _check_canny(p, "baselines.canny")
    el, er = canny_edges(grey_of(left), p), canny_edges(grey_of(right), p)
    return _match(matcher, el, er, cfg, max_disp)


# ---------------------------------------------------------------------- coarse to fine
@dataclass(frozen=True)
class HybridFeatures:
    """What the coarse-to-fine hybrid cost compares, for one view.

    Attributes:
        grey: float64 ``[H, W]``, grey levels 0..255.
        grad_x, grad_y: float64 ``[H, W]``, :func:`sobel_gradients` (grey levels per pixel).
        census: uint8 ``[H, W, nbytes]``, packed census bits (``baselines.census_transform``).
        bits: census bits per pixel, ``window^2 - 1``.
    """

    grey: np.ndarray
    grad_x: np.ndarray
    grad_y: np.ndarray
    census: np.ndarray
    bits: int


def hybrid_features(image: np.ndarray, *, census_window: int, sobel_ksize: int) -> HybridFeatures:
    """The :class:`HybridFeatures` of an RGB ``uint8 [H, W, 3]`` (or grey) image."""
    grey = grey_of(image)
    gx, gy = sobel_gradients(grey, sobel_ksize)
    return HybridFeatures(
        grey=grey.astype(np.float64),
        grad_x=gx,
        grad_y=gy,
        census=opencv.census_transform(grey, census_window),
        bits=census_window * census_window - 1,
    )


def fine_offsets(delta: int) -> list[int]:
    """``0, -1, 1, -2, 2, .., -delta, delta``: the search order, so that among equal costs
    the smallest change to ``d0`` wins (and of two, the smaller disparity)."""
    return [0] + [s * k for k in range(1, delta + 1) for s in (-1, 1)]


def refine_coarse_to_fine(
    left: HybridFeatures,
    right: HybridFeatures,
    d0: np.ndarray,
    *,
    delta: int,
    block_size: int,
    weights: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> np.ndarray:
    """Refine a coarse disparity over ``d0 + k``, ``k = -delta .. delta``, by a block-mean
    hybrid cost (vectorised: a loop over the ``2 delta + 1`` offsets only).

    The cost of pixel ``q = (y, x)`` at offset ``k`` compares the left view at ``q`` with the
    right view at ``x_r = x - (d0(q) + k)``::

        c(q, k) = (w_i |I_l - I_r| / 255
                   + w_g (|gx_l - gx_r| + |gy_l - gy_r|) / 1020
                   + w_c hamming(census_l, census_r) / bits) / (w_i + w_g + w_c)

    with ``I_r``, ``gx_r``, ``gy_r`` read at ``x_r`` by linear interpolation and the census
    at ``x_r`` rounded (half up); each term lies in ``[0, 1]`` (``|g| <= 255``, so a gradient
    difference is at most 510 per axis). ``(q, k)`` counts only where ``d0(q) > 0``,
    ``d0(q) + k > 0`` and ``0 <= x_r <= W - 1``. A pixel ``p`` with ``d0(p) > 0`` takes the
    ``k`` that minimises the mean of ``c(q, k)`` over the counted ``q`` of the
    ``block_size x block_size`` block centred on ``p`` (clipped at the image border), among
    the ``k`` with ``d0(p) + k > 0`` and at least one counted ``q``; ties go to the earlier
    offset of :func:`fine_offsets`. Each block thus moves its pixels' disparities by one
    common whole-pixel step, keeping their sub-pixel detail.

    Args:
        left, right: :func:`hybrid_features` of the two views (same size).
        d0: ``[H, W]`` coarse disparity (pixels, left view), 0 where there is none.
        delta: search half-width (whole pixels). block_size: odd block side (pixels).
        weights: ``(w_i, w_g, w_c)``, >= 0 with a positive sum.
    Returns:
        ``float32 [H, W]``: ``d0 + k`` where ``d0 > 0`` (``d0`` where no ``k`` counts), 0
        elsewhere.
    """
    h, w = d0.shape
    d0 = d0.astype(np.float64)
    w_i, w_g, w_c = weights
    w_sum = w_i + w_g + w_c
    has_d0 = d0 > 0
    rows = np.arange(h)[:, None]
    x_at_d0 = np.arange(w, dtype=np.float64)[None, :] - d0  # [H, W]: x - d0
    box = (block_size, block_size)
    best_cost = np.full((h, w), np.inf)
    best_k = np.zeros((h, w))
    for k in fine_offsets(delta):
        x_r = x_at_d0 - k
        counted = has_d0 & (d0 + k > 0) & (x_r >= 0) & (x_r <= w - 1)
        x_r = np.clip(x_r, 0, w - 1)
        x0 = np.floor(x_r).astype(np.intp)
        x1 = np.minimum(x0 + 1, w - 1)
        a = x_r - x0
        grey_r, gx_r, gy_r = (
            (1 - a) * img[rows, x0] + a * img[rows, x1]  # [H, W], linear along the row
            for img in (right.grey, right.grad_x, right.grad_y)
        )
        c_int = np.abs(left.grey - grey_r) / 255
        c_grad = (np.abs(left.grad_x - gx_r) + np.abs(left.grad_y - gy_r)) / 1020
        x_near = np.floor(x_r + 0.5).astype(np.intp)
        census_r = right.census[rows, x_near]  # [H, W, nbytes]
        c_cen = _POPCOUNT[left.census ^ census_r].sum(axis=-1, dtype=np.float64) / left.bits
        cost = (w_i * c_int + w_g * c_grad + w_c * c_cen) / w_sum
        cost = np.where(counted, cost, 0.0)
        # sums over each block, zeros beyond the border: the block is clipped to the image
        total = cv2.boxFilter(cost, -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT)
        count = cv2.boxFilter(
            counted.astype(np.float64), -1, box, normalize=False, borderType=cv2.BORDER_CONSTANT
        )
        allowed = has_d0 & (d0 + k > 0) & (count > 0.5)
        block_cost = np.where(allowed, total / np.maximum(count, 1.0), np.inf)
        better = block_cost < best_cost
        best_cost[better] = block_cost[better]
        best_k[better] = k
    return np.where(has_d0, d0 + best_k, 0.0).astype(np.float32)


def coarse_to_fine(
    left: np.ndarray, right: np.ndarray, cfg: BaselinesConfig, max_disp: int, *, matcher: str
) -> np.ndarray:
    """III.A.4: BM / SGBM on the RGB ``uint8 [H, W, 3]`` images gives ``d0``;
    :func:`refine_coarse_to_fine` refines it -> disparity ``float32 [H, W]`` (0 = none)."""
    opencv._check_pair(left, right)
    p = cfg.coarse_to_fine
    _check_coarse_to_fine(p)
    d0 = _match(matcher, left, right, cfg, max_disp)
    block = p.block_size or (_bm_block(cfg) if matcher == "bm" else cfg.sgbm.block_size | 1)
    kw = {"census_window": p.census_window, "sobel_ksize": p.sobel_ksize}
    return refine_coarse_to_fine(
        hybrid_features(left, **kw),
        hybrid_features(right, **kw),
        d0,
        delta=p.delta,
        block_size=block,
        weights=(p.weight_intensity, p.weight_gradient, p.weight_census),
    )


_VARIANT_FUNCTIONS = {
    "canny_overlay": canny_overlay,
    "sobel": sobel,
    "canny": canny,
    "coarse_to_fine": coarse_to_fine,
}
for _variant, _function in _VARIANT_FUNCTIONS.items():
    for _matcher in MATCHERS:
        CLASSICAL_METHODS.register(f"{_matcher}_{_variant}")(
            functools.partial(_function, matcher=_matcher)
        )
