"""Deployable models: ONNX and TorchScript files, checked against PyTorch after writing.

The exported-model contract (the same for both formats):

* inputs ``left``, ``right``: ``[1, 3, H, W]`` RGB with values in 0..255, **not** normalised,
  float32 (or uint8: ``input_dtype="uint8"`` for ONNX; a TorchScript file takes either). The
  graph normalises them with the checkpoint's ``data.mean`` / ``data.std``, pads them at the
  top and the right to a multiple of the network's stride and crops every output back.
* outputs, in the order asked for, ``disp`` always first:

  ============== ========================================== ====================================
  name           dtype, shape                               what
  ============== ========================================== ====================================
  ``disp``       float32 [1, 1, H, W]                       disparity in pixels, left view
  ``sem``        int64 [1, H, W]                            class index (argmax of the logits)
  ``sem_logits`` float32 [1, K, H, W]                       semantic logits, left view
  any other      as in the model's output dict              e.g. ``confidence`` (SGNet's module,
  tensor key                                                [1, 1, D, ceil(H/4), ceil(W/4)])
  ============== ========================================== ====================================

* ``H x W`` is the size exported at, or any size of at least :func:`min_input_size` with
  ``dynamic=True`` (ONNX only: a TorchScript trace records the padding of one size).

How the capture is made correct, and why each step is there:

* The model runs in export mode (:mod:`semstereo.models.tracing`): traceable cost volumes (the
  eager kernels write through ``as_strided`` views in place, which no exporter accepts) and
  adaptive pooling written as matrix products (``F.adaptive_avg_pool2d`` is captured for one
  size: its dynamic-shape ONNX graph is wrong at any other size).
* ONNX goes through ``torch.export`` first, called here, so that a shape condition that does
  not hold at every size is an error instead of the exporter's silent fall-back to a graph
  specialised to the example size (the cause of a 22 px parity failure seen on the demo model).
  The model pads with integer ceilings and this wrapper with explicit pads, so that the
  padding branch of the model is provably not taken; ``right``'s sizes are tied to ``left``'s
  (two symbols per side made the exporter write ``floor(-1 / 4)`` as ONNX's truncating
  ``Div``, a 1/4-resolution map one row too tall). ``torch.export`` runs size-oblivious
  (sizes treated as >= 2), which proves the stride and contiguity conditions of the
  MobileNetV2 and attention reshapes; the minimum input size keeps every level >= 2.
* :func:`check_export` then runs the written file (ONNX Runtime on the CPU, or
  ``torch.jit.load``) on a synthetic stereo pair and compares it with the eager model; with
  ``dynamic`` also at a second size whose padding differs. The command fails above
  :data:`TOLERANCE_PX` and says at how many pixels. A trained network exports well within it
  (about 1e-5 px here); an untrained one can fail at a few isolated pixels: its batch-norm
  statistics do not match its activations, its costs are so peaked that the soft-argmin acts
  as an argmax, and float rounding flips a pixel whose two best disparities are tied (the
  same happens with a top-k regression whenever candidates k and k + 1 tie).
"""

from __future__ import annotations

import json
import os
import traceback
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.fx.experimental._config as fx_config
import torch.nn.functional as F
from torch import nn

from semstereo import __version__
from semstereo.config import Config
from semstereo.data.labels import get_label_set
from semstereo.engine.run import model_from_checkpoint
from semstereo.errors import CommandError
from semstereo.models.tracing import export_mode
from semstereo.osutil import atomic_write_text

FORMATS = ("onnx", "torchscript")
MIN_OPSET = 18  # the torch.export-based ONNX exporter writes no older opset
INPUT_DTYPES = {"float32": torch.float32, "uint8": torch.uint8}
TOLERANCE_PX = 0.01  # largest disparity difference (pixels) between the file and PyTorch


@dataclass
class ParityCheck:
    """One comparison of the exported file with the eager model on one input size."""

    size: tuple[int, int]
    max_diff: dict[str, float]  # output name -> largest absolute difference
    sem_mismatch: float | None = None  # fraction of pixels whose class differs (``sem``)
    disp_over: int = 0  # disparity pixels that differ by more than TOLERANCE_PX
    disp_pixels: int = 0

    @property
    def disp_diff(self) -> float:
        return self.max_diff["disp"]


