"""``semstereo predict``: disparity, semantics and depth for image pairs, batched and streamed.

For each pair ``<stem>`` it writes into the output folder:

* ``<stem>_disp.png`` — KITTI 16-bit disparity (value = disparity x 256, 0 = none);
* ``<stem>_disp.npy`` — float32 [H, W] disparity in pixels (full precision);
* ``<stem>_disp_color.png`` — colour map of the disparity;
* ``<stem>_sem.png`` — palette PNG of the class indices (the palette is the label set's
  colours, so viewers show colours and ``PIL.Image.open(...)`` gives the indices back);
* when the model gives one (``disp_confidence``): ``<stem>_confidence.npy`` — float32
  [H, W] in [0, 1], the probability mass of the final regression's distribution within
  +-1 px of the predicted disparity (1 = all of it there, a sharp unimodal match; low in
  textureless, occluded or reflective regions) — and ``<stem>_confidence.png``, its colour
  map (viridis, fixed 0..1 scale);
* with ``--focal`` (pixels) and ``--baseline`` (metres): ``<stem>_depth.npy`` (metres,
  ``f * B / d``, 0 where the disparity is 0) and ``<stem>_depth_color.png``.

The architecture, the label set and the normalisation come from the checkpoint's stored
config. ``--left`` and ``--right`` are two image files or two folders whose images pair up by
file name.

How a folder of thousands of pairs runs (:func:`run_pairs`): a few reader threads decode the
next pairs while the model runs (at most ``2 x batch_size`` pairs read ahead), consecutive
pairs of one size form a batch of up to ``batch_size``, the batch runs on the device (the GPU
when there is one; bfloat16 autocast with ``amp`` on CUDA) and every image's files are written
as soon as its batch is done. Nothing is kept per image besides its name, so memory stays
bounded by the batch. A pair that cannot be a rectified stereo pair for the model (an
unreadable file, left and right of different sizes, a greyscale image beside a colour one) is
one failure naming the file; the other pairs are still processed.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from semstereo.data.io import read_image_with_channels, write_image, write_kitti_disparity
from semstereo.data.labels import get_label_set
from semstereo.engine import distributed as dist_utils
from semstereo.engine.run import model_from_checkpoint
from semstereo.errors import CommandError, DataError, SemstereoError
from semstereo.visualize import confidence_to_color, depth_to_color, disparity_to_color

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp")
READERS = 2  # image-decoding threads (decoding releases the GIL)


@dataclass
class PairFailure:
    """A pair that was not processed; ``message`` names the file and what is wrong."""

    left: Path
    right: Path
    message: str


@dataclass
class PredictResult:
    """The stems written and the pairs that failed, in input order."""

    written: list[str] = field(default_factory=list)
    failures: list[PairFailure] = field(default_factory=list)


def find_pairs(left: Path, right: Path) -> list[tuple[Path, Path]]:
    """Pairs of (left, right) image files: two files, or two folders matched by name."""
    if left.is_file() and right.is_file():
        return [(left, right)]
    if left.is_dir() and right.is_dir():
        lefts = {p.name: p for p in sorted(left.iterdir()) if p.suffix.lower() in IMAGE_SUFFIXES}
        rights = {p.name for p in right.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES}
        pairs = [(p, right / name) for name, p in lefts.items() if name in rights]
        if not pairs:
            raise CommandError(
                f"no image in {left} has a same-named partner in {right} "
                f"({len(lefts)} left images, {len(rights)} right images)"
            )
        return pairs
    raise CommandError(
        f"--left and --right must be two image files or two folders: {left} "
        f"({'missing' if not left.exists() else 'folder' if left.is_dir() else 'file'}), "
        f"{right} ({'missing' if not right.exists() else 'folder' if right.is_dir() else 'file'})"
    )


def load_pair(left: Path, right: Path) -> tuple[np.ndarray, np.ndarray]:
    """Both views as ``uint8 [H, W, 3]`` RGB; a :class:`DataError` naming the file when they
    cannot be one rectified pair (unreadable, different sizes, greyscale beside colour)."""
    l_img, l_channels = read_image_with_channels(left)
    r_img, r_channels = read_image_with_channels(right)
    if (l_channels == 1) != (r_channels == 1):
        grey, colour = (left, right) if l_channels == 1 else (right, left)
        raise DataError(
            f"{grey} is greyscale but its partner {colour} is colour: a stereo pair comes from "
            "one camera type"
        )
    if l_img.shape != r_img.shape:
        raise DataError(
            f"{right} is {r_img.shape[0]}x{r_img.shape[1]} but its left image {left} is "
            f"{l_img.shape[0]}x{l_img.shape[1]}: a rectified pair has one size"
        )
    return l_img, r_img


def write_palette_png(path: Path, labels: np.ndarray, palette: np.ndarray) -> None:
    """Class indices uint8 [H, W] as a palette ('P' mode) PNG."""
    img = Image.fromarray(labels.astype(np.uint8), mode="P")
    img.putpalette(palette.reshape(-1).tolist())
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path)


class Predictor:
    """A checkpoint's model on a device: ``uint8 [H, W, 3]`` RGB pairs in, the output dict out.

    Args:
        checkpoint: a semstereo checkpoint (its stored config rebuilds the model).
        device: ``auto`` (the GPU when there is one) | ``cpu`` | ``cuda`` | ``cuda:N``.
        amp: bfloat16 autocast (CUDA only; the outputs are then bfloat16).
    """

    def __init__(self, checkpoint: Path, device: str = "auto", amp: bool = False) -> None:
        try:
            self.device = dist_utils.select_device(device, dist_utils.DistInfo())
        except RuntimeError as e:
            raise CommandError(f"--device {device}: {e}") from None
        if amp and self.device.type != "cuda":
            raise CommandError(
                f"--amp needs a CUDA device (bfloat16 autocast); --device {device} is {self.device}"
            )
        self.amp = amp
        self.model, self.cfg, _ = model_from_checkpoint(checkpoint, self.device)
        self.mean = torch.tensor(self.cfg.data.mean, device=self.device).view(1, 3, 1, 1)
        self.std = torch.tensor(self.cfg.data.std, device=self.device).view(1, 3, 1, 1)

    def _views(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        batch = torch.from_numpy(np.stack(images))  # [B, H, W, 3] uint8
        if self.device.type == "cuda":
            batch = batch.pin_memory()
        batch = batch.to(self.device, non_blocking=True).permute(0, 3, 1, 2)
        # contiguous NCHW, as the data loaders give (a channels-last input changes the conv
        # kernels, so the numbers would differ slightly from evaluation's)
        batch = batch.contiguous().float() / 255.0
        return (batch - self.mean) / self.std  # [B, 3, H, W], as the datasets normalise

    @torch.no_grad()
    def __call__(self, lefts: Sequence[np.ndarray], rights: Sequence[np.ndarray]) -> dict:
        """``B`` pairs of one size -> the model's output dict for the batch ``[B, ...]``."""
        left, right = self._views(lefts), self._views(rights)
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            return self.model(left, right)


