"""The ``baselines:`` section of the config: OpenCV's matchers and the classical variants.

Part of the schema of :mod:`semstereo.config` (``Config.baselines``), kept in its own module
because the classical methods' parameters are many and read only by
:mod:`semstereo.classical`. The same strict rules apply: an unknown key or a wrong type is a
:class:`~semstereo.errors.ConfigError` naming the dotted key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


@dataclass
class SGBMConfig:
    """OpenCV StereoSGBM; P1/P2 of 0 mean 8*3*b^2 and 32*3*b^2 (OpenCV's advice)."""

    num_disparities: int = 0  # 0 = model.max_disp rounded up to 16
    block_size: int = 5
    p1: int = 0
    p2: int = 0
    disp12_max_diff: int = 1
    pre_filter_cap: int = 63
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range: int = 2
    mode: Literal["sgbm", "hh", "sgbm_3way"] = "sgbm_3way"


@dataclass
class BMConfig:
    num_disparities: int = 0
    block_size: int = 15
    pre_filter_cap: int = 31
    texture_threshold: int = 10
    uniqueness_ratio: int = 15
    speckle_window_size: int = 100
    speckle_range: int = 2


@dataclass
class CensusConfig:
    window: int = 5  # census window (odd)
    sgbm: SGBMConfig = field(default_factory=SGBMConfig)


# The improved classical variants of Roy and Dhillon's report "Current SOTA Stereo Depth
# Estimation Techniques", section III.A (semstereo/classical/variants.py). Each runs BM or
# SGBM with the settings of baselines.bm / baselines.sgbm; these sections hold only the
# variant's own parameters. The report prints none of these values (only the 5 x 5 census
# window): each default says what was chosen instead.


@dataclass
class CannyOverlayConfig:
    """Canny edges drawn black or white (by local brightness) onto the images (III.A.1)."""

    low_threshold: float = 50.0  # Canny hysteresis thresholds: the 1:3 ratio Canny advised
    high_threshold: float = 150.0
    aperture_size: int = 3  # Sobel aperture inside Canny: 3, 5 or 7 (OpenCV's default 3)
    brightness_window: int = 9  # odd box (px) whose mean grey is the "local brightness"
    brightness_threshold: int = 128  # mean grey >= this: black edge, else white


@dataclass
class CannyConfig:
    """BM/SGBM on the Canny edge map (0 or 255) instead of the image (III.A.2)."""

    low_threshold: float = 50.0
    high_threshold: float = 150.0
    aperture_size: int = 3


@dataclass
class SobelConfig:
    """BM/SGBM on the Sobel gradient magnitude instead of the image (III.A.2)."""

    ksize: int = 3  # Sobel aperture: 1, 3, 5 or 7 (OpenCV's default 3)
    gain: float = 1.0  # 8-bit value = gain * |gradient| / (Sobel gain on a unit step), clipped


@dataclass
class CoarseToFineConfig:
    """BM/SGBM's disparity d0 refined over d0 +- delta by a block-mean hybrid cost (III.A.4)."""

    delta: int = 2  # fine search half-width (whole pixels)
    block_size: int = 0  # odd block (px) the cost is averaged over; 0 = the matcher's
    census_window: int = 5  # III.A.3's fixed 5 x 5 census window
    sobel_ksize: int = 3  # Sobel aperture of the intensity-gradient term
    # weights of the three terms, each first scaled to [0, 1]; equal unless told otherwise
    weight_intensity: float = 1.0
    weight_gradient: float = 1.0
    weight_census: float = 1.0


@dataclass
class BaselinesConfig:
    sgbm: SGBMConfig = field(default_factory=SGBMConfig)
    bm: BMConfig = field(default_factory=BMConfig)
    census: CensusConfig = field(default_factory=CensusConfig)
    canny_overlay: CannyOverlayConfig = field(default_factory=CannyOverlayConfig)
    canny: CannyConfig = field(default_factory=CannyConfig)
    sobel: SobelConfig = field(default_factory=SobelConfig)
    coarse_to_fine: CoarseToFineConfig = field(default_factory=CoarseToFineConfig)
