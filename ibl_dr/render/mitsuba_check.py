"""The real-time renderer's lighting model ray-traced by Mitsuba, for checking it.

For the scene's camera, one Mitsuba ray per pixel centre (the rasteriser's sample position)
against the real model and the virtual objects; at each first hit Mitsuba shadow rays toward
the sun against the real model and against the virtual objects separately. The same model as
:mod:`ibl_dr.render.realtime`: on a virtual object ``ρ/π·(E(x, n) + s·Pd·max(n·l, 0))`` with
``E`` the probes' irradiance at the hit point and shading normal (per-pixel lookup by the CPU
path, :func:`ibl_dr.lighting.volume.interpolate` and :func:`ibl_dr.core.envmap.sh9_irradiance`),
``s`` = no shadow ray blocked; on a real surface the darkening factor ``k`` where the point faces
the sun, a virtual object blocks it and the real model does not. No interreflection, no Monte
Carlo: the reference is exact at the pixel centres, so the renderer's differences are its own
(rasterisation, interpolation, shadow volumes or maps).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibl_dr.core.envmap import sh9_irradiance
from ibl_dr.lighting.volume import interpolate
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.offline.transport import camera_rays
from ibl_dr.scene.spec import virtual_mesh


@dataclass(frozen=True)
class ReferenceLayer:
    """``layer`` ``(H, W, 4)`` in the encoding of :class:`~ibl_dr.render.composite.RenderResult`;
    ``virtual`` ``(H, W)`` bool: the first hit is a virtual object; ``lit`` ``(H, W)`` bool:
    virtual and sunlit (``s = 1``, ``n·l > 0``); ``shadow_on_real``, ``real_on_virtual``
    ``(H, W)`` bool: the two shadow masks; ``labels`` ``(H, W)`` int: the shape index hit (−1:
    sky), for edge masks."""

    layer: np.ndarray
    virtual: np.ndarray
    lit: np.ndarray
    shadow_on_real: np.ndarray
    real_on_virtual: np.ndarray
    labels: np.ndarray


def _virtual_only_scene(scene):

    d = {"type": "scene"}
    for v in scene.virtual_objects:
        d[MS.VIRTUAL_PREFIX + v.name] = MS.mesh_shape(
            virtual_mesh(v), MS.VIRTUAL_PREFIX + v.name, {"type": "diffuse"}
        )
    return R.mi().load_dict(d)


def darkening_factor(Pa, Pd, c, n_dot_l, mode: str) -> np.ndarray:
    """``k`` ``(N, 3)``: ``Pa/(Pa + Pd)`` (``"paper"``) or ``c·Pa/(c·Pa + Pd·max(n·l, 0))``
    (``"normal"``) for sky weights ``c`` ``(N, 3)`` and cosines ``n_dot_l`` ``(N,)``."""
    Pa, Pd = np.asarray(Pa, np.float64), np.asarray(Pd, np.float64)
    if mode == "paper":
        return np.broadcast_to(Pa / (Pa + Pd), (len(n_dot_l), 3)).copy()
    amb = c * Pa
    direct = Pd * np.maximum(n_dot_l, 0.0)[:, None]
    # no direct light to block: nothing to darken (1, also where the ambient is ~0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(direct > 0, amb / (amb + direct), 1.0)


def reference_layer(scene, layout, lighting, *, darkening: str = "normal", sky_weight=None):
    """The :class:`ReferenceLayer` of ``scene``'s camera for ``lighting``
    (:class:`~ibl_dr.render.frame.Lighting`, its ``coeffs`` on the probes of ``layout``,
    a :class:`~ibl_dr.lighting.volume.ProbeLayout`; ``layout=None``: no ambient on the objects, for
    callers that need only the masks); ``sky_weight`` ``(H, W, 3)`` the camera G-buffer's
    ``c`` (1 when None)."""

    w, h = scene.camera.resolution
    full = MS.build(scene, include_virtual=True)
    real = MS.build(scene)
    virt = _virtual_only_scene(scene)
    o, d = camera_rays(scene.camera)
    hits = R.cast_rays(full, o, d)
    ids = R.shape_ids(full)
    is_virtual_shape = np.array([i.startswith(MS.VIRTUAL_PREFIX) for i in ids])
    albedo = {
        MS.VIRTUAL_PREFIX + v.name: np.asarray(v.albedo, np.float64) for v in scene.virtual_objects
    }
    valid = hits.valid
    virtual = valid & is_virtual_shape[np.maximum(hits.shape_index, 0)]
    l = np.asarray(lighting.l, np.float64) / np.linalg.norm(lighting.l)
    Pa, Pd = np.asarray(lighting.Pa, np.float64), np.asarray(lighting.Pd, np.float64)
    sun = bool(lighting.sun) and l[1] > 0 and float(Pd.max()) > 0
    layer = np.zeros((h * w, 4))
    layer[:, :3] = 1.0
    p, n = hits.position, hits.normal
    nl = np.where(valid, n @ l, 0.0)
    blocked_real = np.zeros(h * w, bool)
    blocked_virtual = np.zeros(h * w, bool)
    if sun:
        idx = np.flatnonzero(valid)
        blocked_real[idx] = R.sun_visibility(real, p[idx], n[idx], l) < 0.5
        blocked_virtual[idx] = R.sun_visibility(virt, p[idx], n[idx], l) < 0.5
    vi = np.flatnonzero(virtual)
    E = 0.0
    if layout is not None:
        E = sh9_irradiance(interpolate(layout, np.asarray(lighting.coeffs), p[vi]), n[vi])
    rho = np.stack([albedo[ids[k]] for k in hits.shape_index[vi]]) if len(vi) else np.zeros((0, 3))
    if any(v.material is not None for v in scene.virtual_objects) and len(vi):
        rho = R.diffuse_reflectance(full, o[vi], d[vi])  # textures, vertex colours
    s = (~blocked_real[vi] & ~blocked_virtual[vi]) if sun else np.zeros(len(vi), bool)
    direct = (Pd[None] * (np.maximum(nl[vi], 0.0) * s)[:, None]) if sun else 0.0
    layer[vi, :3] = rho / np.pi * (E + direct)
    layer[vi, 3] = 1.0
    on_real = valid & ~virtual & (nl > 0) & blocked_virtual & ~blocked_real
    ri = np.flatnonzero(on_real)
    c = np.ones((len(ri), 3))
    if sky_weight is not None:
        c = np.asarray(sky_weight, np.float64).reshape(-1, 3)[ri]
    layer[ri, :3] = darkening_factor(Pa, Pd, c, nl[ri], darkening)
    lit = virtual & (nl > 0) & ~blocked_real & ~blocked_virtual if sun else np.zeros_like(virtual)
    return ReferenceLayer(
        layer=layer.reshape(h, w, 4),
        virtual=virtual.reshape(h, w),
        lit=lit.reshape(h, w),
        shadow_on_real=on_real.reshape(h, w),
        real_on_virtual=(virtual & blocked_real).reshape(h, w),
        labels=hits.shape_index.reshape(h, w),
    )


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks (1 when both are empty)."""
    u = np.count_nonzero(a | b)
    return 1.0 if u == 0 else np.count_nonzero(a & b) / u
