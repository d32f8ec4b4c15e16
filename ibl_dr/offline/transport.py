"""Offline, per-scene maps (Jensen et al. 2006, sec. 4): G-buffers of the env map and the camera.

The env-map G-buffer is the real-scene model seen from the capture point through our equirect
mapping (one ray per texel, :func:`ibl_dr.core.conventions.pixel_directions`); the camera G-buffer
is the same per camera pixel (ray through the pixel centre). Both are ray cast by Mitsuba
(``scene.ray_intersect``) on the real surfaces only.
"""

from __future__ import annotations

from concurrent.futures import CancelledError
from dataclasses import dataclass

import numpy as np

from ibl_dr.core import kernels
from ibl_dr.core.conventions import (
    check_equirect_shape,
    direction_from_uv,
    pixel_directions,
    row_theta_bounds,
)
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.mitsuba.build import sun_emitter_dict
from ibl_dr.offline.filters import EdgeAwareFilter
from ibl_dr.offline.sky import horizontal_sky_irradiance
from ibl_dr.scene.spec import Camera, Scene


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


def non_edge_mask(labels: np.ndarray) -> np.ndarray:
    """True where a texel and its 8 neighbours (rows clamped, columns wrapped around in
    longitude) share a label (e.g. ``surface_id``, −1 for sky)."""
    h, _ = labels.shape
    ok = np.ones(labels.shape, dtype=bool)
    for di in (-1, 0, 1):
        rows = labels[np.clip(np.arange(h) + di, 0, h - 1)]
        for dj in (-1, 0, 1):
            ok &= np.roll(rows, -dj, axis=1) == labels
    return ok


def real_scene(scene: Scene):
    """Mitsuba scene of the real surfaces only (no emitter, no sensor) for ray casting."""
    return MS.build(scene)


def envmap_gbuffer(
    scene: Scene, *, height: int, width: int, mscene=None, check_inside: bool = True
) -> GBuffer:
    """G-buffer of the ``(height, width)`` env map at the capture position.

    Raises ``ValueError`` when the capture position is inside the model (most rays hit the
    inside of a closed surface, or none escapes)."""
    mscene = mscene or real_scene(scene)
    if check_inside:
        check_outside_model(mscene, scene.capture.position_m, f"{scene.file}: capture.position_m")
    o, d = R.equirect_rays(scene.capture.position_m, height, width)
    return _gbuffer(mscene, scene, o, d, (height, width))


def check_outside_model(mscene, point, what: str, *, height: int = 64, width: int = 128) -> None:
    """Raise ``ValueError`` naming ``what`` when ``point`` (m) lies inside the model: more than
    half of the rays of a ``(height, width)`` sphere of directions from it hit a surface from
    behind, or none escapes to the sky (an enclosure, e.g. a box open at the bottom)."""
    o, d = R.equirect_rays(point, height, width)
    hits = R.cast_rays(mscene, o, d)
    back, sky = float(hits.back.mean()), float((~hits.valid).mean())
    if back > 0.5 or sky == 0:
        raise ValueError(
            f"{what} {[round(float(x), 4) for x in point]} lies inside the model "
            f"({100 * back:.0f} % of the rays from it hit a surface from behind, "
            f"{100 * sky:.1f} % see sky)"
        )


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


def camera_gbuffer(scene: Scene, *, mscene=None, check_inside: bool = True) -> GBuffer:
    """G-buffer of the scene's camera (``(H, W)`` = its resolution).

    Raises ``ValueError`` when the camera's eye is inside the model
    (:func:`check_outside_model`): its frames would show the back of a surface."""
    mscene = mscene or real_scene(scene)
    if check_inside:
        eye = scene.camera.world_from_camera[:3, 3]
        check_outside_model(mscene, eye, f"{scene.file}: the [camera]'s eye")
    o, d = camera_rays(scene.camera)
    w, h = scene.camera.resolution
    return _gbuffer(mscene, scene, o, d, (h, w))


