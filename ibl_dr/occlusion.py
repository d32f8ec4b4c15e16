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

from dataclasses import dataclass

import numpy as np

from ibl_dr import reference as R


def object_sky_occlusion(
    scene, *, rays: int = 128, radius: float = 2.0, seed: int = 0, camera_gbuffer=None
):
    """``ao`` ``(H, W)`` float32 in [0, 1] for the scene camera (0 on the objects, on sky and
    farther than ``radius`` × the objects' bounding-box diagonal from their centre);
    ``camera_gbuffer``: the real scene's camera G-buffer when the caller has it."""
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
    full, virtual = _model_and_objects(scene)
    _, blocked = _cosine_hits_on_objects(full, virtual, p, n, rays, seed)
    ao[near] = blocked.reshape(len(p), rays).mean(axis=1)
    return ao


def _model_and_objects(scene):
    """The Mitsuba scene of the real model and the virtual objects, and which of its shapes
    are objects ``(n_shapes,)`` bool."""
    from ibl_dr import mitsuba_scene as MS

    full = MS.build(scene, include_virtual=True)
    return full, np.array([i.startswith(MS.VIRTUAL_PREFIX) for i in R.shape_ids(full)])


def _cosine_hits_on_objects(full, virtual, p, n, rays: int, seed: int):
    """``rays`` cosine rays about each unit normal ``n`` from ``p`` ``(N, 3)``: their hits and
    ``(N·rays,)`` whether the first hit is a virtual object."""
    ray, _ = R.cosine_rays(p, n, rays, seed)
    o, d = R.to_numpy(ray.o).astype(np.float64), R.to_numpy(ray.d).astype(np.float64)
    hits = R.cast_rays(full, o, d)
    return hits, hits.valid & virtual[np.maximum(hits.shape_index, 0)]


# --------------------------------------------------------------------------- the objects' own


@dataclass
class SelfOcclusion:
    """The virtual objects' occlusion of their own ambient light, per object (module
    docstring of :func:`object_self_occlusion`): ``V`` ``(n_vertices,)`` visibility; for each
    cosine ray that hit a virtual object, ``hit_vertex`` (its vertex), ``hit_position`` and
    ``hit_normal`` (unit, facing the ray's origin); ``rays`` per vertex; ``mscene`` the Mitsuba
    scene (model and objects) the rays were cast in."""

    V: list
    hit_vertex: list
    hit_position: list
    hit_normal: list
    rays: int
    mscene: object

    def sun_fill(self, l) -> list[np.ndarray]:
        """Per object ``G`` ``(n_vertices,)``: ``(1/M)·Σ max(n_hit·l, 0)·s_hit`` over the rays
        that hit an object, ``s_hit`` the sun's visibility at the hit (a shadow ray against the
        model and the objects). The sunlit part of an occluder sends ``ρ·Pd·G`` of irradiance
        to the vertex (cosine-weighted estimate of ``∫ L cos``, ``L = ρ/π·Pd·n·l·s``)."""
        l = np.asarray(l, np.float64) / np.linalg.norm(l)
        out = []
        for V, iv, p, n in zip(
            self.V, self.hit_vertex, self.hit_position, self.hit_normal, strict=True
        ):
            g = np.zeros(len(V))
            c = n @ l if len(iv) else np.zeros(0)
            lit = c > 0
            if lit.any():
                o = p[lit] + 1e-4 * n[lit]
                s = ~R.cast_rays(self.mscene, o, np.broadcast_to(l, o.shape)).valid
                np.add.at(g, iv[lit], c[lit] * s)
            out.append((g / self.rays).astype(np.float32))
        return out


def object_self_occlusion(scene, *, rays: int = 64, seed: int = 0) -> SelfOcclusion:
    """The objects' occlusion of their own ambient: per vertex, the fraction ``V`` of the
    cosine-weighted hemisphere (about its normal) whose first hit is *not* a virtual object —
    what the probes' ambient misses at a vertex, since the probes see the real scene alone —
    and the rays that did hit one (for :meth:`SelfOcclusion.sun_fill`). Mitsuba rays against
    the real model and the objects together, as :func:`object_sky_occlusion`. Depends on the
    objects' poses only."""
    from ibl_dr.scene import virtual_mesh

    full, virtual = _model_and_objects(scene) if scene.virtual_objects else (None, None)
    Vs, iv, ps, ns = [], [], [], []
    for k, obj in enumerate(scene.virtual_objects):
        m = virtual_mesh(obj)
        n = np.asarray(m.normals, np.float64)
        n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
        p = np.asarray(m.vertices, np.float64)
        hits, blocked = _cosine_hits_on_objects(full, virtual, p, n, rays, seed + k)
        Vs.append((1.0 - blocked.reshape(len(n), rays).mean(axis=1)).astype(np.float32))
        iv.append(np.flatnonzero(blocked) // rays)
        ps.append(hits.position[blocked])
        ns.append(hits.normal[blocked])
    return SelfOcclusion(Vs, iv, ps, ns, rays, full)


def object_self_visibility(scene, *, rays: int = 64, seed: int = 0) -> list[np.ndarray]:
    """Per virtual object, ``V`` ``(n_vertices,)`` float32 in [0, 1]
    (:func:`object_self_occlusion`)."""
    return object_self_occlusion(scene, rays=rays, seed=seed).V


def multi_bounce(V: np.ndarray, albedo) -> np.ndarray:
    """Visibility ``V`` ``(N,)`` → ``(N, 3)`` effective ambient factor with the light the
    occluding surface itself reflects (albedo ``ρ`` RGB): the fit of J. Jimenez, X. Wu,
    A. Pesce and A. Jarabo, "Practical real-time strategies for accurate indirect occlusion"
    (SIGGRAPH course 2016), ``max(V, ((a·V + b)·V + c)·V)`` with ``a = 2.0404ρ − 0.3324``,
    ``b = −4.7951ρ + 0.6417``, ``c = 2.7552ρ + 0.6903``; 1 at ``V = 1``, ≥ ``V``."""
    V = np.asarray(V, np.float64)[:, None]
    rho = np.asarray(albedo, np.float64).reshape(1, 3)
    a, b, c = 2.0404 * rho - 0.3324, -4.7951 * rho + 0.6417, 2.7552 * rho + 0.6903
    return np.clip(np.maximum(V, ((a * V + b) * V + c) * V), 0.0, 1.0)
