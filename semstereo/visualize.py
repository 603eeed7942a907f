"""Pictures of disparity, error and semantics, as uint8 RGB arrays [H, W, 3].

Used by TensorBoard logging, ``semstereo predict`` and the per-class report galleries, so
every picture of a run looks the same wherever it appears.
"""

from __future__ import annotations

import cv2
import numpy as np

# KITTI 2015 devkit error colours: the error is normalised as min(err / 3 px, err / (5 % of
# the true disparity)), then binned at these upper limits (1.0 = exactly a D1 outlier).
_ERROR_BINS = np.array([0.0625, 0.125, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0, np.inf])
_ERROR_COLOURS = np.array(
    [
        [49, 54, 149],
        [69, 117, 180],
        [116, 173, 209],
        [171, 217, 233],
        [224, 243, 248],
        [254, 224, 144],
        [253, 174, 97],
        [244, 109, 67],
        [215, 48, 39],
        [165, 0, 38],
    ],
    dtype=np.uint8,
)


def disparity_to_color(
    disp: np.ndarray, max_disp: float | None = None, valid: np.ndarray | None = None
) -> np.ndarray:
    """Colour map of ``disp`` [H, W] (pixels): near = bright/yellow, far = dark (magma).

    ``max_disp`` fixes the scale (so predicted and true maps compare); default: the 99th
    percentile of the valid values. Invalid pixels are black.
    """
    disp = np.asarray(disp, dtype=np.float32)
    ok = np.isfinite(disp) & (disp > 0)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    if max_disp is None:
        max_disp = float(np.percentile(disp[ok], 99)) if ok.any() else 1.0
    scaled = np.clip(np.where(ok, disp, 0) / max(max_disp, 1e-6), 0, 1)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_MAGMA)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~ok] = 0
    return rgb


def error_to_color(
    pred: np.ndarray, gt: np.ndarray, valid: np.ndarray, dilate: int = 0
) -> np.ndarray:
    """KITTI-style error map: blue (small) to red (large); pixels without ground truth black.

    ``dilate`` > 0 grows each valid pixel into a square of that radius, which makes sparse
    LiDAR ground truth readable.
    """
    pred = np.asarray(pred, np.float32)
    gt = np.asarray(gt, np.float32)
    valid = np.asarray(valid, bool) & (gt > 0)
    err = np.abs(pred - gt)
    norm = np.minimum(err / 3.0, err / np.maximum(0.05 * np.abs(gt), 1e-6))
    idx = np.searchsorted(_ERROR_BINS, norm, side="left")
    rgb = _ERROR_COLOURS[np.clip(idx, 0, len(_ERROR_COLOURS) - 1)]
    rgb[~valid] = 0
    if dilate > 0:
        k = np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8)
        rgb = cv2.dilate(rgb, k)
    return rgb


def labels_to_color(labels: np.ndarray, palette: np.ndarray) -> np.ndarray:
    """Class indices [H, W] -> colours via a [256, 3] palette (LabelSet.palette())."""
    return palette[np.asarray(labels, dtype=np.uint8)]


def overlay(image: np.ndarray, colours: np.ndarray, alpha: float = 0.5) -> np.ndarray:
    """Blend a colour picture over an RGB image (both uint8 [H, W, 3])."""
    out = image.astype(np.float32) * (1 - alpha) + colours.astype(np.float32) * alpha
    return np.clip(out, 0, 255).astype(np.uint8)


def denormalize(image_chw, mean, std) -> np.ndarray:
    """A normalised [3, H, W] tensor/array back to uint8 RGB [H, W, 3]."""
    arr = np.asarray(image_chw.detach().cpu() if hasattr(image_chw, "detach") else image_chw)
    arr = arr.transpose(1, 2, 0) * np.asarray(std) + np.asarray(mean)
    return np.clip(arr * 255.0 + 0.5, 0, 255).astype(np.uint8)


def tile(images: list[np.ndarray], columns: int | None = None, gap: int = 2) -> np.ndarray:
    """Lay equally sized RGB images out in a grid (row by row)."""
    if not images:
        raise ValueError("tile needs at least one image")
    h, w = images[0].shape[:2]
    columns = columns or len(images)
    rows = -(-len(images) // columns)
    out = np.full((rows * (h + gap) - gap, columns * (w + gap) - gap, 3), 255, np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, columns)
        if img.shape[:2] != (h, w):
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = img
    return out


def depth_to_color(depth: np.ndarray, max_depth: float = 80.0) -> np.ndarray:
    """Colour map of depth [H, W] (metres) on a log scale: near = warm, far = cool (turbo).

    Pixels without depth (0, non-finite) are black; depths below 1 m share the nearest
    colour and depths beyond ``max_depth`` (> 1 m) the farthest.
    """
    if not max_depth > 1.0:
        raise ValueError(
            f"depth_to_color needs max_depth > 1 m (a log scale from 1 m), got {max_depth}"
        )
    depth = np.asarray(depth, np.float32)
    ok = np.isfinite(depth) & (depth > 0)
    logd = np.log(np.clip(np.where(ok, depth, 1.0), 1.0, max_depth)) / np.log(max_depth)
    bgr = cv2.applyColorMap(((1.0 - logd) * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~ok] = 0
    return rgb


def confidence_to_color(conf: np.ndarray) -> np.ndarray:
    """Colour map of a confidence [H, W] in [0, 1] (viridis): 0 = dark purple, 1 = yellow.

    The scale is fixed (values are clipped to [0, 1]), so maps of different images compare;
    non-finite values are black.
    """
    conf = np.asarray(conf, dtype=np.float32)
    if conf.ndim != 2:
        raise ValueError(f"confidence_to_color takes an [H, W] map, got shape {conf.shape}")
    ok = np.isfinite(conf)
    scaled = np.clip(np.where(ok, conf, 0.0), 0.0, 1.0)
    bgr = cv2.applyColorMap(np.rint(scaled * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    rgb[~ok] = 0
    return rgb


def error_legend(width: int, height: int = 22) -> np.ndarray:
    """The colours of :func:`error_to_color` as a white strip ``[height, width, 3]`` uint8:
    one box per bin, named by its upper limit in units of the D1 outlier threshold (3 px and
    5 % of the true disparity). Bins that do not fit in ``width`` are left out."""
    out = np.full((height, width, 3), 255, np.uint8)
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.35
    baseline_y = min(height - 4, 15)
    title = "error / D1 threshold (3 px and 5 %):"
    cv2.putText(out, title, (4, baseline_y), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
    x = 10 + cv2.getTextSize(title, font, scale, 1)[0][0]
    names = [f"<{_fraction(b)}" for b in _ERROR_BINS[:-1]] + [f">={_fraction(_ERROR_BINS[-2])}"]
    for colour, name in zip(_ERROR_COLOURS, names, strict=True):
        box = 18 + cv2.getTextSize(name, font, scale, 1)[0][0]
        if x + box > width:
            break
        out[baseline_y - 11 : baseline_y + 3, x : x + 14] = colour
        cv2.putText(out, name, (x + 16, baseline_y), font, scale, (0, 0, 0), 1, cv2.LINE_AA)
        x += box + 6
    return out


def _fraction(x: float) -> str:
    """0.0625 -> '1/16', 2.0 -> '2'."""
    return f"1/{round(1 / x)}" if x < 1 else f"{x:g}"
