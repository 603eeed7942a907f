"""The ground plane (world Y = 0): road with lane markings, terrain beside it.

Regions are functions of the world point (X across the street, Z along it, metres): the road
spans ``road_left <= X <= road_right`` and, where a cross street exists, every X within its
Z band. Everything else on the plane is Terrain. Lane markings are part of the Road class (as
in Virtual KITTI 2). Cars darken the road under and right beside them (contact shadows that
depend on the point only, so both cameras agree).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from semstereo.data.synthetic.noise import box_coverage, fbm, periodic_coverage

F32 = np.float32


@dataclass
class GroundSpec:
    """Street cross-section and surface parameters of one scene (metres)."""

    lane_width: float
    lanes_left: int  # lanes with oncoming traffic, X < 0
    lanes_right: int  # lanes in the rig's direction, X > 0
    road_left: float  # X of the left road edge (negative)
    road_right: float  # X of the right road edge
    centre_line: int  # 0 solid, 1 dashed, 2 double solid
    dash: float
    gap: float
    mark_width: float
    cross_z: float | None  # centre of a cross street along Z, or None
    cross_half: float
    asphalt: tuple[float, float, float]
    asphalt_detail: float  # relative amplitude of fine asphalt noise (weak: 0.02-0.08)
    asphalt_patches: float
    grass: tuple[float, float, float]
    dirt: tuple[float, float, float]
    seed: int
    # contact-shadow casters: [M, 2] centre XZ at frame 0, [M, 2] velocity XZ per frame,
    # [M, 2] half extents (across, along), [M] yaw (radians)
    casters_xz: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    casters_vel: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    casters_half: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    casters_yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def is_road(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """bool: which ground points are Road (else Terrain)."""
        road = (x >= self.road_left) & (x <= self.road_right)
        if self.cross_z is not None:
            road |= np.abs(z - self.cross_z) <= self.cross_half
        return road

    def albedo(self, x: np.ndarray, z: np.ndarray, fp: np.ndarray, frame: int) -> np.ndarray:
        """RGB [K, 3] of ground points (``x``, ``z`` float32 [K], footprint ``fp`` m/px)."""
        road = self.is_road(x, z)
        out = np.empty((x.shape[0], 3), F32)
        r = np.flatnonzero(road)
        if r.size:
            out[r] = self._road(x[r], z[r], fp[r])
        t = np.flatnonzero(~road)
        if t.size:
            out[t] = self._terrain(x[t], z[t], fp[t])
        return out * self._shadow(x, z, frame)[:, None]

    def flat_albedo(self, x: np.ndarray, z: np.ndarray, frame: int) -> np.ndarray:
        """RGB [K, 3] of the ground without its texture: asphalt on the road, the mean of grass
        and dirt on the terrain, with the contact shadows (the harder variant's
        ``low_texture`` pulls :meth:`albedo` towards this)."""
        terrain = (np.asarray(self.grass, F32) + np.asarray(self.dirt, F32)) * F32(0.5)
        out = np.where(self.is_road(x, z)[:, None], np.asarray(self.asphalt, F32), terrain)
        return (out * self._shadow(x, z, frame)[:, None]).astype(F32)

    def _road(self, x: np.ndarray, z: np.ndarray, fp: np.ndarray) -> np.ndarray:
        s = self.seed
        base = np.asarray(self.asphalt, F32)
        patches = fbm((x, z), fp, 0.12, 3, s + 1)
        detail = fbm((x, z), fp, 3.0, 5, s + 2)
        shade = F32(1) + F32(self.asphalt_patches) * patches + F32(self.asphalt_detail) * detail
        # darker tyre tracks in every lane
        lw = F32(self.lane_width)
        in_lane = np.mod(x, lw)
        tracks = np.maximum(
            box_coverage(in_lane, lw * F32(0.18), lw * F32(0.36), fp),
            box_coverage(in_lane, lw * F32(0.64), lw * F32(0.82), fp),
        )
        lanes = (x > -lw * self.lanes_left) & (x < lw * self.lanes_right)
        shade = shade * (F32(1) - F32(0.07) * tracks * lanes)
        col = base[None, :] * shade[:, None]
        paint = self._markings(x, z, fp)
        return col + (np.array([0.86, 0.86, 0.84], F32) - col) * paint[:, None]

    def _markings(self, x: np.ndarray, z: np.ndarray, fp: np.ndarray) -> np.ndarray:
        """Coverage [K] of white paint: centre line, lane separators, edge lines, zebra."""
        w = F32(self.mark_width)
        lw = F32(self.lane_width)
        period = F32(self.dash + self.gap)
        dashed = periodic_coverage(z, period, F32(0), F32(self.dash), fp)

        def line(x0: float) -> np.ndarray:
            return box_coverage(x, F32(x0) - w / 2, F32(x0) + w / 2, fp)

        if self.centre_line == 0:
            cov = line(0.0)
        elif self.centre_line == 1:
            cov = line(0.0) * dashed
        else:
            cov = np.maximum(line(-1.5 * self.mark_width), line(1.5 * self.mark_width))
        for k in range(1, self.lanes_right):
            cov = np.maximum(cov, line(float(k * lw)) * dashed)
        for k in range(1, self.lanes_left):
            cov = np.maximum(cov, line(float(-k * lw)) * dashed)
        cov = np.maximum(cov, line(float(lw * self.lanes_right + w)))
        cov = np.maximum(cov, line(float(-lw * self.lanes_left - w)))
        if self.cross_z is not None:
            zc, hc = F32(self.cross_z), F32(self.cross_half)
            inside = np.abs(z - zc) <= hc + F32(0.5)
            cov = np.where(inside, F32(0), cov)
            # zebra crossing before the junction, a stop line at its edge
            zebra = periodic_coverage(x, F32(1.0), F32(0), F32(0.5), fp)
            zebra *= box_coverage(z, zc - hc - F32(4.5), zc - hc - F32(1.5), fp)
            zebra *= (x > self.road_left + 0.3) & (x < self.road_right - 0.3)
            stop = box_coverage(z, zc - hc - F32(5.3), zc - hc - F32(4.9), fp)
            stop *= (x > 0) & (x < lw * self.lanes_right)
            cov = np.maximum(cov, np.maximum(zebra, stop))
        return cov

    def _terrain(self, x: np.ndarray, z: np.ndarray, fp: np.ndarray) -> np.ndarray:
        s = self.seed
        mix = np.clip(F32(0.5) + F32(1.2) * fbm((x, z), fp, 0.08, 4, s + 5), 0, 1)
        grass, dirt = np.asarray(self.grass, F32), np.asarray(self.dirt, F32)
        col = grass[None, :] + (dirt - grass)[None, :] * mix[:, None]
        detail = F32(1) + F32(0.4) * fbm((x, z), fp, 2.0, 6, s + 6, gain=0.8)
        return col * detail[:, None]

    def _shadow(self, x: np.ndarray, z: np.ndarray, frame: int) -> np.ndarray:
        """Irradiance factor [K] of soft contact shadows under vehicles."""
        out = np.ones(x.shape[0], F32)
        margin = 0.6
        for i in range(self.casters_xz.shape[0]):
            cx, cz = self.casters_xz[i] + frame * self.casters_vel[i]
            ha, hl = self.casters_half[i]
            reach = max(ha, hl) + margin
            sel = np.flatnonzero((np.abs(x - cx) < reach) & (np.abs(z - cz) < reach))
            if sel.size == 0:
                continue
            c, s = np.cos(self.casters_yaw[i]), np.sin(self.casters_yaw[i])
            dx, dz = x[sel] - F32(cx), z[sel] - F32(cz)
            across = np.abs(c * dx - s * dz) - ha  # vehicle local x
            along = np.abs(s * dx + c * dz) - hl  # vehicle local z
            outside = np.sqrt(np.maximum(across, 0) ** 2 + np.maximum(along, 0) ** 2)
            dark = F32(0.55) * np.clip(F32(1) - outside / F32(margin), 0, 1)
            out[sel] = np.minimum(out[sel], F32(1) - dark)
        return out
