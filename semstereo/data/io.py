"""Readers and writers for every file format of the supported datasets, as distributed.

Conventions of the returned arrays:

* images: ``uint8 [H, W, 3]`` **RGB** (OpenCV reads BGR; we convert);
* disparity: ``float32 [H, W]`` pixels with a ``bool [H, W]`` validity mask beside it;
  invalid pixels hold 0 (never NaN or inf);
* depth: ``float32 [H, W]`` metres, with a validity mask;
* labels: ``uint8 [H, W]`` class indices, 255 = ignore.

Every reader raises :class:`~semstereo.errors.DataError` naming the file when it is missing,
unreadable, truncated or of the wrong kind (a depth PNG read as 8 bits, say).
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

import cv2
import numpy as np

from semstereo.errors import DataError
from semstereo.osutil import atomic_write_bytes, atomic_write_text

PathLike = str | os.PathLike

# ------------------------------------------------------------------------------- images


def _imread(path: PathLike, flags: int) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"file not found: {path}")
    buf = np.fromfile(path, dtype=np.uint8)
    if buf.size == 0:
        raise DataError(f"empty file: {path}")
    img = cv2.imdecode(buf, flags)
    if img is None:
        raise DataError(f"cannot decode image (unreadable or truncated): {path}")
    return img


def read_image(path: PathLike) -> np.ndarray:
    """An 8-bit colour image as ``uint8 [H, W, 3]`` RGB (grey images are expanded)."""
    return read_image_with_channels(path)[0]


def read_image_with_channels(path: PathLike) -> tuple[np.ndarray, int]:
    """:func:`read_image`, and the channels the file holds (1 grey, 3 colour, 4 with alpha)."""
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    channels = 1 if img.ndim == 2 else int(img.shape[2])
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:  # some Middlebury/ETH3D tools write 16-bit PNGs
            img = (img // 257).astype(np.uint8)
        else:
            raise DataError(f"{path}: expected an 8-bit image, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise DataError(f"{path}: unsupported channel count {img.shape[2]}")
    return np.ascontiguousarray(img), channels


def write_image(path: PathLike, rgb: np.ndarray, jpeg_quality: int = 95) -> None:
    """Write ``uint8 [H, W, 3]`` RGB as PNG or JPEG (by extension)."""
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_image expects uint8 [H, W, 3], got {rgb.dtype} {rgb.shape}")
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    params: list[int] = []
    if str(path).lower().endswith((".jpg", ".jpeg")):
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    _imwrite(path, bgr, params)


def _imwrite(path: PathLike, img: np.ndarray, params: list[int] | None = None) -> None:
    path = Path(path)
    ok, buf = cv2.imencode(path.suffix, img, params or [])
    if not ok:
        raise DataError(f"cannot encode {path}")
    atomic_write_bytes(path, buf.tobytes())


def read_gray_u8(path: PathLike) -> np.ndarray:
    """A single-channel 8-bit PNG (masks, KITTI obj_map, label-id images) as ``uint8 [H, W]``."""
    img = _imread(path, cv2.IMREAD_UNCHANGED)
    if img.dtype != np.uint8:
        raise DataError(f"{path}: expected an 8-bit single-channel image, got {img.dtype}")
    if img.ndim == 3:
        b, g, r = img[..., 0], img[..., 1], img[..., 2]
        if not (np.array_equal(b, g) and np.array_equal(g, r)):
            raise DataError(f"{path}: expected a single-channel image, got a colour image")
        img = img[..., 0]
    return np.ascontiguousarray(img)


# --------------------------------------------------------------------------------- PFM


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file (``PF`` colour or ``Pf`` grey) as ``float32 [H, W]`` or ``[H, W, 3]``.

    The scale line's sign gives the byte order (negative: little endian); rows are stored
    bottom-to-top and returned top-to-bottom. Values are returned as stored (``inf`` marks
    "no ground truth" in Middlebury/ETH3D files).
    """
    path = Path(path)
    if not path.is_file():
        raise DataError(f"file not found: {path}")
    with open(path, "rb") as f:
        data = f.read()
    header_re = re.compile(rb"\A(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s")
    m = header_re.match(data)
    if m is None:
        raise DataError(f"{path}: not a PFM file (expected 'PF' or 'Pf', size and scale)")
    kind, width, height, scale = m.group(1), int(m.group(2)), int(m.group(3)), float(m.group(4))
    channels = 3 if kind == b"PF" else 1
    endian = "<" if scale < 0 else ">"
    count = width * height * channels
    payload = data[m.end() :]
    if len(payload) < count * 4:
        raise DataError(
            f"{path}: truncated PFM ({len(payload)} bytes of data, {count * 4} expected "
            f"for {width}x{height}x{channels})"
        )
    arr = np.frombuffer(payload[: count * 4], dtype=f"{endian}f4").astype(np.float32)
    shape = (height, width, channels) if channels == 3 else (height, width)
    return np.ascontiguousarray(np.flipud(arr.reshape(shape)))


