"""``semstereo predict --kitti-submission``: a KITTI test split as the benchmark server expects it.

What the servers read (the devkits' readmes and evaluation code):

* KITTI 2015 stereo: a zip whose folder ``disp_0/`` holds ``000000_10.png`` ..
  ``000199_10.png`` (``disp_1/`` and ``flow/`` are for the scene-flow and flow benchmarks);
* KITTI 2012 stereo: ``000000_10.png`` .. ``000194_10.png`` in the zip's root folder (its
  server reads ``<upload>/<id>.png``; there is no ``disp_0`` level).

Every PNG is single-channel 16-bit, exactly the size of its left test image (KITTI's images
are 375x1242, 376x1241, 370x1226, ...: the network's padding is cropped off), value
``round(d x 256)`` with 0 reserved for "no value": a network predicts every pixel, so a
disparity that rounds to 0 is stored as 1 (1/256 px) and negative values (possible after a
residual refinement) as that too. The devkit decodes ``d = value / 256``, valid where
``value > 0``.

On disk: ``<out>/disp_0/<id>.png`` for either benchmark, and ``<out>/<dataset>_submission.zip``
laid out as above. The command refuses, before running anything, a checkpoint whose
``model.max_disp`` is below :data:`DISPARITY_RANGE` (the range PSMNet, GwcNet and SGNet are
trained with for KITTI: a smaller one cannot reach the near cars), and any test pair whose left
and right images differ in size.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from semstereo.data.io import write_kitti_disparity
from semstereo.engine.predict import Predictor, run_pairs
from semstereo.errors import CommandError, DataError
from semstereo.osutil import atomic_write
from semstereo.registry import DATASETS

DISPARITY_RANGE = 192  # px at full resolution: the max_disp a KITTI submission needs


@dataclass(frozen=True)
class SubmissionLayout:
    """Where a benchmark's server looks for the disparity maps."""

    folder_in_zip: str  # "" = the zip's root
    num_test_images: int


LAYOUTS = {
    "kitti2015": SubmissionLayout(folder_in_zip="disp_0", num_test_images=200),
    "kitti2012": SubmissionLayout(folder_in_zip="", num_test_images=195),
}


@dataclass
class SubmissionResult:
    """What was written: the PNG folder, the zip and the names inside it."""

    dataset: str
    folder: Path
    zip_path: Path
    names: list[str] = field(default_factory=list)  # entries of the zip, sorted
    sizes: dict[str, tuple[int, int]] = field(default_factory=dict)  # sample id -> (H, W)

    @property
    def complete(self) -> bool:
        """Whether the zip has as many maps as the benchmark's test split."""
        return len(self.names) == LAYOUTS[self.dataset].num_test_images


def image_size(path: Path) -> tuple[int, int]:
    """``(H, W)`` from the file's header (nothing decoded)."""
    try:
        with Image.open(path) as img:
            w, h = img.size
    except (OSError, ValueError) as e:
        raise DataError(f"cannot read image {path}: {e}") from None
    return h, w


def encode_submission_disparity(disp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A dense prediction as ``(disp, valid)`` for :func:`write_kitti_disparity`: negative and
    non-finite values become 0 px, and every pixel is valid (stored as at least 1)."""
    disp = np.nan_to_num(np.asarray(disp, np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.maximum(disp, 0.0), np.ones(disp.shape, bool)


def kitti_submission(
    checkpoint: Path,
    dataset: str,
    data_root: Path,
    out_dir: Path,
    *,
    device: str = "auto",
    batch_size: int = 1,
    amp: bool = False,
    progress: bool | None = None,
) -> SubmissionResult:
    """Predict ``dataset``'s test split with the checkpoint and write the submission."""
    if dataset not in LAYOUTS:
        raise CommandError(
            f"--kitti-submission needs --dataset {' or '.join(LAYOUTS)}, got {dataset!r}"
        )
    predictor = Predictor(checkpoint, device, amp)
    max_disp = int(predictor.model.max_disp)
    if max_disp < DISPARITY_RANGE:
        raise CommandError(
            f"{checkpoint} was trained with model.max_disp={max_disp}, below the "
            f"{DISPARITY_RANGE} px a {dataset} submission needs (KITTI's near objects have "
            f"disparities up to about {DISPARITY_RANGE} px and more); fine-tune it with "
            f"model.max_disp={DISPARITY_RANGE} first"
        )
    items = DATASETS.get(dataset)(
        data_root, split="test", label_set=predictor.cfg.data.label_set
    ).items
    pairs, ids, sizes = [], [], {}
    for item in items:
        lp, rp = Path(item.files["left"]), Path(item.files["right"])
        size, r_size = image_size(lp), image_size(rp)
        if size != r_size:
            raise DataError(
                f"{rp} is {r_size[0]}x{r_size[1]} but its left image {lp} is "
                f"{size[0]}x{size[1]}: a rectified test pair has one size; the {dataset} "
                "test split here is not as distributed"
            )
        pairs.append((lp, rp))
        ids.append(item.sample_id)
        sizes[item.sample_id] = size
    # batches need one size: run the pairs grouped by size (each file is named by its id)
    order = sorted(range(len(pairs)), key=lambda i: (sizes[ids[i]], ids[i]))
    folder = out_dir / "disp_0"
    folder.mkdir(parents=True, exist_ok=True)

    def write(index: int, outputs: dict) -> None:
        sample_id = ids[order[index]]
        disp = outputs["disp"][0, 0].float().cpu().numpy()
        if disp.shape != sizes[sample_id]:
            raise RuntimeError(
                f"{sample_id}: the model returned {disp.shape}, not the image size "
                f"{sizes[sample_id]}"
            )
        write_kitti_disparity(folder / f"{sample_id}.png", *encode_submission_disparity(disp))

    zip_path = out_dir / f"{dataset}_submission.zip"
    zip_path.unlink(missing_ok=True)  # a zip of an earlier run must not outlive a failed one
    failures = run_pairs(
        predictor,
        [pairs[i] for i in order],
        write,
        batch_size=batch_size,
        progress=progress,
        desc=f"{dataset} test",
    )
    if failures:
        raise DataError(
            f"{len(failures)} test pairs could not be predicted, so no submission was "
            f"zipped: " + "; ".join(f.message for f in failures)
        )
    layout = LAYOUTS[dataset]
    names = sorted(f"{layout.folder_in_zip}/{i}.png".lstrip("/") for i in ids)

    def write_zip(stream) -> None:
        with zipfile.ZipFile(stream, "w", compression=zipfile.ZIP_STORED) as archive:
            for sample_id, name in zip(sorted(ids), names):
                archive.write(folder / f"{sample_id}.png", name)  # PNGs are compressed already

    atomic_write(zip_path, write_zip)
    return SubmissionResult(dataset, folder, zip_path, names, sizes)