def footprint_directions(height: int, width: int, sub: int) -> np.ndarray:
    """``(H·W·sub², 3)`` unit directions, ``sub × sub`` per texel spread evenly in ``u`` and in
    ``cos θ`` over its cell (equal solid angle each), texel by texel in row-major order."""
    lo, hi = row_theta_bounds(height)
    f = (np.arange(sub) + 0.5) / sub
    i, j, a, b = np.meshgrid(np.arange(height), np.arange(width), f, f, indexing="ij")
    cos_t = np.cos(lo)[i] + b * (np.cos(hi)[i] - np.cos(lo)[i])
    v = np.arccos(np.clip(cos_t, -1, 1)) / np.pi
    return direction_from_uv((j + a) / width, v).reshape(-1, 3)


def footprint_distance_range(
    scene: Scene, *, height: int, width: int, sub: int = 4, mscene=None
) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest hit distance (m) over each texel's footprint, ``(H, W)`` each, from
    ``sub × sub`` rays spread over the texel's cell (inf where a sub-ray escapes to the sky).

    At grazing angles a texel's footprint spans a long stretch of ground, so the centre ray's
    distance alone cannot tell whether a point is seen through that texel."""

    mscene = mscene or real_scene(scene)
    d = footprint_directions(height, width, sub)
    o = np.broadcast_to(np.asarray(scene.capture.position_m, float), d.shape)
    t = R.hit_distance(mscene, o, d).reshape(height, width, sub * sub)
    return t.min(axis=-1), t.max(axis=-1)


@dataclass(frozen=True)
class FootprintHits:
    """Where the capture point's footprint rays (:func:`footprint_directions`) first hit the
    model: ``valid`` ``(H, W, sub²)`` bool, ``position``, ``normal`` ``(n_valid, 3)`` of the
    valid ones (m; unit, facing the capture point). They depend on the model alone: a caller
    that traces the footprint's sun visibility for many suns keeps them."""

    valid: np.ndarray
    position: np.ndarray
    normal: np.ndarray


def footprint_hits(
    scene: Scene, *, height: int, width: int, sub: int = 4, mscene=None
) -> FootprintHits:
    """The :class:`FootprintHits` of the capture point's ``(H, W)`` footprints, ``sub × sub``
    rays each."""
    mscene = mscene or real_scene(scene)
    d = footprint_directions(height, width, sub)
    o = np.broadcast_to(np.asarray(scene.capture.position_m, dtype=np.float64), d.shape)
    hits = R.cast_rays(mscene, o, d)
    ok = hits.valid
    return FootprintHits(ok.reshape(height, width, sub * sub), hits.position[ok], hits.normal[ok])


# --------------------------------------------------------------------------- lighting maps