def select(outputs: dict, i: int) -> dict:
    """Image ``i`` of a batch's output dict, batch dimension kept (``[1, ...]``)."""
    out = {}
    for key, value in outputs.items():
        if isinstance(value, torch.Tensor):
            out[key] = value[i : i + 1]
        elif isinstance(value, dict):
            out[key] = select(value, i)
    return out


def read_ahead(
    pairs: Sequence[tuple[Path, Path]], depth: int
) -> Iterator[tuple[int, tuple[np.ndarray, np.ndarray] | DataError]]:
    """``(index, (left, right) or the DataError)`` in input order, decoded by :data:`READERS`
    threads at most ``depth`` pairs ahead of the consumer."""

    def load(lp: Path, rp: Path) -> tuple[np.ndarray, np.ndarray] | DataError:
        try:
            return load_pair(lp, rp)
        except DataError as e:
            return e

    with ThreadPoolExecutor(max_workers=READERS) as pool:
        queue: deque[Future] = deque()
        next_index = 0
        for i in range(len(pairs)):
            while next_index < len(pairs) and len(queue) < max(1, depth):
                queue.append(pool.submit(load, *pairs[next_index]))
                next_index += 1
            yield i, queue.popleft().result()


Writer = Callable[[int, dict], None]  # (index of the pair, its output dict [1, ...])


