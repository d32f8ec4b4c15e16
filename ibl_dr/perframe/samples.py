"""Per-sun-direction inputs of the illumination estimate, at a fixed set of camera pixels.

The estimate reads ~500 pixels a frame; everything it needs that depends on the sun direction
``l`` — sun visibility ``s``, ``n·l``, the sun-bounce basis ``b(l)`` and the sky weight ``c`` of the
sky's current shape — is computed once per sun position (cached while the sun moves less than
a threshold, :class:`ibl_dr.offline.transport.SunMapCache`) at a few thousand candidate pixels of
diffuse surfaces, chosen once. Albedo and the uniform-dome ``c`` come from the offline maps.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr.core.exr import read_exr
from ibl_dr.core.kernels import footprint_mean
from ibl_dr.mitsuba import build as MS
from ibl_dr.mitsuba import wrappers as R
from ibl_dr.mitsuba.build import sun_emitter_dict
from ibl_dr.offline.albedo import AlbedoEnv
from ibl_dr.offline.folder import read_offline
from ibl_dr.offline.sky import SkyShapeSource, load_sky_source
from ibl_dr.offline.transport import texel_of_points


@dataclass(frozen=True)
class CameraMaps:
    """The offline camera maps the estimate needs, ``(H, W, …)``; ``surface_albedo`` per surface
    RGB, ``albedo_env`` the albedo env map that reflects the light of the Mitsuba bounce scenes
    (:class:`ibl_dr.offline.albedo.AlbedoEnv`), ``sky`` the sky for any sun
    (:class:`ibl_dr.offline.sky.SkyShapeSource`)."""

    position: np.ndarray
    normal: np.ndarray
    surface_id: np.ndarray
    diffuse: np.ndarray
    albedo: np.ndarray
    c_uniform: np.ndarray
    surface_albedo: dict
    sky: SkyShapeSource
    albedo_env: AlbedoEnv


def load_camera_maps(offline_dir: Path, *, far: np.ndarray, sky_carry: str = "ratio") -> CameraMaps:
    """Read the camera maps written by ``ibl-dr offline`` (``offline_dir``), the albedo env
    map with its surface ids and the measured sky; ``far`` ``(H_env, W_env)`` the footprint's
    farthest hit (:func:`ibl_dr.offline.transport.footprint_distance_range`); ``sky_carry`` how the
    sky is carried to other suns (:data:`ibl_dr.offline.sky.CARRY_METHODS`)."""
    d = Path(offline_dir)
    rep = read_offline(d).require("albedo")

    def m(name):
        return read_exr(d / f"{name}.exr", negative="keep").astype(np.float64)

    sid_env = m("envmap_surface_id")
    sid_env = np.round(sid_env if sid_env.ndim == 2 else sid_env[..., 0]).astype(int)

    return CameraMaps(
        position=m("camera_position"),
        normal=m("camera_normal"),
        surface_id=np.round(m("camera_surface_id")).astype(int),
        diffuse=m("camera_diffuse") > 0.5,
        albedo=m("camera_albedo"),
        c_uniform=m("camera_sky_weight"),
        surface_albedo=rep.albedo.surface_mean,
        sky=load_sky_source(d, rep, method=sky_carry),
        albedo_env=AlbedoEnv(rho=m("albedo_inverse_gi"), far=far, surface_id=sid_env),
    )


def candidate_pixels(diffuse: np.ndarray, *, n: int = 4096, seed: int = 0):
    """``(rows, cols)`` of up to ``n`` random pixels of diffuse surfaces (without repeats)."""
    r, c = np.nonzero(diffuse)
    if len(r) == 0:
        raise ValueError("candidate_pixels: the camera sees no diffuse surface")
    pick = np.random.default_rng(seed).choice(len(r), size=min(n, len(r)), replace=False)
    return r[pick], c[pick]


@dataclass(frozen=True)
class SampleBasis:
    """Model inputs at the candidate pixels for one sun direction ``l``: ``rho`` ``(K, 3)``,
    ``c_uniform`` / ``c_shape`` ``(K, 3)`` (sky weight of the uniform dome / of the current sky
    shape), ``s`` ``(K,)``, ``n_dot_l`` ``(K,)``, ``b`` ``(K, 3)``; ``c_shape_var``, ``b_var``
    ``(K, 3)`` the Monte Carlo variances (SE²) of the path-traced ``c_shape`` and ``b``."""

    rows: np.ndarray
    cols: np.ndarray
    l: np.ndarray
    rho: np.ndarray
    c_uniform: np.ndarray
    c_shape: np.ndarray
    s: np.ndarray
    n_dot_l: np.ndarray
    b: np.ndarray
    c_shape_var: np.ndarray | None = None
    b_var: np.ndarray | None = None


def sample_basis(
    scene,
    maps: CameraMaps,
    rows,
    cols,
    l,
    *,
    spp: int = 512,
    disc_rays: int = 1,
    seed: int = 0,
    smooth_k: int = 1,
) -> SampleBasis:
    """Compute the :class:`SampleBasis` for sun direction ``l`` (Mitsuba: shadow rays, and
    path-traced hemisphere irradiance for ``b`` and the shaped-sky ``c``; ``smooth_k > 1``
    averages those two over neighbouring candidates, :func:`smooth_over_neighbours`)."""

    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    p = maps.position[rows, cols]
    n = maps.normal[rows, cols]
    real = MS.build(scene)
    s = R.sun_visibility(real, p, n, l, disc_rays=disc_rays, seed=seed)
    sun_scene, _bsdf = maps.albedo_env.scene(scene, sun_emitter_dict(l, (1.0, 1.0, 1.0)))
    b, b_se = R.hemisphere_irradiance(sun_scene, p, n, spp=spp, seed=seed + 1)
    b_var = b_se**2
    if smooth_k > 1:
        sid = maps.surface_id[rows, cols]
        b, b_var = smooth_over_neighbours(b, b_var, p, n, sid, k=smooth_k)
    c_shape, c_var = sky_weight_at(
        scene, maps, rows, cols, maps.sky.shape(l), spp=spp, seed=seed + 2, smooth_k=smooth_k
    )
    return SampleBasis(
        rows=rows,
        cols=cols,
        l=l,
        rho=maps.albedo[rows, cols],
        c_uniform=maps.c_uniform[rows, cols],
        c_shape=c_shape,
        s=s,
        n_dot_l=n @ l,
        b=b,
        c_shape_var=c_var,
        b_var=b_var,
    )


def sky_weight_at(
    scene,
    maps: CameraMaps,
    rows,
    cols,
    shape: np.ndarray,
    *,
    spp: int,
    seed: int = 0,
    smooth_k: int = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Sky weight ``c`` ``(K, 3)`` and its Monte Carlo variance at the candidate pixels for
    the normalised sky ``shape`` ``(H, W, 3)``: the irradiance from that sky, the real surfaces
    carrying the albedo env map (Mitsuba path tracing, ``spp`` per point), averaged over
    ``smooth_k`` neighbours (:func:`smooth_over_neighbours`)."""
    p, n = maps.position[rows, cols], maps.normal[rows, cols]
    sky_scene, _bsdf = maps.albedo_env.scene(scene, R.envmap_emitter_dict(shape.astype(np.float32)))
    c, c_se = R.hemisphere_irradiance(sky_scene, p, n, spp=spp, seed=seed)
    c_var = c_se**2
    if smooth_k > 1:
        c, c_var = smooth_over_neighbours(c, c_var, p, n, maps.surface_id[rows, cols], k=smooth_k)
    return c, c_var


