"""Ray casting of one view: colour, z-depth and class labels from the same hit per pixel.

One ray per pixel, through the pixel centre (no anti-aliasing across geometric edges), so
depth, labels and colour always describe the same surface point. Textures are band-limited
instead (see :mod:`~semstereo.data.synthetic.noise`), so they do not alias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from semstereo.data.synthetic import hard as H
from semstereo.data.synthetic import materials as M
from semstereo.data.synthetic.camera import Intrinsics, camera_pose
from semstereo.data.synthetic.hard import Hardness
from semstereo.data.synthetic.layout import CLASS, Scene
from semstereo.data.synthetic.materials import ALBEDO, Surface
from semstereo.data.synthetic.primitives import NEAR, intersect, surface_frames

F32 = np.float32
MAX_GROUND_DEPTH = 5000.0  # metres: the ground plane ends here (rays beyond see sky)
# a pixel's footprint grows by 1 / sqrt(cos(slant)) (a compromise between the footprint's
# long and short axes), at most by 1 / sqrt(0.1)
_MIN_COS = 0.1
# what the harder variant's ``reflective`` makes mirror the sky: vehicle paint, glass, cargo
_MIRRORS = (M.CAR_BODY, M.CAR_CABIN, M.VAN_BODY, M.TRUCK_CARGO)
_DEFAULT = Hardness()


@dataclass
class View:
    """One rendered camera: ``rgb`` uint8 [H, W, 3]; ``depth`` float32 [H, W] metres to the
    camera plane (z-depth), ``inf`` for sky; ``labels`` uint8 [H, W] indices into
    ``VKITTI2_CLASSES``."""

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray


def render_view(
    scene: Scene,
    frame: int,
    world_to_cam: np.ndarray,
    intr: Intrinsics,
    rig_centre: np.ndarray,
    rays: np.ndarray | None = None,
    cull: bool = True,
    hard: Hardness = _DEFAULT,
    sensor: tuple[np.ndarray | None, np.ndarray | None] = (None, None),
) -> View:
    """Render ``scene`` at ``frame`` through the camera ``world_to_cam`` (4x4, metres).

    ``rig_centre`` (world, metres) is the midpoint of the stereo pair; texture filtering is
    computed from it so that both cameras of the pair shade a surface point identically.
    ``rays`` [H, W, 3] (camera frame, z = 1) may pass ``intr.ray_directions()`` precomputed;
    rays that are not the pixel grid (e.g. through sub-pixel positions) need ``cull=False``,
    which tests every primitive in view against every ray instead of its screen rectangle.

    ``hard`` (:mod:`.hard`) sets the harder variant's surface knobs (``low_texture``,
    ``reflective``, ``repeated``); ``sensor`` is this view's ``(gain [H, W], noise [H, W, 3])``
    from :meth:`Hardness.sensor` (None: none). The defaults render the default generator.
    """
    h, w = intr.height, intr.width
    rays = intr.ray_directions() if rays is None else rays
    cam_to_world, centre = camera_pose(world_to_cam)
    dirs = (rays.reshape(-1, 3) @ cam_to_world.T).astype(F32)  # [H*W, 3], camera z = 1
    dx = np.ascontiguousarray(dirs[:, 0]).reshape(h, w)
    dy = np.ascontiguousarray(dirs[:, 1]).reshape(h, w)
    dz = np.ascontiguousarray(dirs[:, 2]).reshape(h, w)

    prims = scene.prims
    n = len(prims)
    ground_id, sky_id = n, -1
    zbuf = np.full((h, w), np.inf, F32)
    ids = np.full((h, w), sky_id, np.int32)
    with np.errstate(divide="ignore"):
        tg = np.where(dy > 1e-7, F32(-centre[1]) / dy, np.inf).astype(F32)
    ground = (tg > NEAR) & (tg < MAX_GROUND_DEPTH)
    zbuf[ground] = tg[ground]
    ids[ground] = ground_id

    rects, visible = prims.screen_rects(frame, world_to_cam, intr.f, intr.cx, intr.cy, h, w)
    centres = prims.centres_at(frame)
    rotated = ~np.all(prims.rot == np.eye(3), axis=(1, 2))
    if not cull:
        rects[:] = (0, w, 0, h)
    for i in np.flatnonzero(visible):
        x0, x1, y0, y1 = rects[i]
        rot = prims.rot[i]
        origin = rot.T @ (centre - centres[i])
        sx, sy, sz = dx[y0:y1, x0:x1], dy[y0:y1, x0:x1], dz[y0:y1, x0:x1]
        if rotated[i]:
            r = rot.astype(F32)  # local = rot^T @ world
            sx, sy, sz = (
                r[0, 0] * sx + r[1, 0] * sy + r[2, 0] * sz,
                r[0, 1] * sx + r[1, 1] * sy + r[2, 1] * sz,
                r[0, 2] * sx + r[1, 2] * sy + r[2, 2] * sz,
            )
        t = intersect(int(prims.kind[i]), prims.half[i], origin, sx, sy, sz)
        zb = zbuf[y0:y1, x0:x1]
        closer = t < zb
        zb[closer] = t[closer]
        ids[y0:y1, x0:x1][closer] = i

    flat_ids = ids.reshape(-1)
    flat_z = zbuf.reshape(-1)
    rgb = np.empty((h * w, 3), F32)
    labels = np.empty(h * w, np.uint8)
    hit = np.flatnonzero(flat_ids >= 0)
    points = centre.astype(F32) + flat_z[hit, None] * dirs[hit]  # [K, 3] world
    rel = points - rig_centre.astype(F32)
    dist = np.linalg.norm(rel, axis=1)
    ray_unit = rel / np.maximum(dist, 1e-6)[:, None]
    base_fp = dist / F32(intr.f)
    hit_ids = flat_ids[hit]

    # the ground plane
    g = np.flatnonzero(hit_ids == ground_id)
    if g.size:
        pix = hit[g]
        gx, gz = points[g, 0], points[g, 2]
        cos = np.maximum(np.abs(ray_unit[g, 1]), _MIN_COS)
        fp = base_fp[g] / np.sqrt(cos)
        up = np.broadcast_to(np.array([0.0, -1.0, 0.0], F32), (g.size, 3))
        light = scene.lighting.shade(np.ascontiguousarray(up))
        albedo = scene.ground.albedo(gx, gz, fp, frame)
        if hard.low_texture:
            flat = scene.ground.flat_albedo(gx, gz, frame)
            albedo = H.flatten(albedo, flat, hard.low_texture)
        rgb[pix] = albedo * light[:, None]
        labels[pix] = np.where(
            scene.ground.is_road(gx, gz), CLASS["Road"], CLASS["Terrain"]
        ).astype(np.uint8)

    # primitives, one batch per material
    p = np.flatnonzero(hit_ids != ground_id)
    if p.size:
        pid = hit_ids[p]
        local, n_local, n_world = surface_frames(prims, pid, points[p], frame)
        cos = np.maximum(np.abs(np.sum(n_world * ray_unit[p], axis=1)), _MIN_COS)
        fp = (base_fp[p] / np.sqrt(cos)).astype(F32)
        light = scene.lighting.shade(n_world)
        mats = prims.material[pid]
        order = np.argsort(mats, kind="stable")
        bounds = np.flatnonzero(np.diff(mats[order])) + 1
        for sel in np.split(order, bounds):
            surf = Surface(
                world=points[p[sel]],
                local=local[sel],
                normal_local=n_local[sel],
                normal_world=n_world[sel],
                fp=fp[sel],
                prim=pid[sel],
                table=prims,
                repeated=hard.repeated,
            )
            mat = int(mats[sel[0]])
            albedo = ALBEDO[mat](surf)
            if hard.low_texture:
                albedo = H.flatten(albedo, prims.colour[pid[sel]], hard.low_texture)
            colour = albedo * light[sel, None]
            if hard.reflective and mat in _MIRRORS:
                colour = _mirror(colour, scene, dirs[hit[p[sel]]], n_world[sel], intr.f, hard)
            rgb[hit[p[sel]]] = colour
        labels[hit[p]] = prims.label[pid].astype(np.uint8)

    sky = np.flatnonzero(flat_ids < 0)
    if sky.size:
        rgb[sky] = scene.sky.colour(dirs[sky], intr.f)
        labels[sky] = CLASS["Sky"]

    gain, noise = sensor
    if gain is None and noise is None:
        out = np.clip(rgb * F32(scene.exposure * 255.0) + F32(0.5), 0, 255).astype(np.uint8)
    else:
        linear = rgb.reshape(h, w, 3) * F32(scene.exposure * 255.0)
        if gain is not None:
            linear = linear * gain[:, :, None]
        if noise is not None:
            linear = linear + noise
        out = np.clip(linear + F32(0.5), 0, 255).astype(np.uint8)
    return View(rgb=out.reshape(h, w, 3), depth=zbuf, labels=labels.reshape(h, w))


def _mirror(
    colour: np.ndarray,
    scene: Scene,
    rays: np.ndarray,
    normals: np.ndarray,
    f: float,
    hard: Hardness,
) -> np.ndarray:
    """``colour [K, 3]`` blended with the sky seen in the mirror direction of this camera's
    ``rays [K, 3]`` (world, any length) about the unit ``normals [K, 3]`` (:mod:`.hard`)."""
    unit = (rays / np.linalg.norm(rays, axis=1, keepdims=True)).astype(F32)
    cos = np.abs(np.sum(unit * normals, axis=1))
    weight = H.fresnel(cos, hard.reflective)[:, None]
    sky = scene.sky.colour(H.reflect(unit, normals), f)
    return (colour + (sky - colour) * weight).astype(F32)