def run_pairs(
    predictor: Predictor,
    pairs: Sequence[tuple[Path, Path]],
    write: Writer,
    *,
    batch_size: int = 1,
    progress: bool | None = None,
    desc: str = "predict",
) -> list[PairFailure]:
    """Run every pair through ``predictor`` in batches and hand each image to ``write``.

    ``progress`` None shows the bar on a terminal only. Returns the failed pairs (unreadable
    or mismatched files, or a model error such as an image too small for the network).
    """
    if batch_size < 1:
        raise CommandError(f"--batch-size must be >= 1, got {batch_size}")
    failures: list[PairFailure] = []
    pending: list[tuple[int, np.ndarray, np.ndarray]] = []  # consecutive pairs of one size
    disable = None if progress is None else not progress  # None: tqdm's "terminals only"
    bar = tqdm(total=len(pairs), desc=desc, unit="pair", disable=disable)

    def flush() -> None:
        try:
            outputs = predictor([p[1] for p in pending], [p[2] for p in pending])
        except SemstereoError as e:
            for index, _, _ in pending:
                lp, rp = pairs[index]
                failures.append(PairFailure(lp, rp, f"{lp}: {e}"))
        else:
            for b, (index, _, _) in enumerate(pending):
                write(index, select(outputs, b))
        bar.update(len(pending))
        pending.clear()

    with bar:
        for index, loaded in read_ahead(pairs, 2 * batch_size):
            if isinstance(loaded, DataError):
                lp, rp = pairs[index]
                failures.append(PairFailure(lp, rp, str(loaded)))
                bar.update(1)
                continue
            if pending and (len(pending) == batch_size or loaded[0].shape != pending[0][1].shape):
                flush()
            pending.append((index, *loaded))
        if pending:
            flush()
    return failures


def write_prediction(
    out_dir: Path,
    stem: str,
    outputs: dict,
    *,
    max_disp: int,
    palette: np.ndarray,
    focal: float | None = None,
    baseline: float | None = None,
) -> None:
    """Every file of one pair (module docstring) from its output dict ``[1, ...]``."""
    disp = outputs["disp"][0, 0].float().cpu().numpy()
    write_kitti_disparity(out_dir / f"{stem}_disp.png", disp, disp > 0)
    np.save(out_dir / f"{stem}_disp.npy", disp.astype(np.float32))
    write_image(out_dir / f"{stem}_disp_color.png", disparity_to_color(disp, max_disp))
    if outputs.get("sem_logits") is not None:
        labels = outputs["sem_logits"][0].argmax(0).cpu().numpy().astype(np.uint8)
        write_palette_png(out_dir / f"{stem}_sem.png", labels, palette)
    if outputs.get("disp_confidence") is not None:
        conf = outputs["disp_confidence"][0, 0].float().cpu().numpy().astype(np.float32)
        np.save(out_dir / f"{stem}_confidence.npy", conf)
        write_image(out_dir / f"{stem}_confidence.png", confidence_to_color(conf))
    if focal is not None and baseline is not None:
        depth = np.where(disp > 0, focal * baseline / np.maximum(disp, 1e-6), 0.0)
        np.save(out_dir / f"{stem}_depth.npy", depth.astype(np.float32))
        write_image(out_dir / f"{stem}_depth_color.png", depth_to_color(depth))


def predict_pairs(
    checkpoint: Path,
    left: Path,
    right: Path,
    out_dir: Path,
    focal: float | None = None,
    baseline: float | None = None,
    device: str = "auto",
    batch_size: int = 1,
    amp: bool = False,
    progress: bool | None = None,
) -> PredictResult:
    """Run the checkpoint's model on every pair and write its files (module docstring)."""
    if (focal is None) != (baseline is None):
        raise CommandError("depth needs both --focal (pixels) and --baseline (metres)")
    pairs = find_pairs(left, right)
    predictor = Predictor(checkpoint, device, amp)
    palette = get_label_set(predictor.cfg.data.label_set).palette()
    out_dir.mkdir(parents=True, exist_ok=True)
    result = PredictResult()
    stems: dict[str, Path] = {}
    kept: list[tuple[Path, Path]] = []
    for lp, rp in pairs:
        if lp.stem in stems:  # a.png and a.jpg would write the same files
            result.failures.append(
                PairFailure(lp, rp, f"{lp}: its outputs would overwrite those of {stems[lp.stem]}")
            )
            continue
        stems[lp.stem] = lp
        kept.append((lp, rp))

    def write(index: int, outputs: dict) -> None:
        stem = kept[index][0].stem
        write_prediction(
            out_dir,
            stem,
            outputs,
            max_disp=predictor.model.max_disp,
            palette=palette,
            focal=focal,
            baseline=baseline,
        )
        result.written.append(stem)

    result.failures += run_pairs(predictor, kept, write, batch_size=batch_size, progress=progress)
    return result