@dataclass(frozen=True)
class FootprintGroups:
    """Camera pixels grouped by the env-map texel through which the capture point sees them.

    The albedo env map holds each texel's albedo *averaged over its footprint*; a single camera
    pixel (5–10× finer here) sees one brick or one mortar line of it, a texture-dependent error
    of ±20 % per sample that a robust fit does not average away without bias. The mean radiance
    over the camera pixels of one footprint matches the footprint's mean albedo (the lighting
    is smooth across it; the sun visibility is averaged over the same pixels).

    ``texel`` ``(G,)`` flat env-map index; ``pixels`` ``(G, k)`` flat camera-pixel indices, −1
    padding; ``count`` ``(G,)``; ``rows``, ``cols`` ``(G,)`` the representative pixel of each
    group (nearest its centroid), where the smooth terms (``c``, ``b``, ``n``) are evaluated."""

    texel: np.ndarray
    pixels: np.ndarray
    count: np.ndarray
    rows: np.ndarray
    cols: np.ndarray

    def mean(self, X: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
        """Per-group mean ``(G', C)`` of a camera-resolution map ``X`` ``(H, W, C)`` over the
        groups ``groups`` (all by default); compiled for an RGB float64 frame
        (:func:`ibl_dr.core.kernels.footprint_mean`), numpy otherwise."""
        w, px = self._weights
        Xf = X.reshape(-1, X.shape[-1])
        if Xf.shape[1] == 3 and Xf.dtype == np.float64 and Xf.flags.c_contiguous:
            k = np.arange(len(w)) if groups is None else np.asarray(groups, dtype=np.int64)
            out = np.empty((len(k), 3))
            footprint_mean(Xf, px, w, k, out)
            return out
        if groups is not None:
            w, px = np.take(w, groups, axis=0), np.take(px, groups, axis=0)
        return np.matmul(w[:, None, :], np.take(Xf, px, axis=0))[:, 0]

    @functools.cached_property
    def _weights(self) -> tuple[np.ndarray, np.ndarray]:
        """``(1/count on pixels, 0 on padding)`` ``(G, k)`` and the padded indices made valid."""
        return (self.pixels >= 0) / self.count[:, None], np.maximum(self.pixels, 0)

    def any(self, M: np.ndarray) -> np.ndarray:
        """Per-group OR ``(G,)`` of a camera-resolution mask ``M`` ``(H, W)``."""
        return np.any(M.ravel()[np.maximum(self.pixels, 0)] & (self.pixels >= 0), axis=1)


def footprint_groups(
    scene,
    maps: CameraMaps,
    far: np.ndarray,
    *,
    n: int = 4096,
    min_pixels: int = 3,
    max_pixels: int = 12,
    seed: int = 0,
) -> FootprintGroups:
    """Up to ``n`` random :class:`FootprintGroups` of diffuse camera pixels, each of at least
    ``min_pixels`` pixels of one surface; ``far`` ``(H_env, W_env)`` the footprint's farthest hit
    (:func:`ibl_dr.offline.transport.footprint_distance_range`). A footprint larger than
    ``max_pixels`` keeps the ``max_pixels`` nearest its centroid (a frame's cost is
    ``O(n_samples·max_pixels)``; near the camera a texel covers hundreds of pixels)."""

    w = maps.diffuse.shape[1]
    sid = maps.surface_id.ravel()
    tex = texel_of_points(scene, maps.position.reshape(-1, 3), far)
    tex = np.where(maps.diffuse.ravel(), tex, -1)
    ok = np.flatnonzero(tex >= 0)
    order = ok[np.argsort(tex[ok], kind="stable")]
    t_sorted = tex[order]
    uniq, start, count = np.unique(t_sorted, return_index=True, return_counts=True)
    one_surface = np.minimum.reduceat(sid[order], start) == np.maximum.reduceat(sid[order], start)
    keep = np.flatnonzero((count >= min_pixels) & one_surface)
    if len(keep) == 0:
        raise ValueError(
            f"{scene.file}: no env-map texel footprint covers ≥ {min_pixels} diffuse camera pixels"
        )
    keep = np.sort(np.random.default_rng(seed).choice(keep, size=min(n, len(keep)), replace=False))
    k = int(count[keep].max())
    pixels = np.full((len(keep), k), -1, dtype=np.int64)
    for g, u in enumerate(keep):
        pixels[g, : count[u]] = order[start[u] : start[u] + count[u]]
    pos = maps.position.reshape(-1, 3)
    valid = pixels >= 0
    P = pos[np.maximum(pixels, 0)]
    centroid = (P * valid[..., None]).sum(axis=1) / count[keep][:, None]
    d2 = np.where(valid, ((P - centroid[:, None]) ** 2).sum(-1), np.inf)
    near = np.argsort(d2, axis=1, kind="stable")[:, :max_pixels]
    pixels = np.take_along_axis(pixels, near, axis=1)
    cnt = np.minimum(count[keep], max_pixels)
    rep = pixels[:, 0]
    return FootprintGroups(texel=uniq[keep], pixels=pixels, count=cnt, rows=rep // w, cols=rep % w)


def group_sun_visibility(
    scene, maps: CameraMaps, groups: FootprintGroups, l, *, mscene=None
) -> np.ndarray:
    """Share of each group's pixels that see the sun ``l`` ``(G,)`` (one shadow ray each);
    ``mscene``: the real-scene Mitsuba scene when the caller keeps one (built here otherwise)."""

    valid = groups.pixels >= 0
    px = groups.pixels[valid]
    p = maps.position.reshape(-1, 3)[px]
    n = maps.normal.reshape(-1, 3)[px]
    s = np.zeros(groups.pixels.shape)
    mscene = mscene if mscene is not None else MS.build(scene)
    s[valid] = R.sun_visibility(mscene, p, n, np.asarray(l, dtype=np.float64))
    return s.sum(axis=1) / groups.count


def smooth_over_neighbours(
    values: np.ndarray,
    var: np.ndarray,
    position: np.ndarray,
    normal: np.ndarray,
    surface_id: np.ndarray,
    *,
    k: int = 8,
    max_dist_m: float = 0.5,
    min_cos: float = 0.99,
) -> tuple[np.ndarray, np.ndarray]:
    """Monte Carlo estimates ``values`` ``(K, C)`` (variances ``var``) averaged over each point's
    ``k`` nearest neighbours (itself included) on the same surface, with the same normal
    (cos ≥ ``min_cos``) and within ``max_dist_m``, weighted by inverse variance; returns the
    averages and their variances. The sky weight and the bounce vary over metres, the noise of
    a path-traced estimate from point to point: averaging ``k`` neighbours is worth ``k``× the
    samples per point (for independent estimates), at the cost of a blur of ~``max_dist_m``."""
    from scipy.spatial import cKDTree

    out, out_var = values.copy(), var.copy()
    for sid in np.unique(surface_id):
        idx = np.flatnonzero(surface_id == sid)
        if len(idx) < 2:
            continue
        tree = cKDTree(position[idx])
        d, nb = tree.query(position[idx], k=min(k, len(idx)))
        nb = idx[nb]
        ok = (d <= max_dist_m) & (np.einsum("kc,kjc->kj", normal[idx], normal[nb]) >= min_cos)
        wv = np.where(ok[..., None], 1.0 / np.maximum(var[nb], 1e-30), 0.0)
        out[idx] = (wv * values[nb]).sum(axis=1) / wv.sum(axis=1)
        out_var[idx] = 1.0 / wv.sum(axis=1)
    return out, out_var
