"""The demo's picture, ``demo_preview.png``: the model and OpenCV SGBM on a few held-out frames.

One block of two rows per frame, four tiles a row, each tile the frame's size::

    left image      | true disparity   | model disparity   | SGBM disparity
    true semantics  | model semantics  | model error       | SGBM error

then a legend of the error colours. The disparities share one colour scale (``max_disp``:
near = bright, far = dark, no ground truth = black); the error maps are the KITTI devkit's
colouring of what the evaluator scores (:func:`semstereo.visualize.error_to_color`: the error
over the D1 outlier threshold, ``min(err / 3 px, err / 5 % of the truth)``, binned from dark
blue, below 1/16 of it, to dark red, 16 times it and more), so SGBM's map is of its disparity
with the holes filled as the KITTI devkit fills them, as scored. Each disparity tile names the
frame's EPE, each error tile its D1.

:func:`render_preview` lays out given frames (pure; tested on tiny arrays);
:func:`write_preview` writes the PNG. :mod:`semstereo.engine.demo` collects the frames.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from semstereo.metrics.disparity import error_counts, values_from_counts
from semstereo.osutil import atomic_write_bytes
from semstereo.visualize import disparity_to_color, error_legend, error_to_color, labels_to_color

COLUMNS = 4  # tiles per row; two rows per frame
GAP = 2  # white pixels between tiles
LEGEND_HEIGHT = 22  # pixels of the colour legend under the frames


@dataclass(frozen=True)
class PreviewFrame:
    """One held-out frame of the picture, every array at the frame's original size.

    ``left`` uint8 [H, W, 3] RGB; ``gt`` float32 [H, W] pixels and ``valid`` bool [H, W];
    ``model`` and ``sgbm`` float32 [H, W] pixels (SGBM's with its holes filled, as scored);
    ``sem_true`` and ``sem_pred`` [H, W] class indices (255 = no label), ``sem_true`` None
    for a dataset without labels.
    """

    sample_id: str
    left: np.ndarray
    gt: np.ndarray
    valid: np.ndarray
    model: np.ndarray
    sgbm: np.ndarray
    sem_pred: np.ndarray
    sem_true: np.ndarray | None = None


def frame_scores(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """``(EPE px, D1 %)`` of one frame over its valid ground truth, by the evaluator's own
    counts (:mod:`semstereo.metrics.disparity`); NaN without ground truth."""
    gt_t = torch.from_numpy(np.ascontiguousarray(gt, np.float32))
    mask = torch.from_numpy(np.asarray(valid, bool)) & (gt_t > 0)
    err = (torch.from_numpy(np.ascontiguousarray(pred, np.float32)) - gt_t).abs()
    values = values_from_counts(error_counts(err, gt_t, mask))
    if values["epe"] is None:
        return float("nan"), float("nan")
    return float(values["epe"]), float(values["d1"])


def label(tile: np.ndarray, text: str) -> np.ndarray:
    """``tile`` with ``text`` in its top-left corner, white on a dark strip (a copy)."""
    out = tile.copy()
    font, scale, thickness = cv2.FONT_HERSHEY_SIMPLEX, 0.4, 1
    (w, h), base = cv2.getTextSize(text, font, scale, thickness)
    strip = out[: h + base + 4, : w + 6].astype(np.float32)
    out[: h + base + 4, : w + 6] = (strip * 0.35).astype(np.uint8)
    cv2.putText(out, text, (3, h + 2), font, scale, (255, 255, 255), thickness, cv2.LINE_AA)
    return out


def frame_tiles(frame: PreviewFrame, *, max_disp: float, palette: np.ndarray) -> list[np.ndarray]:
    """The eight tiles of one frame in reading order (the module docstring's layout)."""
    gt, valid = frame.gt, frame.valid
    model_epe, model_d1 = frame_scores(frame.model, gt, valid)
    sgbm_epe, sgbm_d1 = frame_scores(frame.sgbm, gt, valid)
    no_label = np.zeros_like(frame.left)
    sem_true = no_label if frame.sem_true is None else labels_to_color(frame.sem_true, palette)
    return [
        label(frame.left, frame.sample_id),
        label(disparity_to_color(gt, max_disp, valid), "true disparity"),
        label(disparity_to_color(frame.model, max_disp), f"model  EPE {model_epe:.2f} px"),
        label(disparity_to_color(frame.sgbm, max_disp), f"SGBM  EPE {sgbm_epe:.2f} px"),
        label(sem_true, "true semantics" if frame.sem_true is not None else "no labels"),
        label(labels_to_color(frame.sem_pred, palette), "model semantics"),
        label(error_to_color(frame.model, gt, valid), f"model error  D1 {model_d1:.1f} %"),
        label(error_to_color(frame.sgbm, gt, valid), f"SGBM error  D1 {sgbm_d1:.1f} %"),
    ]


def render_preview(
    frames: Sequence[PreviewFrame], *, max_disp: float, palette: np.ndarray
) -> np.ndarray:
    """The picture of ``n`` frames of one size H x W: uint8 RGB ``[2 n (H + GAP) +
    LEGEND_HEIGHT, COLUMNS (W + GAP) - GAP, 3]``, white between the tiles. ``palette``
    [256, 3] colours the classes (``LabelSet.palette()``); ``max_disp`` (pixels) is the top
    of the disparity colour scale."""
    if not frames:
        raise ValueError("render_preview needs at least one frame")
    h, w = frames[0].gt.shape
    for f in frames:
        if f.gt.shape != (h, w) or f.left.shape[:2] != (h, w):
            raise ValueError(
                f"every preview frame must be {h}x{w}; {f.sample_id} is "
                f"{f.left.shape[0]}x{f.left.shape[1]}"
            )
    tiles = [t for f in frames for t in frame_tiles(f, max_disp=max_disp, palette=palette)]
    rows = len(tiles) // COLUMNS
    out = np.full((rows * (h + GAP) + LEGEND_HEIGHT, COLUMNS * (w + GAP) - GAP, 3), 255, np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, COLUMNS)
        out[r * (h + GAP) : r * (h + GAP) + h, c * (w + GAP) : c * (w + GAP) + w] = t
    out[rows * (h + GAP) :] = error_legend(out.shape[1], LEGEND_HEIGHT)
    return out


def write_preview(
    path: str | Path, frames: Sequence[PreviewFrame], *, max_disp: float, palette: np.ndarray
) -> Path:
    """:func:`render_preview` of ``frames`` written as a PNG at ``path`` (atomically)."""
    rgb = render_preview(frames, max_disp=max_disp, palette=palette)
    ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_PNG_COMPRESSION, 9])  # fmt: skip
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 RGB array
        raise RuntimeError(f"OpenCV could not encode the preview for {path}")
    return atomic_write_bytes(path, png.tobytes())