@dataclass
class ExportResult:
    """What :func:`export_checkpoint` wrote and how the file compares with PyTorch."""

    path: Path
    format: str
    size: tuple[int, int]
    dynamic: bool
    opset: int | None
    outputs: list[str]
    input_dtype: str
    min_size: int
    checks: list[ParityCheck] = field(default_factory=list)

    @property
    def max_disp_diff(self) -> float:
        return max(c.disp_diff for c in self.checks)

    @property
    def passed(self) -> bool:
        return self.max_disp_diff <= TOLERANCE_PX


class DeployModel(nn.Module):
    """A network wrapped to the exported-model contract (module docstring).

    ``(left, right [1, 3, H, W] RGB 0..255, float or uint8) -> tuple of outputs``.

    Args:
        model: a semstereo network in eval mode (``stride``, ``num_classes`` attributes; output
            dict as :class:`semstereo.data.batch.ModelOutput`).
        mean, std: ``data.mean`` / ``data.std`` of its config (RGB, fractions of 255).
        outputs: names to return, ``disp`` first (``sem``, ``sem_logits`` or another key of
            the model's output dict).
        scales: for an extra output of the model's dict, its downsampling factor against the
            input (1 = full resolution, 4 = SGNet's 1/4 confidence); found by
            :func:`output_scales`.
    """

    def __init__(
        self,
        model: nn.Module,
        *,
        mean: Sequence[float],
        std: Sequence[float],
        outputs: Sequence[str] = ("disp",),
        scales: dict[str, int] | None = None,
    ) -> None:
        super().__init__()
        if not outputs or outputs[0] != "disp":
            raise CommandError(f"the exported outputs must start with disp, got {list(outputs)}")
        self.model = model
        self.stride = int(model.stride)
        self.outputs = list(outputs)
        self.scales = dict(scales or {})
        # not "mean" / "std": the ONNX exporter names op results so, and a clash is invalid
        self.register_buffer("rgb_mean", torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1))
        self.register_buffer("rgb_std", torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1))

    def normalise(self, image: torch.Tensor) -> torch.Tensor:
        """``[B, 3, H, W]`` 0..255 -> the model's input (as ``semstereo predict`` does it)."""
        return (image.to(torch.float32) / 255.0 - self.rgb_mean) / self.rgb_std

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> tuple[torch.Tensor, ...]:
        h, w = left.shape[-2:]
        if not torch.jit.is_tracing():
            # one size symbol per side: the exporter's shape arithmetic then stays exact
            torch._check(right.shape[-2] == h)
            torch._check(right.shape[-1] == w)
        s = self.stride
        hp, wp = (h + s - 1) // s * s, (w + s - 1) // s * s
        pad = (0, wp - w, hp - h, 0)  # top and right, as the models pad
        out = self.model(F.pad(self.normalise(left), pad), F.pad(self.normalise(right), pad))
        results = []
        for name in self.outputs:
            if name == "sem":
                value = out["sem_logits"].argmax(1)  # [1, hp, wp]
                results.append(_crop(value.unsqueeze(1), h, w, hp, wp, 1).squeeze(1))
            else:
                key = "sem_logits" if name == "sem_logits" else name
                scale = 1 if name in ("disp", "sem_logits") else self.scales.get(name, 1)
                results.append(_crop(out[key], h, w, hp, wp, scale))
        return tuple(results)