def _points(g: GBuffer, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return (g.position[mask].astype(np.float64), g.normal[mask].astype(np.float64))


def shadow_map(mscene, g: GBuffer, l: np.ndarray, *, disc_rays: int = 1) -> np.ndarray:
    """Sun visibility ``s(l)`` ``(H, W)`` (0 on sky) by shadow rays toward the sun ``l``: binary
    with one ray (the paper's), fractional over the solar disc with ``disc_rays > 1``."""
    s = np.zeros(g.shape)
    m = ~g.sky
    p, n = _points(g, m)
    s[m] = R.sun_visibility(mscene, p, n, l, disc_rays=disc_rays)
    return s


def normalised_sky(L_sky: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(L_sky / Pa, Pa)``: the sky's shape scaled so an open horizontal surface receives 1."""

    Pa = horizontal_sky_irradiance(L_sky)
    if np.any(Pa <= 0):
        raise ValueError(f"sky map has no irradiance on a horizontal surface (Pa = {Pa})")
    return L_sky / Pa, Pa


def uniform_sky(height: int, width: int) -> np.ndarray:
    """Uniform sky above the horizon, radiance 1/π (horizontal irradiance 1), zero below."""
    d = pixel_directions(height, width)
    return np.where(d[..., 1:2] > 0, 1.0 / np.pi, 0.0) * np.ones(3)


@dataclass(frozen=True)
class EscapedRays:
    """Where the cosine rays of :func:`sky_visibility` leave to the sky, cast once for a G-buffer
    (they do not depend on the sky's shape, so the sun's moves need no ray): ``mask`` ``(H, W)``
    the points (non-sky texels), ``texel`` ``(N, rays)`` int32 the sky-map texel nearest each
    escaping ray's direction, −1 for a ray that hits the scene."""

    mask: np.ndarray
    texel: np.ndarray

    def visibility(self, sky_shape: np.ndarray, *, chunk: int = 16384) -> np.ndarray:
        """Sky weight without interreflection ``(H, W, 3)`` for the normalised ``sky_shape``
        ``(H', W', 3)`` of the map the texels index: ``π·mean over rays of L̂(ω)·[escapes]``."""
        flat = np.concatenate([sky_shape.reshape(-1, 3), np.zeros((1, 3))])  # −1: no sky
        vals = np.zeros((len(self.texel), 3))
        for a in range(0, len(self.texel), chunk):
            vals[a : a + chunk] = np.pi * flat[self.texel[a : a + chunk]].mean(axis=1)
        out = np.zeros((*self.mask.shape, 3))
        out[self.mask] = vals
        return out


def escaped_rays(mscene, g: GBuffer, *, rays: int = 256, seed: int = 0, chunk: int = 16384):
    """:class:`EscapedRays` of ``rays`` cosine rays per non-sky texel of ``g`` (Mitsuba any-hit
    tests; the sky map's texels are ``g``'s)."""
    H, W = g.shape
    m = ~g.sky
    p, n = _points(g, m)
    texel = np.full((len(p), rays), -1, dtype=np.int32)
    for a in range(0, len(p), chunk):
        d, esc = R.hemisphere_escape(
            mscene, p[a : a + chunk], n[a : a + chunk], spp=rays, seed=seed + a
        )
        texel[a : a + chunk] = np.where(esc, nearest_texel(d, H, W), -1)
    return EscapedRays(m, texel)


def sky_visibility(
    mscene,
    g: GBuffer,
    *,
    sky_shape: np.ndarray | None = None,
    rays: int = 256,
    seed: int = 0,
    chunk: int = 16384,
) -> np.ndarray:
    """Sky weight without interreflection ``(H, W, 3)``: ``π·mean over cosine rays of
    L̂(ω)·[ray escapes]``, ``L̂`` the normalised sky shape (uniform 1/π above the horizon by
    default, the paper's; looked up at the nearest texel). For several shapes, cast the rays
    once (:func:`escaped_rays`) and call :meth:`EscapedRays.visibility` per shape."""
    H, W = g.shape
    shape = uniform_sky(H, W) if sky_shape is None else sky_shape
    return escaped_rays(mscene, g, rays=rays, seed=seed, chunk=chunk).visibility(shape)


def surface_albedo_means(scene: Scene, g: GBuffer, rho_env: np.ndarray) -> dict:
    """``{surface: RGB}``: mean of the albedo env map over each surface's texels (the prior, or
    grey 0.5, for surfaces no texel shows). The mean, not the median: these albedos scale the
    bounce light off each surface (``b``, ``c``), which is linear in the albedo — on a skewed
    texture (dark tarmac with light grains) the median is 1.7 % low in R."""
    out = {}
    for k, s in enumerate(scene.surfaces):
        sel = (g.surface_id == k) & np.all(np.isfinite(rho_env), axis=-1)
        if sel.any():
            out[s.name] = np.mean(rho_env[sel], axis=0).tolist()
        else:
            out[s.name] = list(s.albedo_prior) if s.albedo_prior else [0.5, 0.5, 0.5]
    return out


def _irradiance_at(
    scene: Scene, g: GBuffer, albedo: dict, emitter: dict, *, spp: int, max_depth: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:

    ms = MS.build(scene, emitter=emitter, albedo=albedo)
    m = ~g.sky
    p, n = _points(g, m)
    E, se = R.hemisphere_irradiance(ms, p, n, spp=spp, seed=seed, max_depth=max_depth)
    out = np.zeros((*g.shape, 3))
    err = np.zeros((*g.shape, 3))
    out[m], err[m] = E, se
    return out, err


def sky_weight_path_traced(
    scene: Scene,
    g: GBuffer,
    albedo: dict,
    *,
    sky_shape: np.ndarray | None = None,
    spp: int = 1024,
    max_depth: int = 8,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Sky weight ``c`` with interreflection ``(H, W, 3)`` and its standard error: irradiance
    at each texel's point from the normalised sky (uniform by default, as in the paper's
    radiosity suggestion; or a sky shape), the real surfaces carrying the per-surface albedos
    ``albedo`` ({name: RGB}), by Mitsuba path tracing."""
    H, W = g.shape
    shape = uniform_sky(H, W) if sky_shape is None else sky_shape
    return _irradiance_at(
        scene,
        g,
        albedo,
        R.envmap_emitter_dict(shape.astype(np.float32)),
        spp=spp,
        max_depth=max_depth,
        seed=seed,
    )


def sun_bounce_basis(
    scene: Scene,
    g: GBuffer,
    albedo: dict,
    l: np.ndarray,
    *,
    spp: int = 256,
    max_depth: int = 8,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Sun-bounce basis ``b(l)`` ``(H, W, 3)`` and its standard error: irradiance reaching each
    texel's point by interreflection of a sun of unit normal irradiance from ``l`` (the direct
    sun excluded: a hemisphere ray never hits the delta light), by Mitsuba path tracing with the
    per-surface albedos ``albedo``."""

    return _irradiance_at(
        scene,
        g,
        albedo,
        sun_emitter_dict(l, (1.0, 1.0, 1.0)),
        spp=spp,
        max_depth=max_depth,
        seed=seed,
    )


def nearest_texel(d: np.ndarray, height: int, width: int) -> np.ndarray:
    """Flat index ``row·W + col`` ``S`` of the ``(H, W)`` env-map texel nearest each direction
    ``S + (3,)`` (:func:`ibl_dr.core.conventions.pixel_from_direction`, rounded; one compiled
    pass, :func:`ibl_dr.core.kernels.nearest_texel`)."""
    check_equirect_shape(height, width)
    d = np.asarray(d, dtype=np.float64)
    out = np.empty(d.shape[:-1], dtype=np.int64)
    kernels.nearest_texel(np.ascontiguousarray(d.reshape(-1, 3)), height, width, out.reshape(-1))
    return out


def texel_of_points(scene: Scene, points: np.ndarray, far: np.ndarray) -> np.ndarray:
    """Index ``row·W + col`` of the env-map texel through which the capture point sees each point
    ``(N, 3)``, or −1 where the point is hidden from it (farther than the farthest hit over that
    texel's footprint, ``far`` ``(H, W)``) or not a finite point; one compiled pass
    (:func:`ibl_dr.core.kernels.texel_of_points`)."""
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.empty(len(p), dtype=np.int64)
    c = np.asarray(scene.capture.position_m, dtype=np.float64)
    kernels.texel_of_points(p, c, np.ascontiguousarray(far, dtype=np.float64), out)
    return out


def lookup_envmap_at(
    scene: Scene, g_query: GBuffer, env_map: np.ndarray, far: np.ndarray, fallback: np.ndarray
) -> np.ndarray:
    """Per-pixel values ``(H', W', C)`` of an env-map quantity (albedo, c, …) at the points of
    another G-buffer (the camera's): the env-map texel that shows the point, or the point's
    surface's ``fallback`` ``(n_surfaces, C)`` where the capture point does not see it."""
    m = ~g_query.sky
    tex = texel_of_points(scene, g_query.position[m], far)
    flat = env_map.reshape(-1, env_map.shape[-1])
    vals = np.where(
        (tex >= 0)[:, None],
        flat[np.maximum(tex, 0)],
        fallback[np.maximum(g_query.surface_id[m], 0)],
    )
    out = np.zeros((*g_query.shape, env_map.shape[-1]))
    out[m] = vals
    return out


@dataclass(frozen=True)
class GatherHits:
    """The gather rays of :func:`sky_weight_fast`, cast once (``rays`` cosine rays per point):
    ``texel`` ``(N, rays)`` int32, the env-map texel that shows each hit (−1: hidden from the
    capture point, or sky); ``surface`` ``(N, rays)`` int32, the hit surface (−1: sky);
    ``sky_term`` ``(N, 3)`` ``π·mean L̂·[escaped]`` for the sky shape they were cast with."""

    texel: np.ndarray
    surface: np.ndarray
    sky_term: np.ndarray


def _gather_rays(mscene, scene: Scene, p, n, far, shape, rays: int, seed: int) -> GatherHits:
    """Cast ``rays`` cosine rays per point once (:class:`GatherHits`)."""
    H, W = far.shape
    names = [s.name for s in scene.surfaces]
    remap = np.array([names.index(i) for i in R.shape_ids(mscene)] + [-1])
    sky_term = np.zeros((len(p), 3))
    hit_tex = np.full((len(p), rays), -1, dtype=np.int32)
    hit_srf = np.full((len(p), rays), -1, dtype=np.int32)
    for a in range(0, len(p), 8192):
        b = min(len(p), a + 8192)
        ray, _ = R.cosine_rays(p[a:b], n[a:b], rays, seed + a)
        d = R.to_numpy(ray.d).astype(np.float64)
        hits = R.cast_rays(mscene, R.to_numpy(ray.o).astype(np.float64), d)
        esc = ~hits.valid
        Lhat = shape.reshape(-1, 3)[nearest_texel(d, H, W)]
        sky_term[a:b] = np.pi * (Lhat * esc[:, None]).reshape(b - a, rays, 3).mean(axis=1)
        tex = texel_of_points(scene, np.where(hits.valid[:, None], hits.position, 0.0), far)
        hit_tex[a:b] = np.where(hits.valid, tex, -1).reshape(b - a, rays)
        hit_srf[a:b] = np.where(hits.valid, remap[hits.shape_index], -1).reshape(b - a, rays)
    return GatherHits(hit_tex, hit_srf, sky_term)


def _bounce(sky_term, hits: GatherHits, rho_s, c_map_flat, srf_mean, *, chunk: int = 16384):
    """``c = sky + mean over rays of ρ(y)·c(y)``: ``c(y)`` the texel's that shows the hit ``y``
    (``c_map_flat`` ``(H·W, 3)``), or the hit surface's mean (``srf_mean``) where the capture
    point does not see ``y``; sky rays bring nothing here (their part is ``sky_term``)."""
    n, rays = hits.texel.shape
    out = sky_term.copy()
    rho = np.concatenate([rho_s, np.zeros((1, 3))])  # surface −1: sky
    for a in range(0, n, chunk):
        tex, srf = hits.texel[a : a + chunk], hits.surface[a : a + chunk]
        c_y = np.where((tex >= 0)[..., None], c_map_flat[np.maximum(tex, 0)], srf_mean[srf])
        out[a : a + chunk] += (rho[srf] * c_y).sum(axis=1) / rays
    return out


def gather_hits(mscene, scene: Scene, g: GBuffer, far: np.ndarray, *, rays: int = 64,
                seed: int = 0) -> GatherHits:  # fmt: skip
    """The gather rays :func:`sky_weight_fast` casts from ``g``'s non-sky texels (same ``rays``
    and ``seed``), to pass as its ``gather`` for several skies; their ``sky_term`` is the
    uniform sky's."""
    H, W = g.shape
    p, n = _points(g, ~g.sky)
    return _gather_rays(mscene, scene, p, n, far, uniform_sky(H, W), rays, seed)


def sky_weight_fast(
    mscene,
    scene: Scene,
    g: GBuffer,
    far: np.ndarray,
    albedo: dict,
    *,
    sky_shape: np.ndarray | None = None,
    rays: int = 64,
    bounces: int = 3,
    smooth_radius: int = 3,
    seed: int = 0,
    query: GBuffer | None = None,
    query_rays: int = 64,
    visibility: np.ndarray | None = None,
    env_filter=None,
    gather: GatherHits | None = None,
):
    """Fast sky weight ``c`` ``(H, W, 3)``: radiosity on the env-map parameterisation.

    ``rays`` cosine rays per texel are cast once; an escaping ray brings the sky shape
    ``π·L̂(ω)``, a ray hitting point ``y`` brings ``ρ(y)·c(y)`` with ``c(y)`` the current estimate
    at the texel that shows ``y`` (or that surface's mean ``c`` when ``y`` is hidden from the
    capture point), iterated ``bounces`` times (Jacobi), then smoothed with the edge-aware
    filter (:class:`ibl_dr.offline.albedo.EdgeAwareFilter`) since ``c`` is smooth across a surface.
    With ``query`` (e.g. the camera G-buffer) also returns ``c`` there, by one gather from the
    env-map result: ``(c_env, c_query)``. ``visibility``: the direct sky term
    (:func:`sky_visibility`, with more rays) to use instead of the gathered rays' own;
    ``env_filter``: a prebuilt :class:`ibl_dr.offline.albedo.EdgeAwareFilter` for ``g``;
    ``gather``: the rays already cast (:func:`gather_hits`; the sky shape, then, only through
    ``visibility``)."""

    H, W = g.shape
    shape = uniform_sky(H, W) if sky_shape is None else sky_shape
    m = ~g.sky
    p, n = _points(g, m)
    rho_s = np.array([albedo[s.name] for s in scene.surfaces], dtype=np.float64)
    if gather is None:
        gather = _gather_rays(mscene, scene, p, n, far, shape, rays, seed)
    elif visibility is None:
        raise ValueError("sky_weight_fast: gather= needs visibility= (the sky shape's own term)")
    sky_term = gather.sky_term
    if visibility is not None:
        # the direct sky term from a separate, larger set of rays (peaked sky shapes need it);
        # the gathered rays then carry only the bounce
        sky_term = visibility[m].astype(np.float64)
    sid = g.surface_id[m]
    c_est = sky_term.copy()
    c_map = np.zeros((H * W, 3))
    idx_m = np.flatnonzero(m.ravel())

    def surface_means(c_vals):
        return np.array(
            [
                c_vals[sid == k].mean(axis=0) if np.any(sid == k) else np.zeros(3)
                for k in range(len(scene.surfaces))
            ]
        )

    srf_means = np.concatenate([np.zeros((len(rho_s), 3)), np.zeros((1, 3))])  # −1: sky
    for _ in range(bounces):
        c_map[idx_m] = c_est
        srf_means[:-1] = surface_means(c_est)
        c_est = _bounce(sky_term, gather, rho_s, c_map, srf_means)
    out = np.zeros((H, W, 3))
    out[m] = c_est
    if smooth_radius > 0:
        env_filter = env_filter or EdgeAwareFilter.for_gbuffer(g, radius=smooth_radius)
        out = env_filter(out)
    if query is None:
        return out
    mq = ~query.sky
    pq, nq = _points(query, mq)
    gq = _gather_rays(mscene, scene, pq, nq, far, shape, query_rays, seed + 1)
    cq = np.zeros((*query.shape, 3))
    srf_means[:-1] = surface_means(out[m])
    cq[mq] = _bounce(gq.sky_term, gq, rho_s, out.reshape(-1, 3), srf_means)
    if smooth_radius > 0:
        cq = EdgeAwareFilter.for_gbuffer(query, radius=smooth_radius)(cq)
    return out, cq


# --------------------------------------------------------------------------- sun-dependent cache


def ahead_result(fut):
    """The result of a computation run ahead (a Future, or None), waiting for it; None when
    there is none, it failed or it was cancelled (what needs it then computes it itself)."""
    if fut is None:
        return None
    try:
        return fut.result()
    except (Exception, CancelledError):
        return None


class SunMapCache:
    """Maps that depend on the sun direction — shadow maps s(l) and the bounce basis b(l) —
    recomputed only when the sun has moved more than ``threshold_deg`` (default 0.5°) since
    they were last computed; ``compute(l)`` returns the maps for direction ``l``.

    ``hits``/``misses`` count reuses and recomputations. :meth:`prefetch` computes the maps of
    a later sun in the background (an executor's ``submit``); the next miss takes them when its
    sun is within the threshold of theirs (``ahead_used`` counts those), else computes its own.
    At most one computation runs at a time: a miss waits for a pending one first — unless
    ``wait`` is False: then a miss while the maps ahead are still being made keeps the last
    maps (``late`` counts those frames) until they are ready, as a live camera needs."""

    def __init__(self, compute, *, threshold_deg: float = 0.5, wait: bool = True):
        if not threshold_deg >= 0:
            raise ValueError(f"threshold_deg must be ≥ 0, got {threshold_deg}")
        self.compute = compute
        self.threshold_deg = float(threshold_deg)
        self._cos_threshold = float(np.cos(np.radians(threshold_deg)))
        self.l: np.ndarray | None = None
        self.maps = None
        self.hits = 0
        self.misses = 0
        self.ahead_used = 0
        self.wait, self.late = bool(wait), 0
        self._ahead = None  # Future of (l, maps) for a later sun (prefetch)

    @property
    def pending(self) -> bool:
        """Whether maps computed ahead (:meth:`prefetch`) wait for a later miss."""
        return self._ahead is not None

    @property
    def making_ahead(self) -> bool:
        """Whether maps ahead (:meth:`prefetch`) are still being made."""
        return self._ahead is not None and not self._ahead.done()

    def prefetch(self, submit, sun_ahead):
        """Compute ahead of need: ``submit(fn)`` (an executor's; it may return None, refusing)
        runs ``sun_ahead(l)`` — the unit sun direction ``(3,)`` the next miss will have, given
        the cached one ``l`` (None: no guess, nothing computed) — then :attr:`compute` for it,
        off the caller's thread. Returns the Future of ``(l, maps)`` (or of None), or None when
        one is pending already."""
        if self._ahead is not None:
            return None
        l_now = None if self.l is None else self.l.copy()

        def task():
            l = sun_ahead(l_now)
            if l is None:
                return None
            l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
            return l, self.compute(l)

        self._ahead = submit(task)
        return self._ahead

    def _take_ahead(self, l: np.ndarray):
        """``(l, maps)`` computed ahead when their sun is within the threshold of ``l``, else
        None. Waits for a pending computation either way; one that failed is dropped (the miss
        computes its own, and raises its own error)."""
        fut, self._ahead = self._ahead, None
        got = ahead_result(fut)
        if got is None:
            return None
        return got if self._within(l, got[0]) else None

    def _within(self, l: np.ndarray, ref: np.ndarray) -> bool:
        """Whether ``l`` (any length) is within the threshold of the unit ``ref`` (the cosine
        against the threshold's: no trigonometry per frame)."""
        return bool(l @ ref >= self._cos_threshold * np.sqrt(l @ l))

    def moved_deg(self, l) -> float:
        """Angle (°) between ``l`` and the direction the cached maps were made for (inf if none)."""
        if self.l is None:
            return float("inf")
        l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
        return float(np.degrees(np.arctan2(np.linalg.norm(np.cross(l, self.l)), l @ self.l)))

    def get(self, l):
        """The maps for sun direction ``l``: cached ones when it moved ≤ the threshold."""
        if self.l is not None:
            l = np.asarray(l, dtype=np.float64)
            if self._within(l, self.l):
                self.hits += 1
                return self.maps
        if not self.wait and self.maps is not None and self.making_ahead:
            self.late += 1  # the last maps until the ones made ahead are ready
            return self.maps
        self.misses += 1
        l = np.asarray(l, dtype=np.float64)
        ahead = self._take_ahead(l)
        if ahead is not None:
            self.ahead_used += 1
            self.l, self.maps = ahead
            return self.maps
        self.l = l / np.linalg.norm(l)
        self.maps = self.compute(self.l)
        return self.maps


def footprint_sun_visibility(
    scene: Scene,
    l: np.ndarray,
    *,
    height: int,
    width: int,
    sub: int = 4,
    mscene=None,
    hits: FootprintHits | None = None,
) -> np.ndarray:
    """Fraction of each texel's footprint that sees the sun ``(H, W)`` (0 on sky): ``sub × sub``
    rays over the texel's cell, each followed by a shadow ray toward ``l`` from where it hits.
    ``hits``: the footprint's :func:`footprint_hits` when the caller keeps them (then only the
    shadow rays are traced).

    A texel on a shadow edge is partly lit; its centre ray alone would call it lit or dark."""

    mscene = mscene or real_scene(scene)
    if hits is None:
        hits = footprint_hits(scene, height=height, width=width, sub=sub, mscene=mscene)
    if hits.valid.shape != (height, width, sub * sub):
        raise ValueError(
            f"footprint hits of shape {hits.valid.shape}, expected {(height, width, sub * sub)}"
        )
    vis = np.zeros(hits.valid.shape)
    vis[hits.valid] = R.sun_visibility(mscene, hits.position, hits.normal, l)
    cnt = hits.valid.sum(axis=-1)
    return np.where(cnt > 0, vis.sum(axis=-1) / np.maximum(cnt, 1), 0.0)
