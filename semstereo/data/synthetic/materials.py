"""Surface appearance: per-material albedo as a function of the 3D surface point, lighting, sky.

Every albedo function takes a :class:`Surface` (the pixels of one material in one view) and
returns float32 ``[K, 3]`` RGB in [0, 1]. Colours depend only on the surface point (world or
primitive-local coordinates, metres), its normal and the rig's footprint, never on the pixel
or on which camera looks, so the two views agree wherever they see the same point. Shading is
Lambertian (no specular or other view-dependent term) for the same reason.

Texture statistics differ by class on purpose: foliage and terrain are strongly textured,
facades carry window grids, car bodies, glass, sky and much of the road are nearly uniform.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from semstereo.data.synthetic.noise import (
    box_coverage,
    cell_index,
    disc_coverage,
    fbm,
    hash_cells,
    octave_weight,
    periodic_coverage,
)
from semstereo.data.synthetic.primitives import PrimTable

(
    FACADE,
    SIDEWALK,
    CAR_BODY,
    CAR_CABIN,
    WHEEL,
    VAN_BODY,
    TRUCK_CARGO,
    METAL,
    SIGN,
    TRAFFIC_LIGHT,
    GUARDRAIL,
    BARK,
    FOLIAGE,
    MISC,
) = range(14)

F32 = np.float32


@dataclass
class Surface:
    """The pixels of one material in one view (K of them).

    ``world``, ``local``: hit points in world / primitive coordinates (metres, y down);
    ``normal_local``, ``normal_world``: unit outward normals; ``fp``: footprint of a pixel on
    the surface (metres); ``prim``: primitive index per pixel into ``table``; ``repeated``:
    the harder variant's share of facades with cladding ribs (:mod:`.hard`; 0 = none).
    """

    world: np.ndarray
    local: np.ndarray
    normal_local: np.ndarray
    normal_world: np.ndarray
    fp: np.ndarray
    prim: np.ndarray
    table: PrimTable
    repeated: float = 0.0

    def colour(self) -> np.ndarray:
        return self.table.colour[self.prim]

    def params(self, i: int) -> np.ndarray:
        return self.table.params[self.prim, i]

    def half(self, axis: int) -> np.ndarray:
        return self.table.half[self.prim, axis].astype(F32)

    def height(self) -> np.ndarray:
        """Height above the primitive's bottom face (metres; local y points down)."""
        return self.half(1) - self.local[:, 1]

    def face_axis(self) -> np.ndarray:
        """0, 1, 2: the local axis the normal is along (box faces, cylinder caps = 1)."""
        return np.argmax(np.abs(self.normal_local), axis=1)

    def offset_world(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World coordinates shifted per primitive, so noise differs between objects."""
        seed = self.table.seed[self.prim].astype(np.float64)
        return tuple(
            self.world[:, i] + ((seed * k) % 1.0 * 512.0).astype(F32)
            for i, k in enumerate((0.6180339, 0.4142135, 0.7320508))
        )


def _mix(a: np.ndarray, b: np.ndarray | tuple, t: np.ndarray) -> np.ndarray:
    """Per-pixel blend ``a + (b - a) * t`` of [K, 3] colours by ``t`` [K]."""
    b = np.asarray(b, F32)
    return a + (b - a) * t[:, None]


def _glass(ht: np.ndarray, cells: tuple[np.ndarray, ...], seed: int) -> np.ndarray:
    """Dark glass: per-pane brightness, a vertical gradient standing in for reflected sky."""
    pane = hash_cells(seed, *cells)
    base = F32(0.07) + F32(0.22) * pane
    grad = F32(0.06) * np.sin(ht * F32(1.7)).astype(F32)
    g = (base + grad)[:, None] * np.array([0.85, 0.95, 1.1], F32)
    return g.astype(F32)


# ------------------------------------------------------------------------ buildings


def _cladding(wall: np.ndarray, s: Surface, along: np.ndarray) -> np.ndarray:
    """Vertical ribs every 0.3-0.6 m on the walls of about a fraction ``s.repeated`` of the
    facades, picked by a hash of the primitive's seed (the harder variant, :mod:`.hard`)."""
    seed = s.table.seed[s.prim].astype(np.int32)
    picked = hash_cells(131, seed) < F32(s.repeated)
    period = F32(0.3) + F32(0.3) * hash_cells(137, seed)
    rib = periodic_coverage(along, period, F32(0), period * F32(0.5), s.fp)
    return wall * (F32(1) - F32(0.4) * rib * picked)[:, None]


def facade(s: Surface) -> np.ndarray:
    spacing, floor_h, win_w, win_h = (s.params(i) for i in range(4))
    axis = s.face_axis()
    hx, hy, hz = s.half(0), s.half(1), s.half(2)
    along = np.where(axis == 0, s.local[:, 2] + hz, s.local[:, 0] + hx)
    length = np.where(axis == 0, F32(2) * hz, F32(2) * hx)
    ht = s.height()
    wx, wy, wz = s.offset_world()
    wall = s.colour() * (F32(1) + F32(0.10) * fbm((wx, wy, wz), s.fp, 0.6, 6, 11))[:, None]
    if s.repeated:
        wall = _cladding(wall, s, along)
    # a cornice line between floors
    band = periodic_coverage(ht, floor_h, F32(0), F32(0.18), s.fp)
    out = _mix(wall, wall * F32(0.78), band)
    n_win = np.maximum(np.floor((length - F32(1.0)) / spacing), 0)
    start = (length - n_win * spacing) * F32(0.5)
    u = along - start
    in_cols = (u >= 0) & (u <= n_win * spacing)
    top = F32(2) * hy - F32(0.8)
    upper = (ht >= floor_h) & (ht <= top) & in_cols & (axis != 1)
    lo_w, hi_w = (spacing - win_w) * F32(0.5), (spacing + win_w) * F32(0.5)
    lo_h, hi_h = F32(0.9), F32(0.9) + win_h
    frame_cov = periodic_coverage(u, spacing, lo_w - F32(0.1), hi_w + F32(0.1), s.fp)
    frame_cov *= periodic_coverage(ht, floor_h, lo_h - F32(0.12), hi_h + F32(0.1), s.fp)
    glass_cov = periodic_coverage(u, spacing, lo_w, hi_w, s.fp)
    glass_cov *= periodic_coverage(ht, floor_h, lo_h, hi_h, s.fp)
    frame_col = np.where((s.table.seed[s.prim] % 2 == 0)[:, None], F32(0.85), F32(0.2))
    out = np.where(upper[:, None], _mix(out, frame_col * np.ones(3, F32), frame_cov), out)
    cells = (cell_index(u, spacing), cell_index(ht, floor_h), s.prim.astype(np.int32))
    glass = _glass(ht, cells, 23)
    out = np.where(upper[:, None], out + (glass - out) * glass_cov[:, None], out)
    # shop windows and doors on the ground floor
    shop = (ht < floor_h) & in_cols & (axis != 1)
    shop_cov = periodic_coverage(u, F32(2) * spacing, F32(0.35), F32(2) * spacing - F32(0.35), s.fp)
    shop_cov *= box_coverage(ht, F32(0.45), floor_h - F32(0.55), s.fp)
    shop_glass = _glass(ht, (cell_index(u, F32(2) * spacing), s.prim.astype(np.int32)), 29)
    out = np.where(shop[:, None], out + (shop_glass - out) * shop_cov[:, None], out)
    roof = axis == 1
    out[roof] = wall[roof] * F32(0.7)
    return out


def sidewalk(s: Surface) -> np.ndarray:
    tile = s.params(0)
    top = s.normal_local[:, 1] < -0.5
    x, z = s.world[:, 0], s.world[:, 2]
    base = s.colour()
    cells = (cell_index(x, tile), cell_index(z, tile), s.prim.astype(np.int32))
    shade = F32(0.9) + F32(0.2) * hash_cells(41, *cells)
    joint = np.maximum(
        periodic_coverage(x, tile, F32(0), F32(0.02), s.fp),
        periodic_coverage(z, tile, F32(0), F32(0.02), s.fp),
    )
    grain = F32(1) + F32(0.08) * fbm((x, z), s.fp, 3.0, 5, 43)
    paving = base * (shade * grain)[:, None]
    paving = _mix(paving, paving * F32(0.55), joint)
    curb = (base * F32(1.15)) * (F32(1) + F32(0.06) * fbm((x, s.world[:, 1], z), s.fp, 4, 4, 47))[
        :, None
    ]
    return np.where(top[:, None], paving, curb)


# ---------------------------------------------------------------------- vehicles


def _lights(s: Surface, ht: np.ndarray, body_h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coverage [K] of the lamps and of the licence plate on a vehicle's front or back face."""
    x = s.local[:, 0]
    hx = s.half(0)
    ax = np.abs(x)
    lamp = box_coverage(ax, hx - F32(0.42), hx - F32(0.08), s.fp)
    lamp *= box_coverage(ht, body_h - F32(0.28), body_h - F32(0.1), s.fp)
    plate = box_coverage(x, F32(-0.26), F32(0.26), s.fp) * box_coverage(
        ht, F32(0.18), F32(0.3), s.fp
    )
    return lamp, plate


def _vehicle_ends(s: Surface, out: np.ndarray, ht: np.ndarray, body_h: np.ndarray) -> np.ndarray:
    front = s.normal_local[:, 2] > 0.5
    back = s.normal_local[:, 2] < -0.5
    lamp, plate = _lights(s, ht, body_h)
    head = np.array([0.95, 0.93, 0.82], F32)
    tail = np.array([0.75, 0.05, 0.04], F32)
    lamp_col = np.where(front[:, None], head, tail)
    ends = (front | back)[:, None]
    out = np.where(ends, out + (lamp_col - out) * lamp[:, None], out)
    return np.where(ends, _mix(out, (0.92, 0.92, 0.9), plate), out)


def car_body(s: Surface) -> np.ndarray:
    ht = s.height()
    body_h = F32(2) * s.half(1)
    wx, wy, wz = s.offset_world()
    paint = s.colour() * (F32(1) + F32(0.025) * fbm((wx, wy, wz), s.fp, 2.0, 3, 51))[:, None]
    sill = box_coverage(ht, F32(-1), F32(0.14), s.fp)
    out = _mix(paint, (0.08, 0.08, 0.09), sill)
    side = np.abs(s.normal_local[:, 0]) > 0.5
    # door gaps on the sides
    gap = box_coverage(np.abs(s.local[:, 2] - s.half(2) * F32(0.1)), F32(-1), F32(0.012), s.fp)
    out = np.where(side[:, None], _mix(out, out * F32(0.6), gap), out)
    return _vehicle_ends(s, out, ht, body_h)


def car_cabin(s: Surface) -> np.ndarray:
    ht = s.height()
    hx, hy, hz = s.half(0), s.half(1), s.half(2)
    cab_h = F32(2) * hy
    paint = s.colour()
    axis = s.face_axis()
    vert = box_coverage(ht, F32(0.04), cab_h - F32(0.07), s.fp)
    side_cov = box_coverage(s.local[:, 2], -hz + F32(0.12), hz - F32(0.12), s.fp)
    side_cov *= F32(1) - box_coverage(s.local[:, 2], F32(-0.07), F32(0.07), s.fp)
    end_cov = box_coverage(s.local[:, 0], -hx + F32(0.1), hx - F32(0.1), s.fp)
    cov = np.where(axis == 0, side_cov, np.where(axis == 2, end_cov, F32(0))) * vert
    glass = _glass(ht, (s.prim.astype(np.int32), axis.astype(np.int32)), 53) * F32(0.8)
    return paint + (glass - paint) * cov[:, None]


def wheel(s: Surface) -> np.ndarray:
    rho = np.sqrt(s.local[:, 0] ** 2 + s.local[:, 2] ** 2)
    cap = np.abs(s.normal_local[:, 1]) > 0.5
    hub = disc_coverage(rho, s.half(0) * F32(0.55), s.fp) * cap
    rubber = np.full((rho.shape[0], 3), 0.06, F32)
    return _mix(rubber, (0.55, 0.55, 0.57), hub)


def van_body(s: Surface) -> np.ndarray:
    ht = s.height()
    hx, hy, hz = s.half(0), s.half(1), s.half(2)
    body_h = F32(2) * hy
    wx, wy, wz = s.offset_world()
    paint = s.colour() * (F32(1) + F32(0.03) * fbm((wx, wy, wz), s.fp, 1.5, 3, 61))[:, None]
    out = _mix(paint, (0.08, 0.08, 0.09), box_coverage(ht, F32(-1), F32(0.16), s.fp))
    axis = s.face_axis()
    cab_len = s.params(0)  # metres of glazed cab at the front (+z)
    win_v = box_coverage(ht, body_h * F32(0.52), body_h - F32(0.12), s.fp)
    side = (axis == 0).astype(F32) * box_coverage(s.local[:, 2], hz - cab_len, hz - F32(0.2), s.fp)
    front = (s.normal_local[:, 2] > 0.5) * box_coverage(
        s.local[:, 0], -hx + F32(0.12), hx - F32(0.12), s.fp
    )
    cov = (side + front) * win_v
    glass = _glass(ht, (s.prim.astype(np.int32), axis.astype(np.int32)), 67)
    out = out + (glass - out) * np.minimum(cov, 1)[:, None]
    stripe = box_coverage(ht, body_h * F32(0.36), body_h * F32(0.42), s.fp) * (axis == 0)
    out = _mix(out, out * F32(0.55), stripe * s.params(1))
    return _vehicle_ends(s, out, ht, F32(0.9) * np.ones_like(ht))


def truck_cargo(s: Surface) -> np.ndarray:
    ht = s.height()
    axis = s.face_axis()
    hz = s.half(2)
    along = np.where(axis == 0, s.local[:, 2], s.local[:, 0])
    rib = periodic_coverage(along, F32(0.4), F32(0), F32(0.05), s.fp)
    out = _mix(s.colour(), s.colour() * F32(0.75), rib)
    logo_col = np.stack([s.params(0), s.params(1), s.params(2)], axis=1)
    logo = box_coverage(s.local[:, 2], -hz * F32(0.6), hz * F32(0.5), s.fp)
    logo *= box_coverage(ht, F32(2) * s.half(1) * F32(0.35), F32(2) * s.half(1) * F32(0.75), s.fp)
    logo *= axis == 0
    return out + (logo_col - out) * logo[:, None]


# -------------------------------------------------------------- street furniture


def metal(s: Surface) -> np.ndarray:
    wx, wy, wz = s.offset_world()
    n = fbm((wx * F32(4), wy * F32(0.5), wz * F32(4)), s.fp * F32(4), 1.0, 4, 71)
    return s.colour() * (F32(1) + F32(0.08) * n)[:, None]


def sign(s: Surface) -> np.ndarray:
    """Sign plates; ``params[0]``: 0 round prohibition, 1 blue square, 2 diamond, 3 direction.

    The face towards oncoming traffic is local -y for round signs (a disc-shaped cylinder whose
    axis is world Z) and local -z for the others (thin boxes).
    """
    kind = s.params(0).astype(np.int32)
    out = np.broadcast_to(np.array([0.5, 0.5, 0.52], F32), s.world.shape).copy()
    lx, lz = s.local[:, 0], s.local[:, 2]
    # round: red ring, white field, dark bar
    m = (kind == 0) & (s.normal_local[:, 1] < -0.5)
    if m.any():
        r = s.half(0)[m]
        rho = np.sqrt(lx[m] ** 2 + lz[m] ** 2)
        fp = s.fp[m]
        white = disc_coverage(rho, r * F32(0.78), fp)
        col = _mix(np.tile(np.array([0.8, 0.06, 0.05], F32), (rho.shape[0], 1)), (0.95,) * 3, white)
        bar = box_coverage(lx[m], -r * F32(0.5), r * F32(0.5), fp)
        bar *= box_coverage(lz[m], -r * F32(0.12), r * F32(0.12), fp) * s.params(1)[m]
        out[m] = _mix(col, (0.1, 0.1, 0.1), bar)
    front = s.normal_local[:, 2] < -0.5
    ly = s.local[:, 1]
    m = ((kind == 1) | (kind == 2)) & front
    if m.any():
        hx, hy, fp = s.half(0)[m], s.half(1)[m], s.fp[m]
        inner = box_coverage(lx[m], -hx * F32(0.8), hx * F32(0.8), fp)
        inner *= box_coverage(ly[m], -hy * F32(0.8), hy * F32(0.8), fp)
        field = np.where(
            (kind[m] == 1)[:, None], np.array([0.1, 0.3, 0.75], F32), np.array([0.95, 0.78, 0.1])
        ).astype(F32)
        rim = np.full_like(field, 0.95)
        col = rim + (field - rim) * inner[:, None]
        mark = disc_coverage(np.sqrt(lx[m] ** 2 + ly[m] ** 2), hx * F32(0.3), fp) * (kind[m] == 1)
        out[m] = _mix(col, (0.95,) * 3, mark)
    m = (kind == 3) & front
    if m.any():
        hx, hy, fp = s.half(0)[m], s.half(1)[m], s.fp[m]
        text = periodic_coverage(ly[m] + hy, hy * F32(0.5), hy * F32(0.15), hy * F32(0.3), fp)
        text *= box_coverage(lx[m], -hx * F32(0.8), hx * F32(0.6), fp)
        base = np.tile(np.array([0.05, 0.4, 0.2], F32), (lx[m].shape[0], 1))
        out[m] = _mix(base, (0.95,) * 3, text)
    return out


def traffic_light(s: Surface) -> np.ndarray:
    out = np.broadcast_to(np.array([0.09, 0.09, 0.1], F32), s.world.shape).copy()
    front = s.normal_local[:, 2] < -0.5
    if not front.any():
        return out
    lit = s.params(0).astype(np.int32)[front]
    lx, ly = s.local[front, 0], s.local[front, 1]
    hy, fp = s.half(1)[front], s.fp[front]
    lamps = np.array([[0.95, 0.12, 0.08], [0.98, 0.72, 0.08], [0.15, 0.9, 0.35]], F32)
    col = out[front]
    for k in range(3):
        cy = -hy + hy * F32(2.0 * (k + 0.5) / 3.0)
        cov = disc_coverage(np.sqrt(lx**2 + (ly - cy) ** 2), hy * F32(0.22), fp)
        bright = np.where(lit == k, F32(1.0), F32(0.18))
        col = col + (lamps[k] * bright[:, None] - col) * cov[:, None]
    out[front] = col
    return out


def guardrail(s: Surface) -> np.ndarray:
    ht = s.height()
    w = octave_weight(10.0, s.fp)
    wave = F32(1) + F32(0.18) * w * np.cos(ht * F32(2 * np.pi / 0.1)).astype(F32)
    wx, wy, wz = s.offset_world()
    n = F32(1) + F32(0.06) * fbm((wx, wy, wz), s.fp, 1.0, 4, 81)
    return s.colour() * (wave * n)[:, None]


# ------------------------------------------------------------------------ plants


def bark(s: Surface) -> np.ndarray:
    wx, wy, wz = s.offset_world()
    n = fbm((wx * F32(6), wy * F32(0.7), wz * F32(6)), s.fp * F32(6), 1.0, 4, 91)
    return s.colour() * (F32(1) + F32(0.3) * n)[:, None]


def foliage(s: Surface) -> np.ndarray:
    wx, wy, wz = s.offset_world()
    clumps = fbm((wx, wy, wz), s.fp, 1.0, 4, 101, gain=0.85)
    leaves = fbm((wx, wy, wz), s.fp, 8.0, 2, 103)
    t = np.clip(F32(0.5) + F32(1.6) * clumps + F32(1.0) * leaves, 0, 1)
    dark = s.colour() * F32(0.35)
    light = np.minimum(s.colour() * F32(1.5) + np.array([0.06, 0.06, 0.0], F32), 1)
    return dark + (light - dark) * t[:, None]


def misc(s: Surface) -> np.ndarray:
    ht = s.height()
    wx, wy, wz = s.offset_world()
    n = F32(1) + F32(0.08) * fbm((wx, wy, wz), s.fp, 2.0, 4, 111)
    out = s.colour() * n[:, None]
    band = box_coverage(ht, F32(2) * s.half(1) - F32(0.12), F32(10), s.fp)
    return _mix(out, out * F32(0.5), band)


ALBEDO: dict[int, Callable[[Surface], np.ndarray]] = {
    FACADE: facade,
    SIDEWALK: sidewalk,
    CAR_BODY: car_body,
    CAR_CABIN: car_cabin,
    WHEEL: wheel,
    VAN_BODY: van_body,
    TRUCK_CARGO: truck_cargo,
    METAL: metal,
    SIGN: sign,
    TRAFFIC_LIGHT: traffic_light,
    GUARDRAIL: guardrail,
    BARK: bark,
    FOLIAGE: foliage,
    MISC: misc,
}


# ---------------------------------------------------------------- lighting, sky


@dataclass(frozen=True)
class Lighting:
    """A sun (direction towards it, world, unit) and a sky dome; Lambertian only."""

    sun: tuple[float, float, float]
    sun_strength: float
    ambient: float

    def shade(self, normal_world: np.ndarray) -> np.ndarray:
        """Irradiance factor [K] for unit world normals [K, 3] (world Y points down)."""
        sun = np.asarray(self.sun, F32)
        direct = np.maximum(normal_world @ sun, 0)
        up = np.clip(-normal_world[:, 1], -1, 1)
        sky = F32(0.78) + F32(0.22) * up
        return (F32(self.ambient) * sky + F32(self.sun_strength) * direct).astype(F32)


@dataclass(frozen=True)
class Sky:
    """Sky colour as a function of the ray direction only (it lies at infinity)."""

    horizon: tuple[float, float, float]
    zenith: tuple[float, float, float]
    cloudiness: float
    seed: int

    def colour(self, dirs: np.ndarray, f: float) -> np.ndarray:
        """RGB [K, 3] for world ray directions [K, 3] (any length); ``f`` in pixels."""
        d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        elev = np.clip(-d[:, 1], 0, 1)
        t = np.sqrt(elev)
        col = (
            np.asarray(self.horizon, F32)
            + (np.asarray(self.zenith, F32) - np.asarray(self.horizon, F32)) * t[:, None]
        )
        # clouds on a plane 1 km up, projected along the ray direction
        h = F32(1000.0)
        up = np.maximum(elev, F32(0.02))
        qx, qz = d[:, 0] * h / up, d[:, 2] * h / up
        fp = (h / up) / F32(f) / up
        c = fbm((qx, qz), fp.astype(F32), 1.0 / 600.0, 5, self.seed)
        cover = np.clip((c + F32(0.4) - F32(1.0 - self.cloudiness)) * F32(1.6), 0, 1)
        return _mix(col, (0.93, 0.94, 0.96), cover * np.clip(elev * F32(8), 0, 1))