def _crop(x: torch.Tensor, h: int, w: int, hp: int, wp: int, scale: int) -> torch.Tensor:
    """Undo the top/right padding of an output at ``1/scale`` resolution (as the models crop:
    ``top // scale`` rows off the top, ``ceil(w / scale)`` columns kept). A negative pad: a
    slice would make the exporter prove ``w <= wp``, which it cannot."""
    keep_w = (w + scale - 1) // scale
    return F.pad(x, (0, keep_w - wp // scale, -((hp - h) // scale), 0))


def available_outputs(sample: dict) -> list[str]:
    """Output names a model offers, from one eager output dict: ``disp``, ``sem`` and
    ``sem_logits`` with a semantic branch, and every other tensor entry."""
    names = ["disp"]
    if isinstance(sample.get("sem_logits"), torch.Tensor):
        names += ["sem", "sem_logits"]
    names += [k for k, v in sample.items() if isinstance(v, torch.Tensor) and k not in names]
    return names


def output_scales(sample: dict, size: tuple[int, int]) -> dict[str, int]:
    """Downsampling factor of every tensor in an eager output dict run at a padded ``size``."""
    scales = {}
    for k, v in sample.items():
        if isinstance(v, torch.Tensor) and v.dim() >= 3:
            scales[k] = max(1, round(size[1] / v.shape[-1]))
    return scales


def min_input_size(model: nn.Module) -> int:
    """Smallest H and W a dynamic export accepts: more than one stride (every level of the
    network at least 2 pixels, what the size-oblivious capture assumes), and what the
    network's pooling needs (PSMNet's pyramid kernels)."""
    need = 0
    features = getattr(model, "features", None)
    if features is not None and hasattr(features, "min_input_size"):
        need = int(features.min_input_size() or 0)
    return max(int(model.stride) + 1, need)


def stereo_sample(size: tuple[int, int], seed: int = 0, shift: int = 3) -> tuple[np.ndarray, ...]:
    """A deterministic synthetic pair ``[1, 3, H, W]`` float32, whole values in 0..255: smooth
    texture plus fine noise, the right view the left shifted by ``shift`` pixels."""
    h, w = size
    g = torch.Generator().manual_seed(seed)
    coarse = torch.rand(1, 3, max(2, h // 8), max(2, w // 8) + shift, generator=g)
    texture = F.interpolate(coarse, (h, w + shift), mode="bilinear", align_corners=False)
    texture = 0.7 * texture + 0.3 * torch.rand(1, 3, h, w + shift, generator=g)
    image = (texture * 255).round().clamp(0, 255)
    left, right = image[..., shift:], image[..., :w]
    return left.contiguous().numpy(), right.contiguous().numpy()


def _second_size(size: tuple[int, int], stride: int) -> tuple[int, int]:
    """A size for the dynamic check whose padding differs from ``size``'s on both sides."""
    return (size[0] // stride + 1) * stride + 3, (size[1] // stride + 1) * stride + 5


def _where_it_failed(error: BaseException) -> str:
    """``semstereo/models/<file>.py:<line> (<function>)``: the deepest frame of the package's
    models in an exception chain, or ''."""
    found = ""
    seen = set()
    while error is not None and id(error) not in seen:
        seen.add(id(error))
        for frame in traceback.extract_tb(error.__traceback__):
            path = Path(frame.filename).as_posix()
            if "/semstereo/models/" in path:
                rel = path[path.rindex("/semstereo/") + 1 :]
                found = f"{rel}:{frame.lineno} ({frame.name})"
        error = error.__cause__ or error.__context__
    return found


def _first_line(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__


def _capture_failed(what: str, model: nn.Module, error: Exception) -> CommandError:
    where = _where_it_failed(error)
    return CommandError(
        f"{what} of {type(model.model).__name__} failed"
        + (f" in {where}" if where else "")
        + f": {type(error).__name__}: {_first_line(error)}"
    )


def export_onnx(
    deploy: DeployModel,
    path: Path,
    example: tuple[torch.Tensor, torch.Tensor],
    *,
    dynamic: bool,
    opset: int | None,
    metadata: dict[str, str],
) -> int:
    """Write ``deploy`` as one ONNX file (weights inside), through ``torch.export``; returns
    the opset written."""
    dynamic_shapes = None
    if dynamic:
        low = min_input_size(deploy.model)
        h, w = torch.export.Dim("height", min=low), torch.export.Dim("width", min=low)
        dynamic_shapes = ({2: h, 3: w}, {2: h, 3: w})
    try:
        with export_mode(), torch.no_grad(), fx_config.patch(backed_size_oblivious=True):
            program = torch.export.export(deploy, example, dynamic_shapes=dynamic_shapes)
    except Exception as e:
        raise _capture_failed("torch.export", deploy, e) from e
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            onnx_program = torch.onnx.export(
                program,
                example,
                None,
                input_names=["left", "right"],
                output_names=deploy.outputs,
                opset_version=opset,
                dynamo=True,
                verbose=False,
            )
    except ImportError as e:
        raise CommandError(
            f"ONNX export needs onnx and onnxscript ({e}); install them with "
            "pip install 'semstereo[deploy]'"
        ) from e
    except Exception as e:
        raise _capture_failed("ONNX conversion", deploy, e) from e
    onnx_program.model.metadata_props.update(metadata)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx_program.save(str(path), external_data=False)
    return int(onnx_program.model.opset_imports.get("", opset or 0))


def export_torchscript(
    deploy: DeployModel,
    path: Path,
    example: tuple[torch.Tensor, torch.Tensor],
    *,
    metadata: dict[str, str],
) -> None:
    """Write ``deploy`` as a TorchScript trace at the example's size."""
    try:
        with warnings.catch_warnings(), export_mode(), torch.no_grad():
            warnings.simplefilter("ignore")  # torch.jit's deprecation and tracer notices
            traced = torch.jit.trace(deploy, example, check_trace=False)
    except Exception as e:
        raise _capture_failed("torch.jit.trace", deploy, e) from e
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.jit.save(traced, str(path), _extra_files={"semstereo.json": json.dumps(metadata)})


def run_exported(path: Path, fmt: str, left: np.ndarray, right: np.ndarray) -> list[np.ndarray]:
    """The written file's outputs for one pair (ONNX Runtime on the CPU, or torch.jit.load)."""
    if fmt == "onnx":
        try:
            import onnxruntime
        except ImportError as e:
            raise CommandError(
                "checking an ONNX file needs onnxruntime; pip install 'semstereo[deploy]'"
            ) from e
        session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        dtype = np.uint8 if session.get_inputs()[0].type == "tensor(uint8)" else np.float32
        return session.run(None, {"left": left.astype(dtype), "right": right.astype(dtype)})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = torch.jit.load(str(path), map_location="cpu")
        with torch.no_grad():
            out = module(torch.from_numpy(left), torch.from_numpy(right))
    return [t.numpy() for t in out]


def check_export(
    path: Path, fmt: str, deploy: DeployModel, sizes: Sequence[tuple[int, int]]
) -> list[ParityCheck]:
    """Run the file and the eager model (the fast kernels, not export mode) on
    :func:`stereo_sample` pairs of each size and compare every output."""
    checks = []
    for i, size in enumerate(sizes):
        left, right = stereo_sample(size, seed=i)
        with torch.no_grad():
            expected = [t.numpy() for t in deploy(torch.from_numpy(left), torch.from_numpy(right))]
        got = run_exported(path, fmt, left, right)
        diffs: dict[str, float] = {}
        mismatch = None
        for name, a, b in zip(deploy.outputs, got, expected):
            if a.shape != b.shape:
                raise CommandError(
                    f"{path}: output {name} has shape {a.shape} at input size "
                    f"{size[0]}x{size[1]}, PyTorch gives {b.shape}"
                )
            if name == "sem":
                mismatch = float((a != b).mean())
                diffs[name] = float(np.abs(a.astype(np.int64) - b).max())
            else:
                diffs[name] = float(np.abs(a.astype(np.float64) - b).max())
        disp_diff = np.abs(got[0].astype(np.float64) - expected[0])
        checks.append(
            ParityCheck(
                size=size,
                max_diff=diffs,
                sem_mismatch=mismatch,
                disp_over=int((disp_diff > TOLERANCE_PX).sum()),
                disp_pixels=int(disp_diff.size),
            )
        )
    return checks


def export_metadata(cfg: Config, deploy: DeployModel, result: ExportResult) -> dict[str, str]:
    """What a deployment reads from the file: the contract, the label set and the source."""
    num_classes = int(getattr(deploy.model, "num_classes", 0))
    info = {
        "inputs": {"left": "[1, 3, H, W] RGB 0..255", "right": "[1, 3, H, W] RGB 0..255"},
        "input_dtype": result.input_dtype,
        "outputs": result.outputs,
        "size": list(result.size),
        "dynamic": result.dynamic,
        "min_size": result.min_size,
        "stride": deploy.stride,
        "max_disp": int(deploy.model.max_disp),
        "mean": list(cfg.data.mean),
        "std": list(cfg.data.std),
        "label_set": cfg.data.label_set if num_classes else None,
        "classes": list(get_label_set(cfg.data.label_set).classes) if num_classes else [],
        "semstereo_version": __version__,
    }
    return {"semstereo": json.dumps(info)}


def export_checkpoint(
    checkpoint: Path,
    out: Path,
    *,
    fmt: str,
    size: tuple[int, int],
    dynamic: bool = False,
    opset: int | None = None,
    outputs: Sequence[str] = ("disp",),
    input_dtype: str = "float32",
) -> ExportResult:
    """Export the checkpoint's model (rebuilt from its stored config) and check the file.

    Raises :class:`CommandError` for a request that cannot be met (unknown format or output,
    ``dynamic`` TorchScript, a size below :func:`min_input_size`, a capture failure naming the
    model file and line). A parity failure is not raised: ``result.passed`` says it.
    """
    if fmt not in FORMATS:
        raise CommandError(f"--format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    if input_dtype not in INPUT_DTYPES:
        raise CommandError(f"--input-dtype must be float32 or uint8, got {input_dtype!r}")
    if fmt == "torchscript" and dynamic:
        raise CommandError(
            "--dynamic needs --format onnx: a TorchScript trace records the padding of the size "
            "it was traced at; export one file per size, or use ONNX"
        )
    if opset is not None and (fmt != "onnx" or opset < MIN_OPSET):
        raise CommandError(
            f"--opset {opset}: "
            + (
                "only for --format onnx"
                if fmt != "onnx"
                else f"the ONNX exporter writes opset {MIN_OPSET} or newer"
            )
        )
    if fmt == "torchscript" and input_dtype != "float32":
        raise CommandError("--input-dtype is for ONNX; a TorchScript file takes float or uint8")
    model, cfg, _ = model_from_checkpoint(checkpoint, "cpu")
    return export_model(
        model,
        cfg,
        out,
        fmt=fmt,
        size=size,
        dynamic=dynamic,
        opset=opset,
        outputs=outputs,
        input_dtype=input_dtype,
    )


def export_model(
    model: nn.Module,
    cfg: Config,
    out: Path,
    *,
    fmt: str,
    size: tuple[int, int],
    dynamic: bool = False,
    opset: int | None = None,
    outputs: Sequence[str] = ("disp",),
    input_dtype: str = "float32",
) -> ExportResult:
    """:func:`export_checkpoint` for a model already built (``cfg`` gives the normalisation)."""
    model = model.cpu().eval()
    outputs = ["disp", *[o for o in dict.fromkeys(outputs) if o != "disp"]]  # disp first, once
    low = min_input_size(model)
    if min(size) < low:
        raise CommandError(
            f"--size {size[0]}x{size[1]} is too small for this model: H and W must be at "
            f"least {low} (more than its stride {model.stride} and what its pooling needs)"
        )
    s = int(model.stride)
    padded = ((size[0] + s - 1) // s * s, (size[1] + s - 1) // s * s)
    probe = DeployModel(model, mean=cfg.data.mean, std=cfg.data.std)
    with torch.no_grad():
        sample = model(
            *(probe.normalise(torch.zeros(1, 3, *padded)) for _ in range(2))
        )  # one eager run: which outputs exist and at what resolution
    offered = available_outputs(sample)
    unknown = [o for o in outputs if o not in offered]
    if unknown:
        raise CommandError(f"--outputs {','.join(unknown)}: this model offers {', '.join(offered)}")
    deploy = DeployModel(
        model,
        mean=cfg.data.mean,
        std=cfg.data.std,
        outputs=outputs,
        scales=output_scales(sample, padded),
    ).eval()
    left, right = stereo_sample(size)
    dtype = INPUT_DTYPES[input_dtype]
    example = (torch.from_numpy(left).to(dtype), torch.from_numpy(right).to(dtype))
    result = ExportResult(
        path=out,
        format=fmt,
        size=tuple(size),
        dynamic=dynamic,
        opset=opset,
        outputs=outputs,
        input_dtype=input_dtype,
        min_size=low,
    )
    metadata = export_metadata(cfg, deploy, result)
    # the file is written and checked under a temporary name and moved into place only when
    # the check has run, so an interrupted or failed export leaves no truncated model file;
    # the summary of an earlier export to the same path goes first (it would describe a
    # file that is no longer there)
    summary_path = out.with_name(out.name + ".json")
    summary_path.unlink(missing_ok=True)
    partial = out.with_name(f".{out.stem}.partial{out.suffix}")
    try:
        if fmt == "onnx":
            result.opset = export_onnx(
                deploy, partial, example, dynamic=dynamic, opset=opset, metadata=metadata
            )
        else:
            export_torchscript(deploy, partial, example, metadata=metadata)
        sizes = [tuple(size)] + ([_second_size(size, s)] if dynamic else [])
        result.checks = check_export(partial, fmt, deploy, sizes)
        os.replace(partial, out)
    finally:
        partial.unlink(missing_ok=True)
    atomic_write_text(summary_path, json.dumps(_summary(result), indent=2))
    return result


def _summary(result: ExportResult) -> dict:
    summary = asdict(result)
    summary["path"] = str(result.path)
    summary["max_disp_diff"] = result.max_disp_diff
    summary["tolerance_px"] = TOLERANCE_PX
    summary["passed"] = result.passed
    return summary
