"""Sky occlusion of the real scene by the virtual objects (beyond the paper).

A virtual object hides part of the sky (and of the lit real surfaces) from the real surface
around it — the contact shadow under a statue, darker ground beside it even when the sun is
hidden. The paper darkens the real scene only in the object's *sun* shadow; the
differential-rendering reference (:mod:`ibl_dr.differential`) shows the rest: up to 40 % of the
radiance near the object's base, several ΔE2000 (``docs/EVALUATE.md``).

:func:`object_sky_occlusion` gives, per camera pixel of a real surface, ``ao`` = the fraction of
the cosine-weighted hemisphere whose first hit is a virtual object (Mitsuba rays against the
real model and the objects together; a direction the real model blocks first is not the
object's). The renderer then removes that fraction of the ambient irradiance,
``E_amb → (1 − ao)·E_amb`` (the light the object itself reflects back is not added: its
radiance is lower than the sky's it hides except on its sunlit side). It depends on the scene
and the objects' poses only, so it is computed once per pose.
"""

from __future__ import annotations

import numpy as np

from ibl_dr import reference as R


def object_sky_occlusion(
    scene, *, rays: int = 128, radius: float = 2.0, seed: int = 0, camera_gbuffer=None
):
    """``ao`` ``(H, W)`` float32 in [0, 1] for the scene camera (0 on the objects, on sky and
    farther than ``radius`` × the objects' bounding-box diagonal from their centre);
    ``camera_gbuffer``: the real scene's camera G-buffer when the caller has it."""
    from ibl_dr import mitsuba_scene as MS
    from ibl_dr import offline as O
    from ibl_dr.scene import virtual_mesh

    w, h = scene.camera.resolution
    ao = np.zeros((h, w), np.float32)
    if not scene.virtual_objects:
        return ao
    g = camera_gbuffer or O.camera_gbuffer(scene)
    v = np.concatenate([virtual_mesh(o).vertices for o in scene.virtual_objects])
    lo, hi = v.min(axis=0), v.max(axis=0)
    centre, reach = (lo + hi) / 2, radius * float(np.linalg.norm(hi - lo))
    near = ~g.sky & (np.linalg.norm(np.nan_to_num(g.position) - centre, axis=-1) < reach)
    if not near.any():
        return ao
    p, n = g.position[near].astype(np.float64), g.normal[near].astype(np.float64)
    full = MS.build(scene, include_virtual=True)
    virtual = np.array([i.startswith(MS.VIRTUAL_PREFIX) for i in R.shape_ids(full)])
    ray, _ = R.cosine_rays(p, n, rays, seed)
    o, d = R.to_numpy(ray.o).astype(np.float64), R.to_numpy(ray.d).astype(np.float64)
    hits = R.cast_rays(full, o, d)
    blocked = hits.valid & virtual[np.maximum(hits.shape_index, 0)]
    ao[near] = blocked.reshape(len(p), rays).mean(axis=1)
    return ao
