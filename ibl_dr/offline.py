"""Offline, per-scene maps (Jensen et al. 2006, sec. 4): G-buffers of the env map and the camera.

The env-map G-buffer is the real-scene model seen from the capture point through our equirect
mapping (one ray per texel, :func:`ibl_dr.conventions.pixel_directions`); the camera G-buffer is
the same per camera pixel (ray through the pixel centre). Both are ray cast by Mitsuba
(``scene.ray_intersect``) on the real surfaces only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr import mitsuba_scene as MS
from ibl_dr import reference as R
from ibl_dr.scene import Camera, Scene


@dataclass(frozen=True)
class GBuffer:
    """Per-pixel geometry, all ``(H, W, …)``: ``position`` m (NaN on sky), ``normal`` unit
    shading normal facing the viewer (0 on sky), ``distance`` m (inf on sky), ``surface_id``
    int32 index into ``surface_names`` (−1 on sky), ``sky`` bool."""

    position: np.ndarray
    normal: np.ndarray
    distance: np.ndarray
    surface_id: np.ndarray
    sky: np.ndarray
    surface_names: tuple[str, ...]

    @property
    def shape(self) -> tuple[int, int]:
        return self.sky.shape


def _gbuffer(mscene, scene: Scene, origins, directions, hw) -> GBuffer:
    hits = R.cast_rays(mscene, origins, directions)
    names = tuple(s.name for s in scene.surfaces)
    ids = R.shape_ids(mscene)
    remap = np.array([names.index(i) if i in names else -1 for i in ids] + [-1], dtype=np.int32)
    sid = remap[hits.shape_index]  # index −1 picks the trailing −1
    H, W = hw
    return GBuffer(
        position=hits.position.reshape(H, W, 3).astype(np.float32),
        normal=hits.normal.reshape(H, W, 3).astype(np.float32),
        distance=hits.distance.reshape(H, W).astype(np.float32),
        surface_id=sid.reshape(H, W),
        sky=~hits.valid.reshape(H, W),
        surface_names=names,
    )


def real_scene(scene: Scene):
    """Mitsuba scene of the real surfaces only (no emitter, no sensor) for ray casting."""
    return MS.build(scene)


def envmap_gbuffer(scene: Scene, *, height: int, width: int, mscene=None) -> GBuffer:
    """G-buffer of the ``(height, width)`` env map at the capture position."""
    mscene = mscene or real_scene(scene)
    o, d = R.equirect_rays(scene.capture.position_m, height, width)
    return _gbuffer(mscene, scene, o, d, (height, width))


def camera_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    """World-space origins and unit directions ``(H·W, 3)`` through the pixel centres (row 0 at
    the top of the image)."""
    w, h = camera.resolution
    j, i = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    x = (j - camera.cx) / camera.fx
    y = -(i - camera.cy) / camera.fy
    d_cam = np.stack([x, y, -np.ones_like(x)], axis=-1).reshape(-1, 3)
    m = camera.world_from_camera
    d = d_cam @ m[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(m[:3, 3], d.shape), d


def camera_gbuffer(scene: Scene, *, mscene=None) -> GBuffer:
    """G-buffer of the scene's camera (``(H, W)`` = its resolution)."""
    mscene = mscene or real_scene(scene)
    o, d = camera_rays(scene.camera)
    w, h = scene.camera.resolution
    return _gbuffer(mscene, scene, o, d, (h, w))
