"""The harder variant of the synthetic streets: what semantics is said to fix, as knobs.

SGNet (section 1) motivates its modules by "low texture and illumination changes"; reflective
surfaces and repeated patterns are the other classic failures of matching. Each knob below
makes one of them harder, for every class alike where the effect is not tied to a material
by nature (reflections are, on vehicles; cladding is, on facades), and for the training and
validation frames alike. All default to 0, which leaves every written byte as it was.

* ``low_texture`` ``k`` in [0, 1]: every surface's albedo is pulled towards a flat colour,
  ``albedo = flat + (1 - k) * (albedo - flat)``: a primitive's base colour
  (``PrimTable.colour``), the road's asphalt, the terrain's mean of grass and dirt (contact
  shadows kept). Shading, silhouettes and the differences between objects stay; the texture
  inside each surface loses the fraction ``k`` of its contrast, so with ``noise`` much of it
  sinks below the sensor's noise. ``k = 1``: one colour per surface.
* ``reflective`` ``r`` in [0, 1]: vehicle bodies, cabins and cargo boxes (Car, Van, Truck)
  mirror the sky: ``colour = (1 - R) * diffuse + R * sky(reflected ray)`` with
  ``R = r * (0.2 + 0.8 * (1 - cos)**5)`` (a Schlick-style Fresnel term; ``cos`` between the
  ray and the normal). The ray is each camera's own, so the two views see different colours at
  the same surface point: the mirrored sky lies at infinity and slides over the car with the
  viewpoint, as on real paint and glass. Only the sky is mirrored (no other objects).
* ``illumination`` ``a`` in [0, 0.5]: each view gets its own exposure gain ``1 + a * u``
  (``u`` uniform in [-1, 1]) and a horizontal ramp of brightness ``1 + (a / 2) * v * x'``
  (``v`` uniform in [-1, 1], ``x'`` from -1 at the left edge to 1 at the right), drawn per
  frame and camera: unequal exposure, vignetting, light falling unevenly on the two lenses.
* ``noise`` ``sigma`` in [0, 20] grey levels: Gaussian sensor noise, independent per pixel,
  channel and view, added before the 8-bit rounding.
* ``repeated`` ``p`` in [0, 1]: about a fraction ``p`` of the building facades (chosen by a
  hash of each primitive's seed, so the layout's random draws do not change) get vertical
  cladding ribs every 0.3-0.6 m on their walls, a repetition whose period is a few pixels of
  disparity at street distances.

Transparent surfaces are not modelled: the ray caster stops at the first hit. The random
draws of ``illumination`` and ``noise`` come from their own generator per (seed, scene,
frame, camera), so the same parameters give the same bytes, and the knobs that are 0 change
nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np

from semstereo.config import HARD_SYNTH_RANGES as RANGES

F32 = np.float32

_SENSOR_STREAM = 0x5E11  # tells the sensor's generator apart from the layout's


@dataclass(frozen=True)
class Hardness:
    """The harder variant's settings (module docstring); all 0 = the default generator."""

    low_texture: float = 0.0
    reflective: float = 0.0
    illumination: float = 0.0
    noise: float = 0.0
    repeated: float = 0.0

    @classmethod
    def from_params(cls, params: Mapping[str, float] | None) -> Hardness:
        """From the manifest's ``hard`` block (missing keys are 0)."""
        return cls(**{k: float(v) for k, v in (params or {}).items()})

    def active(self) -> dict[str, float]:
        """The knobs that are not 0, as the manifest records them."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name)}

    def sensor(
        self, seed: int, scene_index: int, frame: int, camera: int, height: int, width: int
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """``(gain [H, W], noise [H, W, 3])`` of one view, float32, or None where the knob is
        0: the gain multiplies the linear colour, the noise (grey levels) is added after."""
        if not (self.illumination or self.noise):
            return None, None
        rng = np.random.default_rng([int(seed), int(scene_index), int(frame), int(camera),
                                     _SENSOR_STREAM])  # fmt: skip
        u, v = rng.uniform(-1.0, 1.0, 2)
        gain = noise = None
        if self.illumination:
            ramp = np.linspace(-1.0, 1.0, width) * (0.5 * self.illumination * v)  # [W]
            row = (1.0 + self.illumination * u) * (1.0 + ramp)
            gain = np.broadcast_to(row.astype(F32)[None, :], (height, width))
        if self.noise:
            noise = (rng.standard_normal((height, width, 3)) * self.noise).astype(F32)
        return gain, noise


def check(values: Mapping[str, object]) -> dict[str, float]:
    """Validated knobs -> the non-zero ones as floats; a ``(key, message)`` ValueError names a
    bad one (the writer turns it into a :class:`~semstereo.errors.ConfigError`)."""
    unknown = sorted(set(values) - set(RANGES))
    if unknown:
        raise ValueError(unknown[0], f"unknown key; valid: {', '.join(RANGES)}")
    out = {}
    for key, value in values.items():
        lo, hi = RANGES[key]
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
            raise ValueError(key, f"expected a number in [{lo:g}, {hi:g}], got {value!r}")
        if not lo <= float(value) <= hi:
            raise ValueError(key, f"expected a number in [{lo:g}, {hi:g}], got {value!r}")
        if float(value):
            out[key] = float(value)
    return out


def flatten(albedo: np.ndarray, flat: np.ndarray, low_texture: float) -> np.ndarray:
    """``flat + (1 - low_texture) * (albedo - flat)``: ``[K, 3]`` colours towards ``flat``."""
    return (flat + (albedo - flat) * F32(1.0 - low_texture)).astype(F32)


def fresnel(cos: np.ndarray, reflective: float) -> np.ndarray:
    """Mirror weight ``R [K]`` for ``cos`` [K] = |ray . normal| (module docstring)."""
    return (F32(reflective) * (F32(0.2) + F32(0.8) * (F32(1) - cos) ** 5)).astype(F32)


def reflect(rays: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Mirror directions ``[K, 3]`` of unit ``rays`` about unit ``normals`` (world)."""
    dot = np.sum(rays * normals, axis=1, keepdims=True)
    return (rays - F32(2) * dot * normals).astype(F32)
