"""Per-sun-direction inputs of the illumination estimate, at a fixed set of camera pixels.

The estimate reads ~500 pixels a frame; everything it needs that depends on the sun direction
``l`` — sun visibility ``s``, ``n·l``, the sun-bounce basis ``b(l)`` and the sky weight ``c`` of the
sky's current shape — is computed once per sun position (cached while the sun moves less than
a threshold, :class:`ibl_dr.offline.SunMapCache`) at a few thousand candidate pixels of diffuse
surfaces, chosen once. Albedo and the uniform-dome ``c`` come from the offline maps.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ibl_dr import reference as R
from ibl_dr.io import read_exr


@dataclass(frozen=True)
class CameraMaps:
    """The offline camera maps the estimate needs, ``(H, W, …)``; ``surface_albedo`` per surface
    RGB (for the Mitsuba bounce scenes), ``sky_turbidity`` of the fitted sky."""

    position: np.ndarray
    normal: np.ndarray
    surface_id: np.ndarray
    diffuse: np.ndarray
    albedo: np.ndarray
    c_uniform: np.ndarray
    surface_albedo: dict
    sky_turbidity: float


def load_camera_maps(offline_dir: Path) -> CameraMaps:
    """Read the camera maps written by ``ibl-dr offline`` (``offline_dir``)."""
    import json

    d = Path(offline_dir)
    rep = json.loads((d / "offline.json").read_text())

    def m(name):
        return read_exr(d / f"{name}.exr", negative="keep").astype(np.float64)

    return CameraMaps(
        position=m("camera_position"),
        normal=m("camera_normal"),
        surface_id=np.round(m("camera_surface_id")).astype(int),
        diffuse=m("camera_diffuse") > 0.5,
        albedo=m("camera_albedo"),
        c_uniform=m("camera_sky_weight"),
        surface_albedo=rep["albedo"]["inverse_gi"]["surface_mean"],
        sky_turbidity=float(rep["sky"]["fit_turbidity"]),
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
    shape), ``s`` ``(K,)``, ``n_dot_l`` ``(K,)``, ``b`` ``(K, 3)``."""

    rows: np.ndarray
    cols: np.ndarray
    l: np.ndarray
    rho: np.ndarray
    c_uniform: np.ndarray
    c_shape: np.ndarray
    s: np.ndarray
    n_dot_l: np.ndarray
    b: np.ndarray


def sample_basis(
    scene, maps: CameraMaps, rows, cols, l, *, spp: int = 512, disc_rays: int = 1, seed: int = 0
) -> SampleBasis:
    """Compute the :class:`SampleBasis` for sun direction ``l`` (Mitsuba: shadow rays, and
    path-traced hemisphere irradiance for ``b`` and the shaped-sky ``c``)."""
    from ibl_dr import mitsuba_scene as MS
    from ibl_dr.albedo import sun_emitter_dict
    from ibl_dr.offline import normalised_sky
    from ibl_dr.sky import sunsky_sky_map

    l = np.asarray(l, dtype=np.float64) / np.linalg.norm(l)
    p = maps.position[rows, cols]
    n = maps.normal[rows, cols]
    real = MS.build(scene)
    s = R.sun_visibility(real, p, n, l, disc_rays=disc_rays, seed=seed)
    alb = maps.surface_albedo
    sun_scene = MS.build(scene, emitter=sun_emitter_dict(l, (1.0, 1.0, 1.0)), albedo=alb)
    b, _ = R.hemisphere_irradiance(sun_scene, p, n, spp=spp, seed=seed + 1)
    shape, _ = normalised_sky(sunsky_sky_map(l, 128, 256, turbidity=maps.sky_turbidity))
    sky_scene = MS.build(scene, emitter=R.envmap_emitter_dict(shape.astype(np.float32)), albedo=alb)
    c_shape, _ = R.hemisphere_irradiance(sky_scene, p, n, spp=spp, seed=seed + 2)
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
    )