def write_pfm(path: PathLike, array: np.ndarray, little_endian: bool = True) -> None:
    """Write ``float32 [H, W]`` (``Pf``) or ``[H, W, 3]`` (``PF``) as PFM."""
    array = np.asarray(array, dtype=np.float32)
    if array.ndim == 2:
        kind = b"Pf"
    elif array.ndim == 3 and array.shape[2] == 3:
        kind = b"PF"
    else:
        raise ValueError(f"write_pfm expects [H, W] or [H, W, 3], got {array.shape}")
    height, width = array.shape[:2]
    scale = -1.0 if little_endian else 1.0
    body = np.flipud(array).astype("<f4" if little_endian else ">f4").tobytes()
    atomic_write_bytes(path, kind + b"\n" + f"{width} {height}\n{scale}\n".encode() + body)


def pfm_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """A PFM disparity map as (disp, valid): non-finite or negative values are invalid."""
    disp = read_pfm(path)
    if disp.ndim == 3:
        disp = disp[..., 0]
    return sanitize_disparity(disp)


def sanitize_disparity(disp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mark non-finite and non-positive disparities invalid and zero them (never NaN)."""
    disp = np.asarray(disp, dtype=np.float32)
    valid = np.isfinite(disp) & (disp > 0)
    return np.where(valid, disp, 0.0).astype(np.float32), valid


# ------------------------------------------------------------------- KITTI disparity PNG


def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """KITTI 16-bit disparity PNG: disparity = value / 256, value 0 = no ground truth."""
    raw = _imread(path, cv2.IMREAD_ANYDEPTH)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(
            f"{path}: a KITTI disparity PNG is 16-bit single-channel, got {raw.dtype} "
            f"with shape {raw.shape}"
        )
    valid = raw > 0
    return (raw.astype(np.float32) / 256.0) * valid, valid


def write_kitti_disparity(
    path: PathLike, disp: np.ndarray, valid: np.ndarray | None = None
) -> None:
    """Write disparity as a KITTI 16-bit PNG.

    Valid pixels store ``max(round(d * 256), 1)`` (so a valid 0 px stays distinguishable from
    "no value"), clipped to 65535; invalid (or non-finite, negative) pixels store 0.
    """
    disp = np.asarray(disp, dtype=np.float64)
    ok = np.isfinite(disp) & (disp >= 0)
    if valid is not None:
        ok &= np.asarray(valid, dtype=bool)
    value = np.clip(np.maximum(np.round(np.where(ok, disp, 0) * 256.0), 1), 0, 65535)
    _imwrite(path, np.where(ok, value, 0).astype(np.uint16))


# ------------------------------------------------------------------------ Virtual KITTI 2

VKITTI2_DEPTH_INVALID = 65535  # sky and depths clipped at 655.35 m


def read_vkitti_depth(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Virtual KITTI 2 depth PNG -> (depth in metres, valid).

    uint16 centimetres to the camera plane; 65535 (sky / clipped) and 0 are invalid. Read with
    ``IMREAD_ANYDEPTH``: an 8-bit file here means a wrong or converted file, which is an error.
    """
    raw = _imread(path, cv2.IMREAD_ANYDEPTH)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataError(
            f"{path}: a Virtual KITTI 2 depth PNG is 16-bit single-channel (centimetres), "
            f"got {raw.dtype} with shape {raw.shape}"
        )
    valid = (raw != VKITTI2_DEPTH_INVALID) & (raw > 0)
    return np.where(valid, raw.astype(np.float32) / 100.0, 0.0).astype(np.float32), valid


def write_vkitti_depth(path: PathLike, depth_m: np.ndarray) -> None:
    """Write depth in metres as Virtual KITTI 2 uint16 centimetres (inf/too far -> 65535)."""
    depth_m = np.asarray(depth_m, dtype=np.float64)
    cm = np.round(depth_m * 100.0)
    far = ~np.isfinite(depth_m) | (cm >= VKITTI2_DEPTH_INVALID)
    cm = np.where(far, VKITTI2_DEPTH_INVALID, np.clip(cm, 1, VKITTI2_DEPTH_INVALID - 1))
    _imwrite(path, cm.astype(np.uint16))


def read_vkitti_colors(path: PathLike) -> list[tuple[str, tuple[int, int, int]]]:
    """``colors.txt``: header ``Category r g b``, then one ``Name r g b`` line per class."""
    lines = _read_text_lines(path)
    if not lines or lines[0].split()[:1] != ["Category"]:
        raise DataError(f"{path}: expected the header 'Category r g b'")
    out = []
    for n, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if len(parts) != 4:
            raise DataError(f"{path}:{n}: expected 'Name r g b', got {line!r}")
        try:
            rgb = tuple(int(v) for v in parts[1:])
        except ValueError:
            raise DataError(f"{path}:{n}: colour values must be integers: {line!r}") from None
        out.append((parts[0], rgb))
    return out


def write_vkitti_colors(path: PathLike, entries: list[tuple[str, tuple[int, int, int]]]) -> None:
    text = "Category r g b\n" + "".join(f"{n} {r} {g} {b}\n" for n, (r, g, b) in entries)
    atomic_write_text(path, text)


def decode_vkitti_classes(
    rgb: np.ndarray,
    colors: list[tuple[str, tuple[int, int, int]]],
    class_index: dict[str, int],
    path: PathLike = "<array>",
    warn: bool = True,
) -> tuple[np.ndarray, int]:
    """Map a class-colour image to indices by exact RGB match.

    ``colors`` is the scene's colors.txt; ``class_index`` maps category names to indices of the
    run's label set (names missing from it, ``Undefined`` among them, become 255). A colour
    that is in no row of colors.txt becomes 255; returns (labels uint8 [H, W], unknown pixels)
    and warns once per call when there are any.
    """
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise DataError(f"{path}: a class image must be RGB, got shape {rgb.shape}")
    key = (rgb[..., 0].astype(np.int32) << 16) | (rgb[..., 1].astype(np.int32) << 8) | rgb[..., 2]
    codes = np.array([(r << 16) | (g << 8) | b for _, (r, g, b) in colors], dtype=np.int32)
    values = np.array([class_index.get(name, 255) for name, _ in colors], dtype=np.uint8)
    order = np.argsort(codes)
    codes, values = codes[order], values[order]
    pos = np.clip(np.searchsorted(codes, key), 0, max(len(codes) - 1, 0))
    known = codes[pos] == key if len(codes) else np.zeros(key.shape, bool)
    labels = np.where(known, values[pos], 255).astype(np.uint8)
    unknown = int((~known).sum())
    if unknown and warn:
        warnings.warn(
            f"{path}: {unknown} pixels have colours not listed in colors.txt; set to ignore (255)",
            stacklevel=2,
        )
    return labels, unknown


def read_vkitti_classes(
    path: PathLike,
    colors: list[tuple[str, tuple[int, int, int]]],
    class_index: dict[str, int],
    warn: bool = True,
) -> tuple[np.ndarray, int]:
    """Read ``classgt_%05d.png`` as RGB (not BGR) and decode it by exact colour match."""
    return decode_vkitti_classes(read_image(path), colors, class_index, path, warn)


def encode_vkitti_classes(
    labels: np.ndarray, colors: list[tuple[str, tuple[int, int, int]]]
) -> np.ndarray:
    """Inverse of the decoder for writers: indices into ``colors`` -> ``uint8 [H, W, 3]`` RGB."""
    table = np.asarray([c for _, c in colors], dtype=np.uint8)
    if labels.max(initial=0) >= len(table):
        raise ValueError(f"label {labels.max()} has no colour (only {len(table)} entries)")
    return table[labels]


def read_vkitti_intrinsics(path: PathLike) -> dict[tuple[int, int], tuple[float, ...]]:
    """``intrinsic.txt`` -> {(frame, camera): (fx, fy, cx, cy)}.

    Header ``frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]``, then one line per frame and camera.
    """
    rows = _numeric_table(path, "frame", 6)
    return {(int(r[0]), int(r[1])): tuple(float(v) for v in r[2:6]) for r in rows}


def write_vkitti_intrinsics(
    path: PathLike, rows: list[tuple[int, int, float, float, float, float]]
):
    text = "frame cameraID K[0,0] K[1,1] K[0,2] K[1,2]\n" + "".join(
        f"{f} {c} {fx:.4f} {fy:.4f} {cx:.4f} {cy:.4f}\n" for f, c, fx, fy, cx, cy in rows
    )
    atomic_write_text(path, text)


EXTRINSIC_HEADER = "frame cameraID r1,1 r1,2 r1,3 t1 r2,1 r2,2 r2,3 t2 r3,1 r3,2 r3,3 t3 0 0 0 1"


def read_vkitti_extrinsics(path: PathLike) -> dict[tuple[int, int], np.ndarray]:
    """``extrinsic.txt`` -> {(frame, camera): 4x4 world-to-camera matrix (float64)}.

    One line per frame and camera (rows alternate Camera_0 / Camera_1): the frame, the camera
    id and the 16 values of the matrix, row by row.
    """
    rows = _numeric_table(path, "frame", 18)
    return {(int(r[0]), int(r[1])): np.asarray(r[2:18], np.float64).reshape(4, 4) for r in rows}


def write_vkitti_extrinsics(path: PathLike, rows: list[tuple[int, int, np.ndarray]]) -> None:
    lines = [EXTRINSIC_HEADER]
    for frame, cam, mat in rows:
        vals = " ".join(f"{v:.6f}" for v in np.asarray(mat, np.float64).reshape(16))
        lines.append(f"{frame} {cam} {vals}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def stereo_baseline(world_to_cam0: np.ndarray, world_to_cam1: np.ndarray) -> float:
    """Distance in metres between the two camera centres (C = -R^T t of each extrinsic)."""
    centres = []
    for m in (world_to_cam0, world_to_cam1):
        r, t = m[:3, :3], m[:3, 3]
        centres.append(-r.T @ t)
    return float(np.linalg.norm(centres[0] - centres[1]))


# ------------------------------------------------------------------- KITTI, Middlebury


def read_calib_txt(path: PathLike) -> dict[str, str]:
    """Middlebury / ETH3D ``calib.txt``: ``key=value`` lines (cam0, doffs, baseline, ...)."""
    out = {}
    for n, line in enumerate(_read_text_lines(path), start=1):
        if "=" not in line:
            raise DataError(f"{path}:{n}: expected key=value, got {line!r}")
        key, value = line.split("=", 1)
        out[key.strip()] = value.strip()
    return out


def parse_matrix(text: str) -> np.ndarray:
    """``[f 0 cx; 0 f cy; 0 0 1]`` (Middlebury calib.txt) -> 3x3 float64."""
    body = text.strip().lstrip("[").rstrip("]")
    rows = [r.split() for r in body.split(";")]
    return np.asarray(rows, dtype=np.float64)


# ------------------------------------------------------------------------------ helpers


def _read_text_lines(path: PathLike) -> list[str]:
    path = Path(path)
    if not path.is_file():
        raise DataError(f"file not found: {path}")
    with open(path, encoding="utf-8") as f:
        return [ln.strip() for ln in f if ln.strip()]


def _numeric_table(path: PathLike, header_start: str, columns: int) -> list[list[float]]:
    lines = _read_text_lines(path)
    if not lines or lines[0].split()[:1] != [header_start]:
        raise DataError(f"{path}: expected a header line starting with '{header_start}'")
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        parts = line.split()
        if len(parts) != columns:
            raise DataError(f"{path}:{n}: expected {columns} numbers, got {len(parts)}")
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            raise DataError(f"{path}:{n}: not a number in {line!r}") from None
    return rows
