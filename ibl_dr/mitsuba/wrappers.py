"""Mitsuba 3 / Dr.Jit wrappers: emitters from arrays, an equirect sensor, ray-cast G-buffers and
ground-truth irradiance.

Mitsuba dictionaries are built only here (and in :mod:`ibl_dr.mitsuba.build`); everything
returned is numpy. All radiance is linear Rec.709 RGB in W·m⁻²·sr⁻¹ (``*_rgb`` variants).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ibl_dr.core import backend
from ibl_dr.core.conventions import (
    SUN_RADIUS_DEG,
    check_equirect_shape,
    pixel_directions,
    row_theta_bounds,
)

EQUIRECT_SENSOR = "ibl_dr_equirect"


def mi():
    """The Mitsuba module with the process's variant set
    (:func:`ibl_dr.core.backend.mitsuba`)."""
    return backend.mitsuba()


def drjit():
    """The ``drjit`` module, after the process's Mitsuba variant is set."""
    backend.mitsuba()
    import drjit as dr

    return dr


def to_numpy(x) -> np.ndarray:
    """A Dr.Jit array / Mitsuba vector as numpy, channels last: ``(N, k)`` or ``(N,)``."""
    a = np.array(x)
    if a.ndim == 2 and a.shape[0] in (2, 3, 4) and a.shape[1] != a.shape[0]:
        a = a.T
    return a


#: Byte boundary the arrays handed to Dr.Jit start on (:func:`aligned`).
ALIGNMENT = 64


def aligned(x, dtype=np.float32) -> np.ndarray:
    """``x`` as a C-contiguous array of ``dtype`` (same shape) whose data start on a
    :data:`ALIGNMENT`-byte boundary, for Dr.Jit. Dr.Jit reads numpy memory in place and compiles
    each input pointer's alignment into the kernel: arrays numpy happened to place off a 32-byte
    boundary give another kernel for the same code, so a kernel missed the in-memory and on-disk
    caches by chance (every new scene, every new process)."""
    x = np.asarray(x, dtype=dtype)
    item = x.dtype.itemsize
    buf = np.empty(x.size + ALIGNMENT // item, dtype=dtype)
    off = (-buf.ctypes.data % ALIGNMENT) // item
    out = buf[off : off + x.size].reshape(x.shape)
    out[...] = x
    return out


def vector3f(a: np.ndarray):
    """numpy ``(N, 3)`` → ``mi.Vector3f`` (each component :func:`aligned`)."""
    a = np.asarray(a)
    return mi().Vector3f(*(aligned(a[:, k]) for k in range(3)))


def point3f(a: np.ndarray):
    """numpy ``(N, 3)`` → ``mi.Point3f`` (each component :func:`aligned`)."""
    a = np.asarray(a)
    return mi().Point3f(*(aligned(a[:, k]) for k in range(3)))


def bitmap(img: np.ndarray):
    """``(H, W, 3)`` float array → ``mi.Bitmap`` (float32, linear, no sRGB conversion)."""
    m = mi()
    a = np.ascontiguousarray(img, dtype=np.float32)
    return m.Bitmap(a)


def envmap_emitter_dict(L: np.ndarray, *, scale: float = 1.0) -> dict:
    """Mitsuba ``envmap`` emitter for radiance map ``L`` ``(H, W, 3)`` in our world frame
    (identity ``to_world``: the two mappings are the same, see ``docs/CONVENTIONS.md``)."""
    check_equirect_shape(L.shape[0], L.shape[1], name="L")
    return {"type": "envmap", "bitmap": bitmap(L), "scale": float(scale)}


# --------------------------------------------------------------------------- equirect sensor


def _register_equirect_sensor() -> None:
    m = mi()
    dr = drjit()
    if getattr(m, "_ibl_dr_equirect_registered", None) == backend.active_variant():
        return

    class EquirectSensor(m.Sensor):
        """Equirect (lat-long) camera at a point, in the texel layout of Mitsuba's envmap.

        Film pixel (i, j) integrates directions uniformly by solid angle over its cell:
        ``u ∈ [j/W, (j+1)/W]`` and the latitude band of row i (``row_theta_bounds``)."""

        def __init__(self, props):
            super().__init__(props)
            to_world = props.get("to_world", m.ScalarTransform4f())
            self._origin = m.ScalarPoint3f(np.array(to_world.matrix)[:3, 3].ravel())
            res = self.film().size()
            self._H, self._W = int(res[1]), int(res[0])
            lo, hi = row_theta_bounds(self._H)
            self._cos_lo = m.Float(aligned(np.cos(lo)))
            self._cos_hi = m.Float(aligned(np.cos(hi)))

        def _direction(self, s):
            y = s.y * self._H
            row = m.UInt32(dr.clip(dr.floor(y), 0, self._H - 1))
            t = y - m.Float(row)
            c_lo = dr.gather(m.Float, self._cos_lo, row)
            c_hi = dr.gather(m.Float, self._cos_hi, row)
            cos_t = dr.lerp(c_lo, c_hi, t)
            sin_t = dr.safe_sqrt(1 - cos_t * cos_t)
            phi = s.x * 2 * dr.pi
            sp, cp = dr.sincos(phi)
            return m.Vector3f(sin_t * sp, cos_t, -sin_t * cp)

        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            wavelengths, w = self.sample_wavelengths(dr.zeros(m.SurfaceInteraction3f), sample1)
            ray = m.Ray3f(
                o=self._origin, d=self._direction(sample2), time=time, wavelengths=wavelengths
            )
            return ray, w

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, w = self.sample_ray(time, sample1, sample2, sample3, active)
            rd = m.RayDifferential3f(ray)
            rd.has_differentials = False
            return rd, w

        def bbox(self):
            return m.ScalarBoundingBox3f(self._origin)

        def to_string(self):
            return f"EquirectSensor[{self._W}x{self._H} at {list(self._origin)}]"

    m.register_sensor(EQUIRECT_SENSOR, lambda props: EquirectSensor(props))
    m._ibl_dr_equirect_registered = backend.active_variant()


def equirect_sensor_dict(position, height: int, width: int, *, spp: int = 64) -> dict:
    """Sensor dict for an equirect view from ``position`` (m, world), ``(height, width)`` pixels,
    box reconstruction filter (each sample lands in the pixel whose cell it was drawn in)."""
    check_equirect_shape(height, width, name="equirect sensor")
    _register_equirect_sensor()
    m = mi()
    return {
        "type": EQUIRECT_SENSOR,
        "to_world": m.ScalarTransform4f().translate([float(c) for c in position]),
        "film": {
            "type": "hdrfilm",
            "width": int(width),
            "height": int(height),
            "rfilter": {"type": "box"},
            "pixel_format": "rgb",
            "sample_border": False,
        },
        "sampler": {"type": "independent", "sample_count": int(spp)},
    }


def render(
    scene, *, sensor=0, spp: int | None = None, seed: int = 0, passes: int = 1
) -> np.ndarray:
    """``mi.render`` → ``(H, W, 3)`` float32 numpy, averaging ``passes`` independent passes of
    ``spp`` samples (bounded memory for many samples). ``seed``: any non-negative integer;
    each pass's Mitsuba seed is derived from it modulo 2³² (Mitsuba's seeds are 32-bit)."""
    if seed < 0:
        raise ValueError(f"render: seed must be ≥ 0, got {seed}")
    m = mi()
    dr = drjit()
    acc = None
    for k in range(passes):
        img = m.render(scene, sensor=sensor, spp=spp or 0, seed=(seed * 7919 + k) % 2**32)
        a = np.array(img, dtype=np.float64)[..., :3]
        acc = a if acc is None else acc + a
    dr.sync_thread()
    return (acc / passes).astype(np.float32)


# --------------------------------------------------------------------------- geometry queries


@dataclass(frozen=True)
class RayHits:
    """Result of casting rays. ``valid`` ``(N,)`` bool (False: the ray escaped to the sky);
    ``position`` ``(N, 3)`` m; ``normal`` ``(N, 3)`` unit shading normal facing the ray origin;
    ``distance`` ``(N,)`` m (inf where not valid); ``shape_index`` ``(N,)`` int (−1: sky);
    ``back`` ``(N,)`` bool: the ray hit the back of a surface (its geometric, outward normal
    along the ray) — most rays do from inside a closed model."""

    valid: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    distance: np.ndarray
    shape_index: np.ndarray
    back: np.ndarray


def rays(origins: np.ndarray, directions: np.ndarray):
    """``mi.Ray3f`` from numpy ``directions`` ``(N, 3)`` and ``origins`` ``(N, 3)`` or ``(3,)``."""
    d = np.asarray(directions)
    o = np.broadcast_to(np.asarray(origins, dtype=np.float64), d.shape)
    return mi().Ray3f(point3f(o), vector3f(d))


def cast_rays(scene, origins: np.ndarray, directions: np.ndarray) -> RayHits:
    """``scene.ray_intersect`` for numpy rays ``(N, 3)``; shape indices follow
    ``scene.shapes()`` order. Every output comes from one kernel launch (``dr.eval`` of them
    together: read one by one, each would trace the rays again)."""
    m = mi()
    dr = drjit()
    si = scene.ray_intersect(rays(origins, directions))
    valid_j = si.is_valid()
    idx_j = dr.full(m.Int32, -1, dr.width(valid_j))
    for k, shape in enumerate(scene.shapes()):
        idx_j = dr.select(si.shape == m.ShapePtr(shape), k, idx_j)
    dr.eval(valid_j, si.p, si.sh_frame.n, si.n, si.t, idx_j)
    valid = np.array(valid_j, dtype=bool)
    p = to_numpy(si.p).astype(np.float64)
    n = to_numpy(si.sh_frame.n).astype(np.float64)
    n_geo = to_numpy(si.n).astype(np.float64)  # geometric normal, not flipped
    back = valid & (np.sum(n_geo * directions, axis=1) > 0)
    # Face the normal toward the viewer (two-sided surfaces in a closed model).
    flip = np.sum(n * directions, axis=1) > 0
    n[flip] *= -1
    t = np.array(si.t, dtype=np.float64)
    idx = np.array(idx_j, dtype=np.int64)
    idx[~valid] = -1
    p[~valid] = np.nan
    n[~valid] = 0.0
    t[~valid] = np.inf
    return RayHits(valid=valid, position=p, normal=n, distance=t, shape_index=idx, back=back)


def hit_distance(scene, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Distance ``(N,)`` (m, inf where the ray escapes) to each ray's first hit: the ``distance``
    of :func:`cast_rays` for numpy rays ``(N, 3)`` with nothing else read back."""
    si = scene.ray_intersect(rays(origins, directions))
    return np.array(drjit().select(si.is_valid(), si.t, np.inf), dtype=np.float64)


def blocked(scene, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """Whether each ray ``(N, 3)`` hits anything (``scene.ray_test``: an any-hit query, no hit
    record): the ``valid`` of :func:`cast_rays` at a fraction of its cost, for shadow rays."""
    return np.array(scene.ray_test(rays(origins, directions)), dtype=bool)


def diffuse_reflectance(scene, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The BSDF's diffuse reflectance ``(N, 3)`` at each ray's first hit (textures, vertex
    colours evaluated there by Mitsuba; 0 where the ray misses)."""
    si = scene.ray_intersect(rays(origins, directions))
    valid = si.is_valid()
    rho = si.bsdf().eval_diffuse_reflectance(si, valid)
    drjit().eval(valid, rho)  # one launch for both
    return np.where(np.array(valid, bool)[:, None], to_numpy(rho).astype(np.float64), 0.0)


def equirect_rays(position, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Origins and directions ``(H·W, 3)`` of the texel rays of an equirect map at ``position``."""
    d = pixel_directions(height, width).reshape(-1, 3)
    o = np.broadcast_to(np.asarray(position, dtype=np.float64), d.shape)
    return o, d


# --------------------------------------------------------------------------- irradiance


def emitter_irradiance(
    scene,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    n_samples: int = 1024,
    seed: int = 0,
    test_visibility: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Direct irradiance ``E`` (W·m⁻², ``(N, 3)``) from the scene's emitters at points with normals,
    by Mitsuba's own emitter sampling (``scene.sample_emitter_direction``), and its standard error.

    This samples the sun and the sky (unlike the ``irradiancemeter``, which misses the sun)."""
    m = mi()
    dr = drjit()
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    N = pts.shape[0]
    total = N * n_samples
    sampler = m.load_dict({"type": "independent"})
    sampler.seed(seed, total)
    idx = np.repeat(np.arange(N), n_samples)
    it = dr.zeros(m.Interaction3f, total)
    it.p = point3f(pts[idx] + 1e-4 * nrm[idx])
    it.n = vector3f(nrm[idx])
    ds, w = scene.sample_emitter_direction(it, sampler.next_2d(), test_visibility)
    cos = dr.maximum(dr.dot(ds.d, it.n), 0.0)
    val = to_numpy(w * cos).astype(np.float64).reshape(N, n_samples, 3)
    E = val.mean(axis=1)
    se = val.std(axis=1) / np.sqrt(n_samples)
    return E, se


def shape_ids(scene) -> list[str]:
    """``id()`` of every shape in ``scene.shapes()`` order (the order of ``RayHits.shape_index``;
    Mitsuba does not keep the scene dict's order)."""
    return [s.id() for s in scene.shapes()]


# --------------------------------------------------------------------------- hemisphere queries

#: Rays per Dr.Jit launch in the hemisphere estimators (bounds memory; ~100 B of state a ray).
MAX_RAYS_PER_LAUNCH = 1 << 22


def _chunks(n_points: int, spp: int):
    step = max(1, MAX_RAYS_PER_LAUNCH // max(spp, 1))
    for s in range(0, n_points, step):
        yield s, min(n_points, s + step)


def stratified_count(n: int) -> int:
    """The samples per sequence Mitsuba's ``multijitter`` sampler takes for ``n`` (Kensler 2013:
    an ``r₀ × r₁`` grid, ``r₁ = ⌊√n⌋``, ``r₀ = ⌈n / r₁⌉``): ``n`` itself for 1, 2, 3, 4, 6, 8, 9,
    12, 16, 64, 256, 1024, … and the next such count above it otherwise (32 → 35)."""
    n = max(1, int(n))
    r1 = math.isqrt(n)
    return r1 * -(-n // r1)


def cosine_rays(points, normals, spp: int, seed: int, eps: float = 1e-4, *, strata: int = 0):
    """Cosine-weighted hemisphere rays about ``normals`` from ``points`` (each repeated ``spp``
    times, ray ``i·spp + j`` the ``j``-th of point ``i``); returns ``(ray, sampler)``. The
    repetition is a gather inside the kernel, not an ``N·spp`` array in numpy.

    ``strata > 0`` (a divisor of ``spp`` that :func:`stratified_count` keeps): the sampler is
    Mitsuba's ``multijitter``, every ``strata`` consecutive rays one stratified sequence in each
    of its dimensions (the ray's direction and every later draw of a path traced from it);
    ``0``: independent samples."""
    m = mi()
    dr = drjit()
    n = len(points)
    if strata:
        if spp % strata or stratified_count(strata) != strata:
            raise ValueError(f"cosine_rays: strata {strata} must divide spp {spp} and be a "
                             f"multijitter count ({stratified_count(strata)})")  # fmt: skip
        sampler = m.load_dict({"type": "multijitter", "sample_count": int(strata)})
        sampler.set_samples_per_wavefront(int(strata))
    else:
        sampler = m.load_dict({"type": "independent"})
    sampler.seed(seed, n * spp)
    idx = dr.arange(m.UInt32, n * spp) // spp
    nrm = dr.gather(m.Vector3f, vector3f(normals), idx)
    frame = m.Frame3f(nrm)
    d = frame.to_world(m.warp.square_to_cosine_hemisphere(sampler.next_2d()))
    p = np.asarray(points, dtype=np.float64) + eps * np.asarray(normals, dtype=np.float64)
    o = dr.gather(m.Point3f, point3f(p), idx)
    return m.Ray3f(o, d), sampler


def hemisphere_spp(spp: int) -> int:
    """The rays per point :func:`hemisphere_irradiance` traces for a request of ``spp``: two
    stratified sequences of :func:`stratified_count` ``(⌈spp/2⌉)`` (``spp`` itself for 2, 4, 8,
    16, 32, 128, 512, 2048, …; never fewer)."""
    return 2 * stratified_count(-(-max(1, int(spp)) // 2))


def hemisphere_irradiance(
    scene,
    points: np.ndarray,
    normals: np.ndarray,
    *,
    spp: int = 256,
    seed: int = 0,
    max_depth: int = 8,
    stratified: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Irradiance ``E = π·mean L(ω)`` over cosine-weighted directions (W·m⁻², ``(N, 3)``) and its
    standard error, by Mitsuba's ``path`` integrator along each ray (emitters seen directly
    included; delta lights such as the sun only through their bounces, since a sampled ray never
    hits them). ``max_depth`` counts the hemisphere ray's vertex as 1.

    Each point's :func:`hemisphere_spp` ``(spp)`` rays are two independent stratified sequences
    (:func:`cosine_rays` with ``strata``; at equal rays 2–5× less variance than independent
    samples here, results/sampling.md). The standard error is the per-point sample
    variance scaled, per channel, by the ratio of the two sequences' observed spread to it over
    all points (a stratified mean varies less than ``σ/√n``; that ratio measures by how much).
    ``stratified=False``: ``spp`` independent rays, standard error ``σ/√n``.
    """
    m = mi()
    dr = drjit()
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    integrator = m.load_dict({"type": "path", "max_depth": int(max_depth)})
    n = hemisphere_spp(spp) if stratified else max(1, int(spp))
    E = np.zeros((len(pts), 3))
    naive = np.zeros((len(pts), 3))  # sample variance / n
    spread = np.zeros((len(pts), 3))  # (mean₁ − mean₂)² / 4: the mean's variance, 1 dof
    for a, b in _chunks(len(pts), n):
        strata = n // 2 if stratified else 0
        ray, sampler = cosine_rays(pts[a:b], nrm[a:b], n, seed * 1_000_003 + a, strata=strata)
        L, _, _ = integrator.sample(scene, sampler, ray)
        v = np.pi * to_numpy(L).astype(np.float64).reshape(b - a, n, 3)
        dr.sync_thread()
        E[a:b] = v.mean(axis=1)
        naive[a:b] = v.var(axis=1, ddof=1) / n if n > 1 else 0.0
        if stratified:
            half = v.reshape(b - a, 2, n // 2, 3).mean(axis=2)
            spread[a:b] = 0.25 * (half[:, 0] - half[:, 1]) ** 2
    if not stratified:
        return E, np.sqrt(naive)
    tot = naive.sum(axis=0)
    kappa = np.where(tot > 0, spread.sum(axis=0) / np.where(tot > 0, tot, 1.0), 1.0)
    return E, np.sqrt(kappa * naive)


def hemisphere_escape(
    scene, points: np.ndarray, normals: np.ndarray, *, spp: int = 256, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cosine-weighted escaping rays: ``(directions (N, spp, 3), escaped (N, spp) bool, ray)``
    for sky-visibility estimators. Memory grows with N·spp; chunk the points for large N."""
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    ray, _ = cosine_rays(pts, nrm, spp, seed)
    hit = scene.ray_test(ray)
    drjit().eval(hit, ray.d)  # one launch for both
    escaped = ~np.array(hit, dtype=bool)
    d = to_numpy(ray.d).astype(np.float64)
    return d.reshape(len(pts), spp, 3), escaped.reshape(len(pts), spp)


def sun_visibility(
    scene,
    points: np.ndarray,
    normals: np.ndarray,
    l: np.ndarray,
    *,
    disc_rays: int = 1,
    sun_radius_deg: float = SUN_RADIUS_DEG,
    seed: int = 0,
) -> np.ndarray:
    """Sun visibility ``s`` ``(N,)`` in [0, 1] by shadow rays toward ``l`` (unit, to the sun).

    ``disc_rays = 1``: one ray to the disc centre (binary, the paper's); more: uniform samples over
    the solar disc of angular radius ``sun_radius_deg`` (fractional penumbrae). Points whose
    normal faces away from the sun are *not* zeroed here (``max(n·l, 0)`` does that)."""
    pts = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    n, k = len(pts), max(1, int(disc_rays))
    idx = np.repeat(np.arange(n), k)
    if k == 1:
        d = np.broadcast_to(l, (n, 3))
    else:
        rng = np.random.default_rng(seed)
        cos_max = np.cos(np.radians(sun_radius_deg))
        z = 1 - rng.random(n * k) * (1 - cos_max)
        phi = 2 * np.pi * rng.random(n * k)
        r = np.sqrt(np.maximum(0, 1 - z * z))
        local = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
        t = np.cross(l, [0.0, 1.0, 0.0] if abs(l[1]) < 0.9 else [1.0, 0.0, 0.0])
        t /= np.linalg.norm(t)
        b = np.cross(l, t)
        d = local[:, :1] * t + local[:, 1:2] * b + local[:, 2:3] * l
    o = pts[idx] + 1e-4 * nrm[idx]
    return 1.0 - blocked(scene, o, np.asarray(d)).reshape(n, k).mean(axis=1)


def directional_emitter_dict(l: np.ndarray, irradiance: float = 1.0) -> dict:
    """Mitsuba ``directional`` emitter: light *from* direction ``l`` (unit, to the light) with the
    given irradiance at normal incidence (per RGB channel)."""
    l = np.asarray(l, dtype=np.float64)
    return {
        "type": "directional",
        "direction": [float(-x) for x in l / np.linalg.norm(l)],
        "irradiance": {"type": "rgb", "value": [float(irradiance)] * 3},
    }
